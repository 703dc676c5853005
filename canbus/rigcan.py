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
    """The real-time executor's CAN segment: a TCP server for `RigCanBus` clients in front of a `CanSegment`."""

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
        post = self.ctx.post
        holder = {}

        def attach():
            holder["id"] = self.segment.attach(lambda m, c=conn: self._send_to(c, m), receive_own=(mode == b"R"))

        post(attach)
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
                    post(lambda m=msg: self.segment.submit(holder["id"], m))
        except OSError:
            pass
        finally:
            post(lambda: self.segment.detach(holder.get("id", -1)))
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
