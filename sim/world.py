"""The simulated world as one component: MuJoCo wrist plant, emulated EPOS2 and ATI on CAN, the limb's mechanics.

Physics runs at params.physics_dt (1 kHz default). Each step: the EPOS2 drive computes the motor torque from its
encoder reading; the human limb (5.2) acts on the hand from the latest intention; the plant steps. The limb's
spring-damper is physics and stays here; only the CNS's commands (intention, impedance, motor noise) and what the
hand feels (`human/feel`, every feel_period_s) cross the network (sim/person.py).
"""
from __future__ import annotations

from core import conventions, msgs, topics
from core.component import Component
from devices.ati import FtBoard
from sim.ati import emulated_board
from sim.environments import limb_force
from sim.epos2 import Epos2Emulator
from plants.params import WristParams
from sim.plant import InstabilityWatch, WristPlant


INTENT_EXTRAPOLATE_S = 0.05  # the hand follows the last intention rate at most this long (the CNS sends every 5 ms)
INTENT_LOST_S = 0.5          # no intention for this long: the person has let go (the emulator died or hangs)


class SimWorld(Component):
    name = "sim"

    def __init__(self, params: WristParams = WristParams(), node_id: int = 1, channel: str = "can0",
                 joint: str = "wrist", ft: FtBoard = FtBoard(), bus_bitrate: int = 1_000_000,
                 truth_every: int = 1, clock_period_s: float = 0.1, feel_period_s: float = 0.005):
        self.params = params
        self.plant = WristPlant(params)
        self.unstable = InstabilityWatch(self.plant.data)
        self.halted = False   # the plant diverged: held still at its last finite state (InstabilityWatch)
        self.epos = Epos2Emulator(node_id, params)
        self.ati = emulated_board(ft, bus_bitrate)
        self.channel = channel
        self.joint = joint
        self.truth_every = truth_every
        self.clock_period_s = clock_period_s
        self.feel_period_s = feel_period_s
        self.intent = None
        self._intent_t = 0
        self.hand_lost = False
        self.steps = 0
        self.t0 = None

    @property
    def epos2_nodes(self) -> list:
        """The emulated drives on this world's bus."""
        return [self.epos]

    def setup(self, ctx):
        self.ctx = ctx
        self.plant.reset()
        self.epos.attach(ctx, ctx.can(self.channel, node="epos2"))
        self.ati.attach(ctx, ctx.can(self.channel, node="ati"), self.plant.sensor_wrench)
        ctx.subscribe(ctx.key(topics.HUMAN_INTENT), self.on_intent)
        self.k_truth = ctx.key(topics.TRUTH, joint=self.joint)
        self.k_clock = ctx.key(topics.CLOCK)
        self.k_feel = ctx.key(topics.HUMAN_FEEL)
        self.tau_h = 0.0
        self.t0 = ctx.now_ns()
        ctx.call_every(int(self.params.physics_dt * 1e9), self.tick)
        ctx.call_every(int(self.clock_period_s * 1e9), lambda: ctx.publish(self.k_clock, msgs.Clock()))
        ctx.call_every(int(self.feel_period_s * 1e9), self.publish_feel)

    def publish_feel(self):
        """The hand's afferent signal: the wrist's angle and rate, the torque the robot exerts on the hand (nothing
        before a person has sent an intention: no hand, nothing to feel)."""
        if self.intent is None:
            return
        holding = self.intent is not None and self.intent.active and not self.hand_lost
        self.ctx.publish(self.k_feel, msgs.HumanFeel(position=self.plant.q, velocity=self.plant.q_dot,
                                                     torque=-self.tau_h if holding else 0.0, holding=holding))

    def on_intent(self, key, msg):
        self.intent = msg
        self._intent_t = self.ctx.now_ns()
        self.hand_lost = False

    def human_torque(self, now_ns: int) -> tuple[float, float]:
        """(torque the hand applies about the axis, intention q_h) from the limb model (5.2)."""
        it = self.intent
        if it is None or not it.active:
            return 0.0, 0.0
        age_ns = now_ns - self._intent_t
        # between CNS updates the intention moves on at its last rate, for a bounded time only
        q_h = it.intention + it.intention_rate * min(age_ns, int(INTENT_EXTRAPOLATE_S * 1e9)) / 1e9
        if age_ns > INTENT_LOST_S * 1e9:
            if not self.hand_lost:
                self.hand_lost = True
                self.ctx.event(2, "human_lost", f"no intention for {age_ns / 1e9:.2f} s: the hand lets go of the wrist")
            return 0.0, q_h
        lb = self.params.limb
        q, qd = self.plant.q, self.plant.q_dot
        t = (now_ns - self.t0) / 1e9
        f = limb_force(q, qd, q_h, t, it.damping, it.stiffness, lb.delta_q, lb.delta_q_dot) * (1.0 + it.effort_noise)
        return conventions.human_torque(f), q_h

    def tick(self):
        now = self.ctx.now_ns()
        dt = self.params.physics_dt
        q = self.plant.q
        tau_m = self.epos.control_tick(q, self.plant.q_dot, dt)
        tau_h, q_h = self.human_torque(now)
        self.tau_h = tau_h
        if not self.halted:
            self.plant.step(tau_m, tau_h)
            if self.unstable.new():   # MuJoCo reset the diverged plant: hold it where it was instead, and say so
                self.halted = True
                why = self.unstable.event_text((now - self.t0) / 1e9)
                self.plant.reset(q)
                self.ctx.event(2, "plant_unstable", why)
        self.steps += 1
        if self.steps % self.truth_every == 0:
            tz = float(self.plant.sensor_wrench()[5])
            self.ctx.publish(self.k_truth, msgs.Truth(
                q=self.plant.q, q_dot=self.plant.q_dot, tau_motor=tau_m, tau_human=tau_h,
                f=-tau_h, q_h=q_h, sensor_torque_z=tz, motor_current=self.epos.current,
                statusword=self.epos.statusword))
