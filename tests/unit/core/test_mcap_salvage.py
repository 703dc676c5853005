"""Reading damaged logs (core/mcaplog.py, issue 14): a damaged chunk is skipped and the chunks after it are read, with
the messages lost counted against the file's own statistics; a truncated file reads to its cut; recover keeps the
metadata; the messages a log lacks are counted from their publishers' numbers."""
from __future__ import annotations

from mcap.reader import make_reader

from core import msgs, topics
from core.mcaplog import LogWriter, read_log, read_log_report, read_metadata, recover, sequence_gaps


def _log(path, n=30_000):
    w = LogWriter(path, {"scenario": "demo", "law": "impedance"}, chunk_size=64 * 1024)
    for k in range(n):
        w.write("nancy/r/joint/wrist/state", msgs.JointState.encode(msgs.JointState(stamp_ns=k + 1, seq=k, position=k * 1e-4,
                                                                                   name="wrist")), k + 10)
    w.close()
    with open(path, "rb") as f:
        chunks = [(c.chunk_start_offset, c.message_index_offsets) for c in make_reader(f).get_summary().chunk_indexes]
    return chunks


def test_a_damaged_chunk_is_skipped_and_the_later_ones_are_read(tmp_path):
    path = tmp_path / "log.mcap"
    chunks = _log(path)
    assert len(chunks) >= 6
    data = bytearray(path.read_bytes())
    middle = chunks[len(chunks) // 2][0]
    for i in range(64):                      # 64 bytes flipped inside one chunk's compressed data
        data[middle + 200 + i] ^= 0xFF
    path.write_bytes(bytes(data))
    messages, report = read_log_report(path)
    assert report.truncated and report.damaged_chunks == 1
    assert report.expected == 30_000
    per_chunk = 30_000 / len(chunks)
    assert 0 < report.lost <= 1.5 * per_chunk            # one chunk's messages, not the rest of the file
    assert messages[-1].publish_time == 30_000           # the last chunk is there
    assert "1 damaged chunk(s) skipped" in report.line() and f"{report.lost} of 30000 lost" in report.line()


def test_a_chunk_whose_framing_is_gone_is_passed_over_to_the_next(tmp_path):
    """No summary to find the chunks by (a killed recorder) and one chunk's length field destroyed."""
    path = tmp_path / "log.mcap"
    chunks = _log(path)
    data = bytearray(path.read_bytes())
    start = chunks[2][0]
    data[start + 1:start + 9] = (2 ** 62).to_bytes(8, "little")   # the chunk's length field
    end_of_data = chunks[-1][0] + 9 + int.from_bytes(data[chunks[-1][0] + 1:chunks[-1][0] + 9], "little")
    path.write_bytes(bytes(data[:end_of_data + 200]))              # and no summary: cut after the last chunk
    messages, report = read_log_report(path)
    assert report.damaged_chunks >= 1 and report.expected is None   # no statistics left to count the loss by
    assert 30_000 - 1.5 * 30_000 / len(chunks) <= len(messages) < 30_000
    assert messages[-1].publish_time > 29_000


def test_a_truncated_log_reads_to_its_cut_and_recover_keeps_the_metadata(tmp_path):
    path = tmp_path / "log.mcap"
    _log(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    messages, truncated = read_log(cut)
    assert truncated and 5_000 < len(messages) < 25_000
    assert [m.publish_time for m in messages] == list(range(1, len(messages) + 1))   # in order, none twice
    out = tmp_path / "recovered.mcap"
    assert recover(cut, out) == len(messages)
    assert read_metadata(out) == {"scenario": "demo", "law": "impedance"}
    assert read_log(out) == (messages, False)


def test_a_logs_missing_messages_are_the_gaps_in_their_publishers_numbers(tmp_path, capsys):
    """`rig log info` counts, per topic, the numbers (`seq`) its publisher gave that the log lacks; a publisher that
    starts over (a restarted process, each `rig acknowledge`) is no gap, and CAN frames carry no number."""
    from rig.cli import main
    path = tmp_path / "gaps.mcap"
    w = LogWriter(path, {"scenario": "demo"})
    state, ack = topics.key("r", topics.JOINT_STATE, joint="wrist"), topics.key("r", topics.ACKNOWLEDGE)
    frames = topics.key("r", topics.CAN_FRAMES, channel="can0")
    for t, seq in enumerate((1, 2, 3, 5, 6, 9, 10)):       # 4, 7 and 8 lost
        w.write(state, msgs.JointState.encode(msgs.JointState(stamp_ns=t + 1, seq=seq, name="wrist")), t + 1)
    for t, seq in enumerate((1, 1, 2, 1)):                  # three operators' commands, each numbering from 1
        w.write(ack, msgs.Acknowledge.encode(msgs.Acknowledge(stamp_ns=t + 1, seq=seq)), t + 1)
    for t in range(3):
        w.write(frames, msgs.CanFrame.pack(t + 1, "can0", 0x181, False, False, False, 2, b"\x01\x02"), t + 1)
    w.close()
    messages, _ = read_log(path)
    assert sequence_gaps(messages) == {state: 3}
    assert main(["log", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"       7  {state}  (3 missing: gaps in its publisher's numbers)" in out
    assert f"       4  {ack}\n" in out and "missing messages: 3 on 1 topic(s)" in out
