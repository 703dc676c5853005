"""The driver's F/T pipeline: the ATI host on the bus (drivers/ati.py), one poll per control cycle, the host-side
bias (at start and on request), and the processing chain (drivers/ft.py) from a reading to the published wrench
with its flags and events (saturated, overload, status, a reply lost)."""
from __future__ import annotations

import numpy as np

from core import msgs
from devices import ati as A
from drivers.ati import AtiBoard, NetFtBox
from drivers.ft import FtChain, FtConfig

FT_EVENTS = ((msgs.FLAG_FT_SATURATED, "ft_saturated", "a gauge is at the end of its ADC range: the wrench is not the load"),
             (msgs.FLAG_FT_OVERLOAD, "ft_overload", "load beyond the calibration's rated range"),
             (msgs.FLAG_FT_STATUS_ERROR, "ft_status", "the F/T board reports an error"))


class FtPipeline:
    def __init__(self, cfg: FtConfig, sensor: str, port, ctx, rate_hz: float):
        self.cfg = cfg
        self.sensor = sensor
        self.ctx = ctx
        if cfg.protocol == "netft":
            self.host = NetFtBox(port, cfg.base_id, cfg.counts_per_force, cfg.counts_per_torque, short=cfg.netft_short,
                                 rated=tuple(cfg.rated), timeout_s=cfg.reply_timeout_s, now_ns=ctx.now_ns)
        else:
            self.host = AtiBoard(port, cfg.base_id, cfg.calibration_index, timeout_s=cfg.reply_timeout_s,
                                 now_ns=ctx.now_ns)
        self.chain = FtChain(cfg, rate_hz)
        self.gauges = None            # the last reading (raw gauges or counts)
        self.fresh = False            # this cycle's reading has come
        self.replies_lost = 0
        self._flags = 0
        self._bias_acc: list = []
        self.bias_wanted = 0          # readings still wanted for a bias in progress

    @property
    def biased(self) -> bool:
        return self.chain.bias_angle is not None

    def start(self):
        """Sequence: identify the board, read its calibration (drivers/ati.py)."""
        yield from self.host.start()
        self.ctx.event(0, "identified", self.host.describe())

    def new_cycle(self) -> None:
        """A SYNC goes out: this cycle's request first (its turnaround overlaps the SYNC and the TxPDOs)."""
        self.fresh = False
        self.host.poll()

    def start_bias(self, n: int) -> None:
        self._bias_acc = []
        self.bias_wanted = n

    def on_frame(self, msg, joint_angle) -> bool:
        """Feed a frame; True when it completed this cycle's reading. `joint_angle()` gives q for a bias."""
        raw = self.host.on_frame(msg)
        if raw is None:
            return False
        self.gauges = raw
        self.fresh = True
        if self.bias_wanted:
            self._bias_reading(raw, joint_angle)
        return True

    def _bias_reading(self, raw, joint_angle) -> None:
        self._bias_acc.append(raw)
        if len(self._bias_acc) >= self.bias_wanted:
            self.host.set_bias(np.mean(self._bias_acc, axis=0))
            self.chain.bias_angle = joint_angle()
            n, self._bias_acc, self.bias_wanted = len(self._bias_acc), [], 0
            self.ctx.event(0, "ft_biased", f"F/T bias taken from {n} readings at joint angle {self.chain.bias_angle:+.4f} rad")

    def reply_lost(self, cycle: int) -> None:
        """The reading of the cycle that just ended did not come: count and tell."""
        self.replies_lost += 1
        n = self.replies_lost
        if n <= 5 or n % 100 == 0:
            self.ctx.event(1, "ft_reply_lost", f"no F/T reading in cycle {cycle} (total {n})")

    def wrench(self, stamp_ns: int, flags: int, joint_angle: float, stale: bool = False):
        """The Wrench message of the last reading at joint angle q, its flags raised as events once each."""
        host, raw = self.host, self.gauges
        w_sensor = host.wrench(raw)
        ft_flags = self.chain.flags(w_sensor, host.saturated(raw), host.last_status)
        w = self.chain(w_sensor, joint_angle)
        for bit, code, text in FT_EVENTS:
            if ft_flags & bit and not self._flags & bit:
                status = ", ".join(A.status_names(host.last_status)) or "none"
                self.ctx.event(2, code, f"{text}: wrench {np.array2string(w_sensor, precision=3)}, status 0x{host.last_status:04X} ({status})")
        self._flags = ft_flags
        return msgs.Wrench(
            stamp_ns=stamp_ns, frame_id=self.cfg.control_frame or self.sensor,
            force_x=w[0], force_y=w[1], force_z=w[2], torque_x=w[3], torque_y=w[4], torque_z=w[5],
            status=host.last_status, flags=flags | ft_flags | (msgs.FLAG_STALE_SENSOR if stale else 0))
