"""Human-operator emulator: the CNS side of the limb (docs/architecture.md §2). Publishes the intention q_h(t) and the limb
impedance (5.2); the limb's mechanics act inside the plant.

Profiles (ch. 5.5 / 6.5 experiments, Fig. 5.16): `point_to_point` moves the intention from the start angle to a
target angle; `forward_back` moves it to target 1 and back to target 2. Each move is a minimum-jerk profile
(Flash & Hogan 1985), the usual model of a voluntary point-to-point hand movement. The script's clock starts
when the hand first feels the robot hold the wrist: the stamp of the driver's `ready` event (the drive enabled,
holding the wrist), so the script starts at the same instant however late that event reaches the emulator.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from control.trajectory import min_jerk
from core import msgs, topics
from core.component import Component


@dataclass
class Intention:
    profile: str = "point_to_point"      # point_to_point or forward_back
    start: float = 0.0                   # rad, q_h before the first move
    targets: list = field(default_factory=lambda: [0.5])  # rad, one (point_to_point) or two (forward_back) angles
    t_start: float = 1.0       # s after the robot is ready
    move_time: float = 2.0     # s per move
    hold_time: float = 2.0     # s between moves
    stiffness: float = 5.0     # N m/rad, K_h
    damping: float = 0.1       # N m s/rad, C_h

    def __post_init__(self):
        if self.profile not in ("point_to_point", "forward_back"):
            raise ValueError(f"unknown intention profile {self.profile!r} (point_to_point, forward_back)")
        if self.profile == "point_to_point" and len(self.targets) != 1:
            raise ValueError("point_to_point takes one target angle")
        if self.profile == "forward_back" and len(self.targets) != 2:
            raise ValueError("forward_back takes two target angles")
        if self.move_time <= 0:
            raise ValueError("move_time must be positive")

    def at(self, t: float) -> tuple[float, float]:
        """(q_h, q_h') at script time t."""
        q, t_move = self.start, self.t_start
        for target in self.targets:
            if t < t_move:
                return q, 0.0
            if t < t_move + self.move_time:
                p, v, _ = min_jerk((t - t_move) / self.move_time)   # normalised: per unit of move_time
                return float(q + (target - q) * p), float((target - q) * v / self.move_time)
            q = target
            t_move += self.move_time + self.hold_time
        return q, 0.0

    @property
    def final_target(self) -> float:
        return self.targets[-1]


class HumanOperator(Component):
    name = "human"

    def __init__(self, intention: Intention, joint: str = "wrist", period_s: float = 0.005):
        self.intention = intention
        self.joint = joint
        self.period_s = period_s
        self.t_ready = None

    def setup(self, ctx):
        self.ctx = ctx
        self.k_intent = ctx.key(topics.HUMAN_INTENT)
        ctx.subscribe(ctx.key(topics.EVENTS, source="driver"), self.on_driver_event)
        ctx.call_every(int(self.period_s * 1e9), self.tick)

    def on_driver_event(self, key, msg):
        if self.t_ready is None and msg.code == "ready":
            self.t_ready = msg.stamp_ns

    def script_time(self) -> float | None:
        return None if self.t_ready is None else (self.ctx.now_ns() - self.t_ready) / 1e9

    def tick(self):
        t = self.script_time()
        q_h, rate = self.intention.at(t) if t is not None else (self.intention.start, 0.0)
        self.ctx.publish(self.k_intent, msgs.HumanIntent(intention=q_h, intention_rate=rate,
                                                         stiffness=self.intention.stiffness,
                                                         damping=self.intention.damping, active=True))
