"""MCAP logs: the writer the recorder uses and a reader that also recovers truncated files (docs/architecture.md §6).

A log has one channel per key expression, its schema the message type's `ros2msg` text (encoding `cdr`), so
Foxglove decodes it. log_time = when the recorder received the message, publish_time = the source's stamp,
the payload bytes unchanged. The writer flushes its chunk every `flush_interval_s`, so a killed recorder loses at
most that much; `read_log` falls back to a non-seeking, in-file-order read that stops cleanly at a truncated end.
"""
from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

from core import msgs, topics

MCAP_MAGIC = b"\x89MCAP0\r\n"

# record opcodes of the MCAP specification (mcap.dev/spec)
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _MESSAGE_INDEX, _CHUNK_INDEX = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08
_STATISTICS, _METADATA, _METADATA_INDEX, _SUMMARY_OFFSET, _DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
_ATTACHMENT_INDEX = 0x0A
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")   # opcode, record length, channel id, sequence, log time, publish time
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _string(text: str) -> bytes:
    raw = text.encode()
    return _U32.pack(len(raw)) + raw


def _string_map(items: dict) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in items.items())
    return _U32.pack(len(body)) + body


class McapWriter:
    """An MCAP writer (mcap.dev/spec) for the recorder: chunked, zstd, message and chunk indexes, statistics,
    summary offsets and CRCs, the bytes `mcap.writer.Writer` writes with its defaults for the same calls (no
    attachments, no data-section CRC), with a message path of one struct pack (~1 us against ~5 us): the recorder
    logs every message of the rig. tests/unit/core/test_mcap_writer.py holds it to mcap's Writer, byte for byte."""

    def __init__(self, stream, chunk_size: int = 1024 * 1024):
        self._stream = stream
        self._pos = 0
        self.chunk_size = chunk_size
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._metadata_index: list[bytes] = []
        self._chunk_index: list[bytes] = []
        self._counts: dict[int, int] = {}      # channel id -> messages, in the order of each channel's first message
        self.message_count = 0                 # in the chunks written so far
        self._start = self._end = 0            # log time span of those chunks
        self.chunk_count = 0
        self._chunk = bytearray()              # the open chunk's records
        self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0
        self._indexes: dict[int, list[int]] = {}   # channel id -> [log time, offset in the chunk, ...] of the open chunk

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._pos += len(data)

    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MCAP_MAGIC + _record(_HEADER, _string(profile) + _string(library)))

    def add_metadata(self, name: str, data: dict) -> None:
        rec = _record(_METADATA, _string(name) + _string_map(data))
        self._metadata_index.append(_record(_METADATA_INDEX, _U64.pack(self._pos) + _U64.pack(len(rec)) + _string(name)))
        self._write(rec)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        rec = _record(_SCHEMA, _U16.pack(sid) + _string(name) + _string(encoding) + _U32.pack(len(data)) + data)
        self._schemas.append(rec)
        self._add_to_chunk(rec)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        cid = len(self._channels) + 1
        rec = _record(_CHANNEL, _U16.pack(cid) + _U16.pack(schema_id) + _string(topic) + _string(message_encoding)
                      + _U32.pack(0))
        self._channels.append(rec)
        self._add_to_chunk(rec)
        return cid

    def _add_to_chunk(self, rec: bytes) -> None:
        self._chunk += rec
        if len(self._chunk) > self.chunk_size:
            self._finish_chunk()

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        if not self._chunk_messages:
            self._chunk_start = self._chunk_end = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        elif log_time > self._chunk_end:
            self._chunk_end = log_time
        self._chunk_messages += 1
        counts = self._counts
        counts[channel_id] = counts.get(channel_id, 0) + 1
        chunk = self._chunk
        index = self._indexes.get(channel_id)
        if index is None:
            index = self._indexes[channel_id] = []
        index += (log_time, len(chunk))
        chunk += _MESSAGE_HEAD.pack(_MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
        chunk += data
        if len(chunk) > self.chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        if not self._chunk_messages:
            return
        # the file's statistics from the chunk's: its span and its messages
        if self.message_count:
            self._start, self._end = min(self._start, self._chunk_start), max(self._end, self._chunk_end)
        else:
            self._start, self._end = self._chunk_start, self._chunk_end
        self.message_count += self._chunk_messages
        self.chunk_count += 1
        raw = bytes(self._chunk)
        packed = zstandard.compress(raw)
        chunk = _record(_CHUNK, struct.pack("<QQQI", self._chunk_start, self._chunk_end, len(raw), zlib.crc32(raw))
                        + _string("zstd") + _U64.pack(len(packed)) + packed)
        chunk_start = self._pos
        self._write(chunk)
        offsets, records = [], []
        at = self._pos
        for cid, entries in self._indexes.items():
            offsets.append(_U16.pack(cid) + _U64.pack(at))
            rec = _record(_MESSAGE_INDEX, _U16.pack(cid) + _U32.pack(len(entries) * 8)
                          + struct.pack(f"<{len(entries)}Q", *entries))
            records.append(rec)
            at += len(rec)
        index_bytes = b"".join(records)
        self._write(index_bytes)
        self._chunk_index.append(_record(_CHUNK_INDEX, struct.pack("<QQQQ", self._chunk_start, self._chunk_end,
                                                                    chunk_start, len(chunk))
                                         + _U32.pack(len(offsets) * 10) + b"".join(offsets)
                                         + _U64.pack(len(index_bytes)) + _string("zstd")
                                         + _U64.pack(len(packed)) + _U64.pack(len(raw))))
        self._chunk = bytearray()
        self._chunk_messages = 0   # the next message sets the span
        self._indexes = {}

    def flush(self) -> None:
        """Close the open chunk (if it holds a message) and flush the stream: a killed writer loses nothing before."""
        self._finish_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """The data end, the summary (schemas, channels, statistics, chunk, attachment and metadata indexes, their
        offsets) and the footer with the summary's CRC. The stream stays open."""
        self._finish_chunk()
        self._write(_record(_DATA_END, _U32.pack(0)))
        summary_start = self._pos
        summary, offsets = bytearray(), []
        stats = _record(_STATISTICS, struct.pack("<QHIIII", self.message_count, len(self._schemas), len(self._channels),
                                                 0, len(self._metadata_index), self.chunk_count)
                        + struct.pack("<QQ", self._start, self._end) + _U32.pack(len(self._counts) * 10)
                        + b"".join(_U16.pack(c) + _U64.pack(n) for c, n in self._counts.items()))
        for opcode, group in ((_SCHEMA, self._schemas), (_CHANNEL, self._channels), (_STATISTICS, [stats]),
                              (_CHUNK_INDEX, self._chunk_index), (_ATTACHMENT_INDEX, []),
                              (_METADATA_INDEX, self._metadata_index)):
            begin = len(summary)
            for rec in group:
                summary += rec
            offsets.append(_record(_SUMMARY_OFFSET, struct.pack("<BQQ", opcode, summary_start + begin,
                                                                len(summary) - begin)))
        offset_start = summary_start + len(summary)
        for rec in offsets:
            summary += rec
        footer_head = struct.pack("<BQQQ", _FOOTER, 20, summary_start, offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._write(bytes(summary) + footer_head + _U32.pack(crc) + MCAP_MAGIC)


class LogWriter:
    def __init__(self, path: Path | str, metadata: dict | None = None, chunk_size: int = 256 * 1024):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = McapWriter(self._file, chunk_size=chunk_size)
        self._writer.start(profile="ros2", library="nancy-rig")
        if metadata:
            self._writer.add_metadata("scenario", {k: str(v) for k, v in metadata.items()})
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[str, int] = {}
        self._keys: dict[str, list] = {}   # key -> [channel id, its type's stamp_of, messages so far]
        self._add = self._writer.add_message
        self.messages = 0
        self.malformed = 0
        self._file.flush()

    def channel_for(self, key: str, schema_text: str | None = None) -> int:
        """The channel of a key; `schema_text`: the schema its payloads were written with, when not this version's
        (a log rewritten by `recover` keeps its own)."""
        cid = self._channels.get(key)
        if cid is None:
            mt = topics.msgtype_for_key(key)
            text = schema_text or mt.schema_text
            sid = self._schemas.get((mt.name, text))
            if sid is None:
                sid = self._writer.register_schema(mt.name, "ros2msg", text.encode())
                self._schemas[(mt.name, text)] = sid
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

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


@dataclass
class LogMessage:
    topic: str
    log_time: int
    publish_time: int
    data: bytes
    schema: str | None = None   # the schema text its log holds for its channel (None: not known)

    def decode(self):
        """The payload as today's message type, read by its log's own schema (core/msgs.py `decode_logged`)."""
        return topics.msgtype_for_key(self.topic).decode_logged(self.data, self.schema)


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


def sequence_gaps(messages) -> dict[str, int]:
    """Per topic, the messages its publisher numbered (`seq`: 1, 2, ... per key and process) that the log does not
    hold: the gaps between consecutive numbers, in file order. A number at or below the one before starts a new run
    (the publisher restarted, or one more came, as each `rig acknowledge` does) and counts nothing. CAN frames carry
    no number (can_msgs/msg/Frame); a key outside the rig's tree is not the rig's to count."""
    last: dict[str, int] = {}
    gaps: dict[str, int] = {}
    for m in messages:
        try:
            numbered = topics.msgtype_for_key(m.topic) is not msgs.CanFrame and len(m.data) >= 16
        except KeyError:
            continue
        if not numbered:
            continue
        seq = msgs.seq_of(m.data)
        prev = last.get(m.topic)
        if prev is not None and seq > prev + 1:
            gaps[m.topic] = gaps.get(m.topic, 0) + seq - prev - 1
        last[m.topic] = seq
    return gaps


def other_schema_types(messages) -> set[str]:
    """The message types whose schema in the log is not this version's (a log written by another version of the
    rig); a topic outside the rig's tree is not the rig's to judge."""
    out, seen = set(), set()
    for m in messages:
        if m.topic in seen:
            continue
        seen.add(m.topic)
        try:
            mt = topics.msgtype_for_key(m.topic)
        except KeyError:
            continue
        if m.schema is not None and m.schema != mt.schema_text:
            out.add(mt.short_name)
    return out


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
            texts: dict[int, str | None] = {}
            for schema, channel, message in reader.iter_messages(topics=topics_filter, log_time_order=False):
                if channel.id not in texts:
                    texts[channel.id] = _schema_text(schema)
                out.append(LogMessage(channel.topic, message.log_time, message.publish_time, bytes(message.data),
                                      texts[channel.id]))
            return out, LogReport(recovered=len(out))
        except (McapError, EOFError, ValueError, MemoryError, OSError, KeyError):
            pass
    return _salvage(Path(path), topics_filter)


def _schema_text(schema) -> str | None:
    """A schema record's text (None: no schema, or not text)."""
    if schema is None:
        return None
    try:
        return bytes(schema.data).decode()
    except UnicodeDecodeError:
        return None


_OP_CHUNK, _OP_FOOTER, _OP_STATISTICS = 0x06, 0x02, 0x0B


def _salvage(path: Path, topics_filter) -> tuple[list[LogMessage], LogReport]:
    from mcap.records import Channel, Chunk, Message, Schema, Statistics
    from mcap.stream_reader import StreamReader, breakup_chunk
    data = path.read_bytes()
    report = LogReport(truncated=True)
    schemas: dict[int, str | None] = {}
    channels: dict[int, tuple[str, str | None]] = {}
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
        if isinstance(rec, Schema):
            schemas[rec.id] = _schema_text(rec)
        elif isinstance(rec, Channel):
            channels[rec.id] = (rec.topic, schemas.get(rec.schema_id))
        elif isinstance(rec, Message) and rec.channel_id in channels:
            topic, text = channels[rec.channel_id]
            if wanted is None or topic in wanted:
                out.append(LogMessage(topic, rec.log_time, rec.publish_time, bytes(rec.data), text))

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
        cid = w.channel_for(m.topic, m.schema)
        w._writer.add_message(cid, log_time=m.log_time, data=m.data, publish_time=m.publish_time, sequence=0)
    w.close()
    return len(messages)
