"""The `rigcan` python-can interface and its hub: the virtual segment across processes (docs/architecture.md §4).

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

import can

from canbus.segment import CanSegment
from core import topics
from core.component import Component

DEFAULT_PORT = 29536
DEFAULT_CHANNEL = f"127.0.0.1:{DEFAULT_PORT}"


_REC = struct.Struct("<QqIBB8s")  # seq, t_ns, arbitration id, flags (1 ext, 2 rtr, 4 err), dlc, data
REC_SIZE = _REC.size
FILTER = 0x80          # flags of a client's acceptance-filter record (not a frame): see `filter_records`
FILTER_ALL = 0xFFFF    # its arbitration-id field: accept every frame
FILTER_CHUNKS = 32     # otherwise the field is the chunk k of a 2048-bit map, the data its 64 bits (ids 64k .. 64k+63)


def _pack(msg: can.Message, seq: int, t_ns: int) -> bytes:
    flags = int(msg.is_extended_id) | int(msg.is_remote_frame) << 1 | int(msg.is_error_frame) << 2
    return _REC.pack(seq, t_ns, msg.arbitration_id, flags, msg.dlc, bytes(msg.data).ljust(8, b"\x00"))


def _unpack(rec: bytes, channel: str) -> tuple[int, can.Message]:
    return _from_fields(_REC.unpack(rec), channel)


def _from_fields(fields: tuple, channel: str) -> tuple[int, can.Message]:
    seq, t_ns, arb, flags, dlc, data = fields
    return seq, can.Message(timestamp=t_ns / 1e9, arbitration_id=arb, is_extended_id=bool(flags & 1),
                            is_remote_frame=bool(flags & 2), is_error_frame=bool(flags & 4), dlc=dlc,
                            data=data[:dlc] if not flags & 2 else b"", channel=channel)


def filter_records(ids) -> bytes:
    """A client's acceptance filter on the wire: the identifiers (0..0x7FF) it wants as a 2048-bit map in
    FILTER_CHUNKS records, or one FILTER_ALL record for None (every frame)."""
    if ids is None:
        return _REC.pack(0, 0, FILTER_ALL, FILTER, 0, bytes(8))
    bits = 0
    for i in ids:
        if not 0 <= i <= 0x7FF:
            raise ValueError(f"acceptance filter ids are 11-bit, got {i:#x}")
        bits |= 1 << i
    raw = bits.to_bytes(256, "little")
    return b"".join(_REC.pack(0, 0, k, FILTER, 8, raw[8 * k:8 * k + 8]) for k in range(FILTER_CHUNKS))


class _FilterReader:
    """The hub's side of `filter_records`: gathers the chunks, returns the id set (or None: all) once complete."""

    def __init__(self):
        self.bits = 0

    def add(self, chunk: int, data: bytes):
        if chunk == FILTER_ALL:
            self.bits = 0
            return None, True
        if not 0 <= chunk < FILTER_CHUNKS:
            raise ValueError(f"acceptance filter chunk {chunk} outside 0..{FILTER_CHUNKS - 1}")
        self.bits |= int.from_bytes(data, "little") << (64 * chunk)
        if chunk < FILTER_CHUNKS - 1:
            return None, False
        ids, self.bits = frozenset(i for i in range(2048) if self.bits >> i & 1), 0
        return ids, True


def parse_channel(channel: str | None) -> tuple[str, int]:
    host, _, port = (channel or DEFAULT_CHANNEL).rpartition(":")
    if not host or not port.isdigit() or int(port) > 65535:
        raise ValueError(f"rigcan channel must be 'host:port' with a port 0 .. 65535, got {channel!r}")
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

    def accept(self, ids) -> None:
        """The rig's segment routes by identifier: from now on the hub sends this client only frames with these
        11-bit identifiers (None: all), as a CAN controller's acceptance filter (canbus/segment.py `accept`)."""
        with self._send_lock:
            try:
                self._sock.sendall(filter_records(ids))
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


CLIENT_BUFFER = 64 * REC_SIZE   # bytes the hub holds for a client that does not read (~64 frames, 6 bus cycles)
SEND_BUFFER = 32 * 1024         # the kernel's buffer per client: ~1 000 frames, 0.1-0.3 s of a full bus
SLOW_CLIENT_S = 1.0             # a client whose frames wait this long is disconnected (the bus goes on without it)


class _Client:
    """The hub's side of one connection: a non-blocking socket and what it could not take yet (bounded)."""

    def __init__(self, conn: socket.socket):
        self.conn = conn
        self.out = bytearray()
        self.waiting_since = None   # s (the hub's clock) since when `out` has not drained
        self.dropped = 0
        self.closed = False


class CanHub(Component):
    """The real-time executor's CAN segment: a TCP server for `RigCanBus` clients in front of a `CanSegment`. The hub
    never waits for a client: frames a client does not read are held up to CLIENT_BUFFER, then dropped and counted,
    and a client that reads nothing for SLOW_CLIENT_S is disconnected; a flooding client loses its own frames past its
    transmit queue (canbus.segment.TX_QUEUE), as a CAN controller does."""

    name = "canbus"

    def __init__(self, listen: str = DEFAULT_CHANNEL, bitrate: int = 1_000_000, stats_period_s: float = 1.0):
        self.host, self.port = parse_channel(listen)
        self.bitrate = bitrate
        self.stats_period_s = stats_period_s
        self._server = None
        self.segment = None
        self.dropped_to_clients = 0
        self.disconnected = 0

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
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)   # a stalled reader shows in ms, not MB
            conn.settimeout(None)
            threading.Thread(target=self._serve, args=(conn,), name="can-hub-client", daemon=True).start()

    def _serve(self, conn: socket.socket):
        mode = conn.recv(1)
        conn.setblocking(False)   # the hub's sends never wait; this thread waits in select
        post = self.ctx.post
        holder = {}
        client = _Client(conn)

        def attach():
            holder["id"] = self.segment.attach(lambda m: self._send_to(client, m), receive_own=(mode == b"R"))

        post(attach)
        buf = bytearray()
        filters = _FilterReader()
        try:
            while self._running and not client.closed:
                if not select.select([conn], [], [], 0.2)[0]:
                    continue
                try:
                    chunk = conn.recv(65536)
                except BlockingIOError:
                    continue
                if not chunk:
                    break
                buf.extend(chunk)
                while len(buf) >= REC_SIZE:
                    fields = _REC.unpack_from(buf)
                    del buf[:REC_SIZE]
                    if fields[3] & FILTER:
                        ids, done = filters.add(fields[2], fields[5])
                        if done:
                            post(lambda ids=ids: self.segment.accept(holder["id"], ids))
                        continue
                    _, msg = _from_fields(fields, self.segment.name)
                    post(lambda m=msg: self.segment.submit(holder["id"], m))
        except OSError:
            pass
        finally:
            post(lambda: self.segment.detach(holder.get("id", -1)))
            conn.close()

    def _send_to(self, client: _Client, msg: can.Message):
        if client.closed:
            return
        rec = _pack(msg, self.segment.frames, int(msg.timestamp * 1e9))
        out = client.out
        if len(out) + REC_SIZE <= CLIENT_BUFFER:
            out += rec
        else:
            client.dropped += 1
            self.dropped_to_clients += 1
        try:
            sent = client.conn.send(out)
        except BlockingIOError:
            sent = 0
        except OSError:
            client.closed = True   # the reader thread notices and detaches it
            return
        del out[:sent]
        now = self.ctx.now_ns() / 1e9
        if not out:
            client.waiting_since = None
        elif client.waiting_since is None or sent:
            client.waiting_since = now
        elif now - client.waiting_since > SLOW_CLIENT_S:
            client.closed = True
            self.disconnected += 1
            self.ctx.event(1, "can_client_dropped", f"a rigcan client read nothing for {SLOW_CLIENT_S:g} s: "
                                                    f"disconnected ({client.dropped} frames dropped for it)")
            try:
                client.conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def finish(self):
        self._running = False
        if self._server:
            self._server.close()
