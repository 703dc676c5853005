"""The recorder's MCAP writer (core/mcaplog.py `McapWriter`) against the outside oracle, mcap's own Writer with its
defaults: for the same calls the two files are equal byte for byte, and mcap's reader reads ours back."""
import io

from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from core.mcaplog import LogWriter, McapWriter, read_log_report

_CALL = st.one_of(
    st.tuples(st.just("schema"), st.text(max_size=12), st.binary(max_size=300)),
    st.tuples(st.just("channel"), st.text(max_size=20)),
    st.tuples(st.just("message"), st.integers(0, 5), st.integers(0, 2**40), st.binary(max_size=200),
              st.integers(0, 2**40), st.integers(0, 2**32 - 1)),
    st.tuples(st.just("flush")),
)


def _play(writer, stream, calls, metadata):
    writer.start(profile="ros2", library="nancy-rig")
    for name, data in metadata:
        writer.add_metadata(name, data)
    schemas, channels = 0, 0
    for call in calls:
        if call[0] == "schema":
            schemas = writer.register_schema(call[1], "ros2msg", call[2])
        elif call[0] == "channel":
            channels = writer.register_channel(call[1], "cdr", schemas)   # 0: no schema
        elif call[0] == "message" and channels:
            _, cid, log_time, data, publish_time, seq = call
            writer.add_message(1 + cid % channels, log_time, data, publish_time, seq)
        elif call[0] == "flush":
            writer.flush()
    writer.finish()
    return stream.getvalue()


@settings(max_examples=150, deadline=None)
@given(calls=st.lists(_CALL, max_size=120), chunk_size=st.sampled_from([64, 700, 4096, 1 << 20]),
       metadata=st.lists(st.tuples(st.text(max_size=8), st.dictionaries(st.text(max_size=6), st.text(max_size=6),
                                                                         max_size=3)), max_size=2))
def test_the_writer_writes_what_mcaps_writer_writes_byte_for_byte(calls, chunk_size, metadata):
    ours, theirs = io.BytesIO(), io.BytesIO()
    a = _play(McapWriter(ours, chunk_size=chunk_size), ours, calls, metadata)
    b = _play(Writer(theirs, chunk_size=chunk_size, compression=CompressionType.ZSTD), theirs, calls, metadata)
    assert a == b


def test_a_recorded_log_reads_back_through_mcaps_reader_with_its_summary(tmp_path):
    from core import msgs, topics
    key = topics.key("t", topics.EVENTS, source="test")
    w = LogWriter(tmp_path / "a.mcap", metadata={"scenario": "x"}, chunk_size=2048)
    for i in range(500):
        w.write(key, msgs.Event.encode(msgs.Event(level=1, source="test", code="c", text=f"{i}")), 1_000_000 * i)
        if i == 250:
            w.flush()
    w.close()
    with open(tmp_path / "a.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        got = [(m.log_time, m.sequence) for _, _, m in reader.iter_messages(log_time_order=False)]
    assert summary.statistics.message_count == 500 and len(summary.chunk_indexes) >= 20
    assert got == [(1_000_000 * i, i + 1) for i in range(500)]
    messages, report = read_log_report(tmp_path / "a.mcap")
    assert not report.truncated and [m.decode().text for m in messages] == [str(i) for i in range(500)]
