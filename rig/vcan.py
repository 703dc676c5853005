"""The project's virtual CAN segment (DESIGN.md §4).

* `frame_bits`: the real bit length of a classical CAN frame: 47 + 8n nominal bits (SOF..IFS, 11-bit id)
  plus the stuff bits of *this* frame's bit pattern (CRC-15 computed), from ../shared/reference/epos2.md §4.
* `CanSegment`: the bus model, transport-free: one global frame order, arbitration by identifier among
  frames waiting when the bus goes idle, frame duration at the bit rate, load statistics, fault injection.
  It runs inside the deterministic executor, or inside the hub process of the rig executor.
* `RigCanBus`: a python-can interface (`interface="rigcan"`, channel "host:port") that joins a hub over TCP,
  so the driver, the device emulators and any third-party python-can client (a monitor, the `canopen`
  library) share one segment across processes or containers.
* `CanHub`: the hub component: accepts `RigCanBus` clients and puts their frames through a `CanSegment`.
"""
from __future__ import annotations

import select
import socket
import struct
import threading
from dataclasses import dataclass, field

import can

from rig import msgs, topics
from rig.runtime import Component

DEFAULT_PORT = 29536
DEFAULT_CHANNEL = f"127.0.0.1:{DEFAULT_PORT}"

# ---------------------------------------------------------------------------------------------------
# Bit timing

_CRC_POLY = 0x4599


def _crc_table():
    table = []
    for i in range(256):
        r = i << 7
        for _ in range(8):
            r = ((r << 1) ^ _CRC_POLY) if r & 0x4000 else (r << 1)
        table.append(r & 0x7FFF)
    return table


def _stuff_table():
    """(last bit, run length, byte) -> (last bit, run length, stuff bits), MSB first."""
    table = {}
    for v in (0, 1):
        for n in range(6):
            for byte in range(256):
                lv, ln, s = v, n, 0
                for i in range(7, -1, -1):
                    b = (byte >> i) & 1
                    if b == lv:
                        ln += 1
                    else:
                        lv, ln = b, 1
                    if ln == 5:
                        s += 1
                        lv, ln = 1 - lv, 1
                table[(v, n, byte)] = (lv, ln, s)
    return table


_CRC_TABLE = _crc_table()
_STUFF_TABLE = _stuff_table()
_BITS_CACHE: dict = {}
TRAILER_BITS = 13  # CRC delimiter 1, ACK slot + delimiter 2, EOF 7, IFS 3: never stuffed


def _crc15(bits: int, length: int) -> int:
    crc = 0
    head = length % 8
    for i in range(length - 1, length - 1 - head, -1):
        b = (bits >> i) & 1
        top = ((crc >> 14) & 1) ^ b
        crc = (crc << 1) & 0x7FFF
        if top:
            crc ^= _CRC_POLY
    for i in range((length - head) // 8 - 1, -1, -1):
        byte = (bits >> (8 * i)) & 0xFF
        crc = ((crc << 8) & 0x7FFF) ^ _CRC_TABLE[((crc >> 7) ^ byte) & 0xFF]
    return crc


def _stuff_bits(bits: int, length: int) -> int:
    v, n, s = 1, 0, 0
    head = length % 8
    for i in range(length - 1, length - 1 - head, -1):
        b = (bits >> i) & 1
        if b == v:
            n += 1
        else:
            v, n = b, 1
        if n == 5:
            s += 1
            v, n = 1 - v, 1
    for i in range((length - head) // 8 - 1, -1, -1):
        v, n, ds = _STUFF_TABLE[(v, n, (bits >> (8 * i)) & 0xFF)]
        s += ds
    return s


def frame_bits(arbitration_id: int, dlc: int, data: bytes = b"", extended: bool = False, remote: bool = False) -> int:
    """Bits on the wire for one classical CAN frame, stuff bits of this exact frame included."""
    cache_key = (arbitration_id, dlc, bytes(data), extended, remote)
    hit = _BITS_CACHE.get(cache_key)
    if hit is not None:
        return hit
    payload = b"" if remote else bytes(data[:dlc])
    if extended:
        head = ((arbitration_id >> 18) & 0x7FF) << 20 | 1 << 19 | 1 << 18 | (arbitration_id & 0x3FFFF)
        # SOF(0) + 11 id + SRR + IDE + 18 id + RTR + r1 + r0 + DLC
        bits, length = head, 1 + 11 + 1 + 1 + 18
        bits = (bits << 3) | (int(remote) << 2)
        length += 3
    else:
        bits, length = arbitration_id & 0x7FF, 1 + 11  # leading SOF 0 is implicit in the length
        bits = (bits << 3) | (int(remote) << 2)  # RTR, IDE=0, r0=0
        length += 3
    bits = (bits << 4) | (dlc & 0xF)
    length += 4
    for byte in payload:
        bits = (bits << 8) | byte
        length += 8
    crc = _crc15(bits, length)
    bits = (bits << 15) | crc
    length += 15
    total = length + _stuff_bits(bits, length) + TRAILER_BITS
    if len(_BITS_CACHE) > 50_000:
        _BITS_CACHE.clear()
    _BITS_CACHE[cache_key] = total
    return total


def nominal_bits(dlc: int, extended: bool = False) -> int:
    return (67 if extended else 47) + 8 * dlc


def worst_case_bits(dlc: int) -> int:
    """Upper bound for an 11-bit frame: 47 + 8n + floor((34 + 8n - 1)/4) (epos2.md §4)."""
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def msg_bits(msg: can.Message) -> int:
    return frame_bits(msg.arbitration_id, msg.dlc, msg.data, msg.is_extended_id, msg.is_remote_frame)


# ---------------------------------------------------------------------------------------------------
# The segment model

@dataclass
class Faults:
    """Fault injection on the segment: drop frames by id, corrupt them (error frame + retransmission),
    delay a node's frames, or hold a node bus-off (its frames never reach the wire)."""
    drop_ids: set = field(default_factory=set)
    corrupt_ids: set = field(default_factory=set)
    delay_ns: dict = field(default_factory=dict)  # node id -> extra delay
    bus_off_nodes: set = field(default_factory=set)


ERROR_FRAME_BITS = 20  # 6 flag + up to 6 echo + 8 delimiter; worst case used for the bus time


class CanSegment:
    """One CAN segment: global order, arbitration by identifier, bit-exact durations, statistics."""

    def __init__(self, ctx, bitrate: int = 1_000_000, name: str = "can0"):
        self.ctx = ctx
        self.name = name
        self.bitrate = bitrate
        self.faults = Faults()
        self._nodes: dict[int, object] = {}
        self._next_node = 0
        self._pending: list[tuple] = []
        self._busy_until = 0
        self._arbitration_armed = False
        self._order = 0
        self.frames = 0
        self.bits = 0
        self.busy_ns = 0
        self.arbitrations_lost = 0
        self.dropped = 0
        self.error_frames = 0
        self.t_start = ctx.now_ns()

    def attach(self, deliver, receive_own: bool = False) -> int:
        node_id = self._next_node
        self._next_node += 1
        self._nodes[node_id] = (deliver, receive_own)
        return node_id

    def detach(self, node_id: int) -> None:
        self._nodes.pop(node_id, None)
        self._pending = [p for p in self._pending if p[3] != node_id]

    def submit(self, node_id: int, msg: can.Message) -> None:
        if node_id in self.faults.bus_off_nodes:
            self.dropped += 1
            return
        t = self.ctx.now_ns() + self.faults.delay_ns.get(node_id, 0)
        self._order += 1
        key = (msg.arbitration_id if not msg.is_extended_id else (msg.arbitration_id >> 18)) << 1 | int(msg.is_remote_frame)
        self._pending.append((key, self._order, t, node_id, msg))
        if not self._arbitration_armed:
            self._arbitration_armed = True
            self.ctx.call_at(max(t, self._busy_until), self._arbitrate)

    def _arbitrate(self) -> None:
        """Put pending frames on the wire in identifier order. The bus timeline is the model's own: a frame
        starts when the bus went idle (or when it was queued), not when a late wall-clock wake-up looks at it,
        and frames whose end is already past are delivered at once (the hub catches up instead of starving
        low-priority identifiers)."""
        now = self.ctx.now_ns()
        while self._pending:
            start = max(self._busy_until, min(p[2] for p in self._pending))
            if start > now:
                self.ctx.call_at(start, self._arbitrate)
                return
            ready = [p for p in self._pending if p[2] <= start]
            winner = min(ready)
            self.arbitrations_lost += len(ready) - 1
            self._pending.remove(winner)
            msg, node_id = winner[4], winner[3]
            nbits = msg_bits(msg)
            if msg.arbitration_id in self.faults.corrupt_ids:
                # an error frame destroys it half-way; the controller retransmits automatically
                self._occupy(start, nbits // 2 + ERROR_FRAME_BITS)
                self.error_frames += 1
                self.faults.corrupt_ids.discard(msg.arbitration_id)
                self._pending.append(winner)
                continue
            self._occupy(start, nbits)
            if self._busy_until > now:
                self.ctx.call_at(self._busy_until, self._frame_end, node_id, msg)
                return
            self._deliver(node_id, msg, self._busy_until)
        self._arbitration_armed = False

    def _occupy(self, start: int, nbits: int) -> None:
        duration = nbits * 1_000_000_000 // self.bitrate
        self._busy_until = start + duration
        self.bits += nbits
        self.busy_ns += duration

    def _frame_end(self, sender: int, msg: can.Message) -> None:
        self._deliver(sender, msg, self._busy_until)
        self._arbitrate()

    def _deliver(self, sender: int, msg: can.Message, t_end: int) -> None:
        if msg.arbitration_id in self.faults.drop_ids:
            self.dropped += 1
            return
        self.frames += 1
        out = can.Message(timestamp=t_end / 1e9, arbitration_id=msg.arbitration_id, data=msg.data, dlc=msg.dlc,
                          is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                          channel=self.name)
        for node_id, (deliver, own) in list(self._nodes.items()):
            if node_id != sender or own:
                deliver(out)

    def load(self) -> float:
        elapsed = self.ctx.now_ns() - self.t_start
        return self.busy_ns / elapsed if elapsed > 0 else 0.0

    def stats(self) -> msgs.CanStats:
        return msgs.CanStats(frames=self.frames, bits=self.bits, busy_ns=self.busy_ns, load=self.load(),
                             arbitrations_lost=self.arbitrations_lost, dropped=self.dropped, bitrate=self.bitrate)


class SegmentPort:
    """A component's attachment to an in-process segment (deterministic executor)."""

    def __init__(self, segment: CanSegment):
        self.segment = segment
        self._handlers: list = []
        self.node_id = segment.attach(self._deliver)

    def _deliver(self, msg):
        for h in self._handlers:
            h(msg)

    def send(self, msg: can.Message) -> None:
        self.segment.submit(self.node_id, msg)

    def on_frame(self, handler) -> None:
        self._handlers.append(handler)


# ---------------------------------------------------------------------------------------------------
# Cross-process transport: hub and python-can client

_REC = struct.Struct("<QqIBB8s")  # seq, t_ns, arbitration id, flags (1 ext, 2 rtr, 4 err), dlc, data
REC_SIZE = _REC.size


def _pack(msg: can.Message, seq: int, t_ns: int) -> bytes:
    flags = int(msg.is_extended_id) | int(msg.is_remote_frame) << 1 | int(msg.is_error_frame) << 2
    return _REC.pack(seq, t_ns, msg.arbitration_id, flags, msg.dlc, bytes(msg.data).ljust(8, b"\x00"))


def _unpack(rec: bytes, channel: str) -> tuple[int, can.Message]:
    seq, t_ns, arb, flags, dlc, data = _REC.unpack(rec)
    return seq, can.Message(timestamp=t_ns / 1e9, arbitration_id=arb, is_extended_id=bool(flags & 1),
                            is_remote_frame=bool(flags & 2), is_error_frame=bool(flags & 4), dlc=dlc,
                            data=data[:dlc] if not flags & 2 else b"", channel=channel)


def parse_channel(channel: str | None) -> tuple[str, int]:
    host, _, port = (channel or DEFAULT_CHANNEL).rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"rigcan channel must be 'host:port', got {channel!r}")
    return host, int(port)


class RigCanBus(can.BusABC):
    """python-can interface for the rig's virtual segment: `can.Bus(interface="rigcan", channel="127.0.0.1:29536")`."""

    def __init__(self, channel: str | None = None, receive_own_messages: bool = False, connect_timeout: float = 5.0,
                 **kwargs):
        host, port = parse_channel(channel)
        self.channel_info = f"rigcan segment at {host}:{port}"
        try:
            self._sock = socket.create_connection((host, port), timeout=connect_timeout)
        except OSError as exc:
            raise can.CanInitializationError(f"no rig CAN hub at {host}:{port} ({exc})") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.setblocking(True)
        self._sock.settimeout(None)
        self._sock.sendall(b"R" if receive_own_messages else b"N")
        self._buf = bytearray()
        self._send_lock = threading.Lock()
        self._seq = 0
        self.channel = f"{host}:{port}"
        super().__init__(channel=self.channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._send_lock:
            self._seq += 1
            try:
                self._sock.sendall(_pack(msg, self._seq, int((msg.timestamp or 0) * 1e9)))
            except OSError as exc:
                raise can.CanOperationError(f"rig CAN hub connection lost: {exc}") from None

    def _recv_internal(self, timeout):
        while len(self._buf) < REC_SIZE:
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return None, False
            try:
                chunk = self._sock.recv(65536)
            except OSError as exc:
                raise can.CanOperationError(f"rig CAN hub connection lost: {exc}") from None
            if not chunk:
                raise can.CanOperationError("rig CAN hub closed the connection")
            self._buf.extend(chunk)
        rec = bytes(self._buf[:REC_SIZE])
        del self._buf[:REC_SIZE]
        _, msg = _unpack(rec, self.channel)
        return msg, False

    def shutdown(self) -> None:
        try:
            self._sock.close()
        finally:
            super().shutdown()


class CanHub(Component):
    """The rig executor's CAN segment: a TCP server for `RigCanBus` clients in front of a `CanSegment`."""

    name = "canbus"

    def __init__(self, listen: str = DEFAULT_CHANNEL, bitrate: int = 1_000_000, stats_period_s: float = 1.0):
        self.host, self.port = parse_channel(listen)
        self.bitrate = bitrate
        self.stats_period_s = stats_period_s
        self._server = None
        self._clients: dict[int, socket.socket] = {}
        self._lock = threading.Lock()
        self.segment = None

    def setup(self, ctx):
        self.ctx = ctx
        self.segment = CanSegment(ctx, bitrate=self.bitrate, name=f"{self.host}:{self.port}")
        self._server = socket.create_server((self.host, self.port), reuse_port=False)
        self._server.settimeout(0.2)
        self._running = True
        threading.Thread(target=self._accept, name="can-hub-accept", daemon=True).start()
        ctx.call_every(int(self.stats_period_s * 1e9), self._publish_stats)

    def _publish_stats(self):
        self.ctx.publish(self.ctx.key(topics.CAN_STATS), self.segment.stats())

    def _accept(self):
        while self._running:
            try:
                conn, _ = self._server.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(None)
            threading.Thread(target=self._serve, args=(conn,), name="can-hub-client", daemon=True).start()

    def _serve(self, conn: socket.socket):
        mode = conn.recv(1)
        inbox = self.ctx._base._inbox
        holder = {}

        def attach():
            holder["id"] = self.segment.attach(lambda m, c=conn: self._send_to(c, m), receive_own=(mode == b"R"))

        inbox.put(("can", (lambda _m: attach(), None)))
        buf = bytearray()
        try:
            while self._running:
                chunk = conn.recv(65536)
                if not chunk:
                    break
                buf.extend(chunk)
                while len(buf) >= REC_SIZE:
                    _, msg = _unpack(bytes(buf[:REC_SIZE]), self.segment.name)
                    del buf[:REC_SIZE]
                    inbox.put(("can", (lambda m: self.segment.submit(holder["id"], m), msg)))
        except OSError:
            pass
        finally:
            inbox.put(("can", (lambda _m: self.segment.detach(holder.get("id", -1)), None)))
            conn.close()

    def _send_to(self, conn: socket.socket, msg: can.Message):
        try:
            conn.sendall(_pack(msg, self.segment.frames, int(msg.timestamp * 1e9)))
        except OSError:
            pass  # the reader thread notices the closed client and detaches it

    def finish(self):
        self._running = False
        if self._server:
            self._server.close()
