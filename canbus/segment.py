"""The CAN segment model, transport-free (docs/architecture.md §4).

`CanSegment`: one global frame order, arbitration by identifier among frames waiting when the bus goes idle,
frame duration at the bit rate, load statistics, fault injection. It runs inside the deterministic executor,
or inside the hub process of the real-time executor (canbus/rigcan.py). Its context only needs `now_ns` and
`call_at`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import can

from canbus.bittiming import msg_bits
from core import msgs


@dataclass
class Faults:
    """Fault injection on the segment: drop frames by id, corrupt them (error frame + retransmission),
    delay a node's frames, or hold a node bus-off (its frames never reach the wire)."""
    drop_ids: set = field(default_factory=set)
    corrupt_ids: set = field(default_factory=set)
    delay_ns: dict = field(default_factory=dict)  # node id -> extra delay
    bus_off_nodes: set = field(default_factory=set)


ERROR_FRAME_BITS = 20  # 6 flag + up to 6 echo + 8 delimiter; worst case used for the bus time
TARGETS_CACHE = 4096  # (sender, identifier) pairs whose receivers `_deliver` keeps; a bus uses a few dozen
TX_QUEUE = 64          # frames a node may have waiting for the bus (a controller's transmit queue; socketcan's
                       # txqueuelen is 10 by default): a flooding node loses its own frames, counted as dropped


class CanSegment:
    """One CAN segment: global order, arbitration by identifier, bit-exact durations, statistics."""

    def __init__(self, ctx, bitrate: int = 1_000_000, name: str = "can0"):
        self.ctx = ctx
        self.name = name
        self.bitrate = bitrate
        self.faults = Faults()
        self._receivers: tuple = ()   # (node, deliver, receive_own, accepted ids or None) of every attached node, in
                                      # attach order; a new tuple on each change, so a delivery in progress goes on
                                      # over the nodes it began with
        self._next_node = 0
        self._targets: dict = {}       # (sender, identifier) -> the deliver functions a frame reaches, for `_receivers`
        self._targets_of = None        # the `_receivers` tuple `_targets` was made from
        self._pending: list[tuple] = []
        self._queued: dict[int, int] = {}   # node -> its frames in _pending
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
        self._receivers += ((node_id, deliver, receive_own, None),)
        return node_id

    def retarget(self, node_id: int, deliver) -> None:
        """The node's frames go to `deliver` from now on (a port with one handler hands the segment that handler)."""
        self._receivers = tuple((n, deliver if n == node_id else d, own, ids) for n, d, own, ids in self._receivers)

    def accept(self, node_id: int, ids) -> None:
        """The node's acceptance filter: only frames with these identifiers reach it (None: all), as a CAN
        controller's acceptance filter keeps from its software the frames it has no use for."""
        ids = None if ids is None else frozenset(ids)
        self._receivers = tuple((n, d, own, ids if n == node_id else a) for n, d, own, a in self._receivers)

    def detach(self, node_id: int) -> None:
        """The node leaves: it hears nothing more; what it already queued still goes out, as from a controller's
        transmit queue (a driver's last quick stop, sent as its process ends, is not lost to the race)."""
        self._receivers = tuple(r for r in self._receivers if r[0] != node_id)

    def submit(self, node_id: int, msg: can.Message) -> bool:
        """Queue a frame for the bus; False (and counted as dropped) when the node is bus-off or its transmit queue
        holds TX_QUEUE frames already."""
        queued = self._queued.get(node_id, 0)
        if node_id in self.faults.bus_off_nodes or queued >= TX_QUEUE:
            self.dropped += 1
            return False
        self._queued[node_id] = queued + 1
        t = self.ctx.now_ns() + self.faults.delay_ns.get(node_id, 0)
        self._order += 1
        key = (msg.arbitration_id if not msg.is_extended_id else (msg.arbitration_id >> 18)) << 1 | int(msg.is_remote_frame)
        self._pending.append((key, self._order, t, node_id, msg))
        if not self._arbitration_armed:
            self._arbitration_armed = True
            self.ctx.call_at(max(t, self._busy_until), self._arbitrate)
        return True

    def _arbitrate(self) -> None:
        """Put pending frames on the wire in identifier order. The bus timeline is the model's own: a frame
        starts when the bus went idle (or when it was queued), not when a late wall-clock wake-up looks at it,
        and frames whose end is already past are delivered at once (the hub catches up instead of starving
        low-priority identifiers)."""
        now = self.ctx.now_ns()
        pending = self._pending
        while pending:
            if len(pending) == 1:   # the usual case: one frame waiting, no arbitration to decide
                winner = pending[0]
                start = max(self._busy_until, winner[2])
                if start > now:
                    self.ctx.call_at(start, self._arbitrate)
                    return
                pending.clear()
            else:
                start = max(self._busy_until, min(p[2] for p in pending))
                if start > now:
                    self.ctx.call_at(start, self._arbitrate)
                    return
                ready = [p for p in pending if p[2] <= start]
                winner = min(ready)
                self.arbitrations_lost += len(ready) - 1
                pending.remove(winner)
            msg, node_id = winner[4], winner[3]
            nbits = msg_bits(msg)
            if msg.arbitration_id in self.faults.corrupt_ids:
                # an error frame destroys it half-way; the controller retransmits automatically
                self._occupy(start, nbits // 2 + ERROR_FRAME_BITS)
                self.error_frames += 1
                self.faults.corrupt_ids.discard(msg.arbitration_id)
                self._pending.append(winner)
                continue
            if node_id in self._queued:
                self._queued[node_id] -= 1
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
        arb = msg.arbitration_id
        receivers = self._receivers
        if self._targets_of is not receivers:   # attached, detached, retargeted or filtered since: made again
            self._targets, self._targets_of = {}, receivers
        targets = self._targets.get((sender, arb))
        if targets is None:
            if len(self._targets) >= TARGETS_CACHE:   # a flood of identifiers: start the table again
                self._targets = {}
            targets = self._targets[(sender, arb)] = tuple(
                deliver for node_id, deliver, own, accepted in receivers
                if (node_id != sender or own) and (accepted is None or arb in accepted))
        for deliver in targets:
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
        # one handler (the usual case): the segment calls it directly, without the fan-out
        self.segment.retarget(self.node_id, handler if len(self._handlers) == 1 else self._deliver)

    def accept(self, ids) -> None:
        self.segment.accept(self.node_id, ids)
