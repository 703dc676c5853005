"""The rigcan hub never waits for a client (canbus/rigcan.py): one that stops reading loses frames past its buffer
and is disconnected, while the others keep the bus; one that floods loses its own frames past its transmit queue."""
from __future__ import annotations

import socket
import threading
import time

import can

from canbus.rigcan import SLOW_CLIENT_S, CanHub
from canbus.segment import TX_QUEUE
from executors.realtime import RealtimeRunner
from tests.conftest import free_port, wait_for


class _Hub:
    def __init__(self, bitrate: int = 1_000_000):
        self.channel = f"127.0.0.1:{free_port()}"
        self.runner = RealtimeRunner("hubtest", None, process="canbus")
        self.hub = CanHub(listen=self.channel, bitrate=bitrate)
        self.runner.add(self.hub)
        self.thread = threading.Thread(target=self.runner.run, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.runner.stop()
        self.thread.join(10)
        self.runner.finish()


def test_a_client_that_stops_reading_is_dropped_and_the_bus_goes_on():
    with _Hub() as h:
        host, port = h.channel.split(":")
        stalled = socket.socket()
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stalled.connect((host, int(port)))
        stalled.sendall(b"N")   # then it never reads
        sender = can.Bus(interface="rigcan", channel=h.channel)
        reader = can.Bus(interface="rigcan", channel=h.channel)
        got = []
        stop = threading.Event()

        def read():
            while not stop.is_set():
                m = reader.recv(0.1)
                if m is not None:
                    got.append(m)
        t = threading.Thread(target=read, daemon=True)
        t.start()
        try:
            # how soon the kernel's buffers fill depends on the host's speed; the hub's clock starts when they have
            # (it holds frames, then drops them): from there it waits SLOW_CLIENT_S, and no longer
            t0 = time.monotonic()
            t_full = None
            while time.monotonic() - t0 < 20.0 and not h.hub.disconnected:
                for _ in range(20):
                    sender.send(can.Message(arbitration_id=0x6A0, data=bytes(8), is_extended_id=False))
                if t_full is None and h.hub.dropped_to_clients:
                    t_full = time.monotonic()
                time.sleep(0.002)
            t_dropped = time.monotonic()
            n_before = len(got)
            for _ in range(50):   # the bus still carries frames to the client that reads
                sender.send(can.Message(arbitration_id=0x6A1, data=bytes(2), is_extended_id=False))
            assert wait_for(lambda: sum(m.arbitration_id == 0x6A1 for m in got) == 50, 5.0)
        finally:
            stop.set()
            t.join(2)
            sender.shutdown()
            reader.shutdown()
        assert h.hub.disconnected == 1 and h.hub.dropped_to_clients > 0
        assert t_full is not None
        assert 0.5 * SLOW_CLIENT_S < t_dropped - t_full < SLOW_CLIENT_S + 1.0
        assert n_before > 1000   # the reading client had every frame meanwhile, or those the flood did not lose
        stalled.settimeout(2.0)
        data = b""
        try:
            while chunk := stalled.recv(65536):
                data += chunk
        except OSError:
            pass
        stalled.close()   # the hub closed its side: the stalled client's stream ended (recv gave b"")


def test_a_flooding_client_loses_its_own_frames_past_its_transmit_queue():
    # at 125 kbit/s (~1 100 frames/s) the flood outruns the bus however slowly the host hands the hub its frames
    with _Hub(bitrate=125_000) as h:
        flood = can.Bus(interface="rigcan", channel=h.channel)
        other = can.Bus(interface="rigcan", channel=h.channel)
        try:
            for _ in range(5000):   # 0x001 beats every other id in arbitration: a real flood starves the bus
                flood.send(can.Message(arbitration_id=0x001, data=bytes(8), is_extended_id=False))
            assert wait_for(lambda: h.hub.segment.dropped > 0, 5.0)
            # the flood's backlog is bounded: the other node's frame is on the bus within the queue's bus time
            t0 = time.monotonic()
            other.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))
            m = None
            while m is None or m.arbitration_id != 0x181:
                m = flood.recv(2.0)
                assert m is not None
            waited = time.monotonic() - t0
        finally:
            flood.shutdown()
            other.shutdown()
        seg = h.hub.segment
        elapsed_s = (seg.ctx.now_ns() - seg.t_start) / 1e9
        # what the flood got through is what a 1 Mbit/s bus carries (8-byte frames: >= 111 bits each) and no more;
        # the rest was dropped at its own queue
        assert 0 < seg.frames <= elapsed_s * seg.bitrate / 111 + TX_QUEUE
        assert seg.dropped == 5000 - (seg.frames - 1) - sum(seg._queued.values())
        assert waited < 1.0


def test_the_hub_sends_a_client_with_an_acceptance_filter_only_its_identifiers():
    """`RigCanBus.accept` (what an emulator's port calls): the hub routes by identifier, the other clients still
    get every frame, and accept(None) restores all."""
    with _Hub() as h:
        sender, filtered, everything = (can.Bus(interface="rigcan", channel=h.channel) for _ in range(3))
        try:
            filtered.accept({0x080, 0x181})
            # each client is attached by the hub's loop when its thread has read the client's first byte: a frame
            # sent before then does not reach it (a node that joins a bus late misses what went before)
            assert wait_for(lambda: len(h.hub.segment._receivers) == 3
                            and any(ids is not None for *_, ids in h.hub.segment._receivers), 5.0)

            def burst(cobs):
                for cob in cobs:
                    sender.send(can.Message(arbitration_id=cob, data=bytes(2), is_extended_id=False))

            def drain(bus, n):
                got = []
                t0 = time.monotonic()
                while len(got) < n and time.monotonic() - t0 < 5.0:
                    m = bus.recv(0.1)
                    if m is not None:
                        got.append(m.arbitration_id)
                return got
            burst((0x080, 0x181, 0x281, 0x7F0, 0x181))   # frames waiting together go in identifier order
            assert sorted(drain(everything, 5)) == [0x080, 0x181, 0x181, 0x281, 0x7F0]
            assert sorted(drain(filtered, 3)) == [0x080, 0x181, 0x181]
            filtered.accept(None)
            assert wait_for(lambda: all(ids is None for *_, ids in h.hub.segment._receivers), 5.0)
            burst((0x7F0,))
            assert drain(filtered, 1) == [0x7F0] and drain(everything, 1) == [0x7F0]
        finally:
            for bus in (sender, filtered, everything):
                bus.shutdown()
