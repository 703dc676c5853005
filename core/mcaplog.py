"""MCAP logs: the writer the recorder uses and a reader that also recovers truncated files (docs/architecture.md §6).

A log has one channel per key expression, its schema the message type's `ros2msg` text (encoding `cdr`), so
Foxglove decodes it. log_time = when the recorder received the message, publish_time = the source's stamp,
the payload bytes unchanged. The writer flushes its chunk every `flush_interval_s`, so a killed recorder loses at
most that much; `read_log` falls back to a non-seeking, in-file-order read that stops cleanly at a truncated end.
"""
from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from core import topics


class LogWriter:
    def __init__(self, path: Path | str, metadata: dict | None = None, chunk_size: int = 256 * 1024):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="nancy-rig")
        if metadata:
            self._writer.add_metadata("scenario", {k: str(v) for k, v in metadata.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._keys: dict[str, list] = {}   # key -> [channel id, its type's stamp_of, messages so far]
        self._add = self._writer.add_message
        self.messages = 0
        self.malformed = 0
        self._file.flush()

    def channel_for(self, key: str) -> int:
        cid = self._channels.get(key)
        if cid is None:
            mt = topics.msgtype_for_key(key)
            sid = self._schemas.get(mt.name)
            if sid is None:
                sid = self._writer.register_schema(mt.name, "ros2msg", mt.schema_text.encode())
                self._schemas[mt.name] = sid
            cid = self._writer.register_channel(key, "cdr", sid)
            self._channels[key] = cid
        return cid

    def write(self, key: str, payload: bytes, log_time_ns: int) -> None:
        """Log the payload bytes as they came; one too short to carry a stamp, or with a negative one, is kept
        too, with the log time as its publish time, and counted in `malformed`."""
        k = self._keys.get(key)
        if k is None:
            k = self._keys[key] = [self.channel_for(key), topics.msgtype_for_key(key).stamp_of, 0]
        k[2] += 1
        if log_time_ns < 0:
            log_time_ns = 0
        stamp = k[1](payload) if len(payload) >= 12 else -1
        if stamp < 0:
            self.malformed += 1
            stamp = log_time_ns
        self._add(k[0], log_time_ns, payload, stamp, k[2])
        self.messages += 1

    def flush(self) -> None:
        self._writer.flush()
        self._file.flush()

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


@dataclass
class LogMessage:
    topic: str
    log_time: int
    publish_time: int
    data: bytes

    def decode(self):
        return topics.msgtype_for_key(self.topic).decode(self.data)


MCAP_MAGIC = b"\x89MCAP0\r\n"


class LogError(RuntimeError):
    """A file that is not an MCAP log at all (empty, or another format)."""


@dataclass
class LogReport:
    """How a log was read: whole, or salvaged (truncated, damaged chunks skipped) and what that lost."""
    truncated: bool = False          # not read through its summary: a killed recorder, or damage
    damaged_chunks: int = 0          # chunks that failed to decompress or parse, skipped
    expected: int | None = None      # messages the file's own statistics count (None: no summary left)
    recovered: int = 0

    @property
    def lost(self) -> int | None:
        return None if self.expected is None else max(self.expected - self.recovered, 0)

    def line(self) -> str:
        if not self.truncated:
            return ""
        parts = [f"{self.damaged_chunks} damaged chunk(s) skipped" if self.damaged_chunks else "truncated"]
        parts.append(f"{self.recovered} messages recovered" + (f", {self.lost} of {self.expected} lost"
                                                                if self.expected is not None else ""))
        return "; ".join(parts)


def read_log(path: Path | str, topics_filter: list[str] | None = None) -> tuple[list[LogMessage], bool]:
    """All messages of a log, in file order; the flag is True if the file was truncated or damaged and salvaged. A
    file that does not begin with the MCAP magic (empty, garbage) raises LogError."""
    messages, report = read_log_report(path, topics_filter)
    return messages, report.truncated


def read_log_report(path: Path | str, topics_filter: list[str] | None = None) -> tuple[list[LogMessage], LogReport]:
    """`read_log` with the report: through the summary when the file is whole, else record by record, skipping a
    damaged chunk (and resynchronising on the next chunk when a record's framing is gone)."""
    out: list[LogMessage] = []
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise LogError(f"{path}: not an MCAP log ({'empty' if not head else 'no MCAP magic at its start'})")
        f.seek(0)
        try:
            reader = make_reader(f, validate_crcs=True)   # a damaged chunk fails its CRC instead of decoding garbage
            for _, channel, message in reader.iter_messages(topics=topics_filter, log_time_order=False):
                out.append(LogMessage(channel.topic, message.log_time, message.publish_time, bytes(message.data)))
            return out, LogReport(recovered=len(out))
        except (McapError, EOFError, ValueError, MemoryError, OSError, KeyError):
            pass
    return _salvage(Path(path), topics_filter)


_OP_CHUNK, _OP_FOOTER, _OP_STATISTICS = 0x06, 0x02, 0x0B


def _salvage(path: Path, topics_filter) -> tuple[list[LogMessage], LogReport]:
    from mcap.records import Channel, Chunk, Message, Statistics
    from mcap.stream_reader import StreamReader, breakup_chunk
    data = path.read_bytes()
    report = LogReport(truncated=True)
    channels: dict[int, str] = {}
    out: list[LogMessage] = []
    wanted = None if topics_filter is None else set(topics_filter)

    def record_at(pos: int):
        """The record starting at `pos` (None: no valid record there), and where the next one starts."""
        if pos + 9 > len(data):
            return None, len(data)
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        end = pos + 9 + length
        if data[pos] == 0 or end > len(data):
            return None, end
        try:
            rec = next(iter(StreamReader(io.BytesIO(data[pos:end]), skip_magic=True, emit_chunks=True,
                                         record_size_limit=None).records), None)
        except Exception:  # noqa: BLE001 - any parse failure means: no record here
            return None, end
        return rec, end

    def take(rec) -> None:
        if isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        elif isinstance(rec, Message) and rec.channel_id in channels:
            topic = channels[rec.channel_id]
            if wanted is None or topic in wanted:
                out.append(LogMessage(topic, rec.log_time, rec.publish_time, bytes(rec.data)))

    pos = len(MCAP_MAGIC)
    while pos < len(data):
        rec, end = record_at(pos)
        if rec is None:
            # the framing is gone: the next chunk that parses
            nxt = data.find(bytes([_OP_CHUNK]), pos + 1)
            while nxt != -1 and record_at(nxt)[0].__class__.__name__ != "Chunk":
                nxt = data.find(bytes([_OP_CHUNK]), nxt + 1)
            if nxt == -1:
                break
            report.damaged_chunks += 1
            pos = nxt
            continue
        if isinstance(rec, Chunk):
            try:
                for inner in breakup_chunk(rec, validate_crc=True):
                    take(inner)
            except Exception:  # noqa: BLE001 - a chunk that fails its CRC or decompression is skipped, counted
                report.damaged_chunks += 1
        elif isinstance(rec, Statistics):
            report.expected = rec.message_count
        else:
            take(rec)
        pos = end
    report.recovered = len(out)
    if wanted is not None:
        report.expected = None   # the file's count covers every topic
    return out, report


def read_metadata(path: Path | str, name: str = "scenario") -> dict:
    """A log's metadata record (the recorder writes "scenario": name, law, seed, duration, the scenario's TOML)."""
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise LogError(f"{path}: not an MCAP log")
        f.seek(0)
        try:
            for record in make_reader(f).iter_metadata():
                if record.name == name:
                    return dict(record.metadata)
        except (McapError, EOFError, ValueError, OSError):
            pass
    with open(path, "rb") as f:   # a truncated file: its records in order, the metadata near the start
        try:
            for record in NonSeekingReader(f, record_size_limit=64 * 1024 * 1024).iter_metadata():
                if record.name == name:
                    return dict(record.metadata)
        except (McapError, EOFError, ValueError, OSError):
            pass
    return {}


def recover(path: Path | str, out_path: Path | str) -> int:
    """Rewrite a (possibly truncated or damaged) log as a complete file with summary and its metadata; returns the
    message count."""
    messages, _ = read_log(path)
    w = LogWriter(out_path, read_metadata(path) or None)
    for m in messages:
        cid = w.channel_for(m.topic)
        w._writer.add_message(cid, log_time=m.log_time, data=m.data, publish_time=m.publish_time, sequence=0)
    w.close()
    return len(messages)
