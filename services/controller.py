"""Controller service: runs one law of control/laws.py on the bus (docs/architecture.md §7).

Subscribes to the joint state and the wrench; when both of one control cycle (same stamp) have arrived it steps
the law and publishes the position command (answering that stamp) and the controller's internal state.

A joint state flagged FLAG_SAFE_STATE (the driver in its safe state) pauses the law: no step, no command (the
driver would refuse it), so nothing integrates the hand's force meanwhile and winds up the demand. When the driver
is armed again (after an operator's acknowledgement), the law restarts at the wrist's present angle
(`OuterLaw.restart`): its first command is where the wrist is, not where the law had drifted.
"""
from __future__ import annotations

from control.interface import Observation
from core import conventions, msgs, topics
from core.msgs import CommandMode
from core.component import Component
from core.conventions import CONTROL_PERIOD_S
from core.latency import Latency


class ControllerService(Component):
    name = "controller"

    def __init__(self, law, joint: str = "wrist", sensor: str = "wrist_ft", period_s: float = CONTROL_PERIOD_S,
                 compute: Latency | None = None):
        self.law = law
        self.compute = compute   # modelled compute time before the command goes out (core/latency.py)
        self.joint = joint
        self.sensor = sensor
        self.period_s = period_s
        self._state = None
        self._wrench = None
        self._last_stamp = None
        self.steps = 0
        self.paused = False   # the driver is in its safe state: the law waits
        self.restarts = 0

    def setup(self, ctx):
        self.ctx = ctx
        ctx.subscribe(ctx.key(topics.JOINT_STATE, joint=self.joint), self.on_state)
        ctx.subscribe(ctx.key(topics.WRENCH, sensor=self.sensor), self.on_wrench)
        self.k_cmd = ctx.key(topics.COMMAND, joint=self.joint)
        self.k_state = ctx.key(topics.CONTROLLER_STATE)
        self._compute = None if self.compute is None or self.compute.median_s == 0 else \
            self.compute.sampler(ctx.rng("controller/compute"))

    def on_state(self, key, msg):
        self._state = msg
        self._try_step()

    def on_wrench(self, key, msg):
        self._wrench = msg
        self._try_step()

    def _try_step(self):
        js, wr = self._state, self._wrench
        if js is None or wr is None or js.stamp_ns != wr.stamp_ns or js.stamp_ns == self._last_stamp:
            return
        if js.flags & msgs.FLAG_SAFE_STATE:
            if not self.paused:
                self.paused = True
                self.ctx.event(1, "controller_paused", f"{self.law.name}: the driver is in its safe state; no command "
                                                       f"until it is armed again")
            self._last_stamp = js.stamp_ns
            return
        if self.paused:
            self.paused, self._last_stamp = False, None
            self.restarts += 1
            self.law.restart(js.position)
            self.ctx.event(0, "controller_restarted", f"{self.law.name}: the driver is armed again; the law restarts "
                                                      f"at the wrist's {js.position:+.4f} rad")
        dt = self.period_s
        if self._last_stamp is not None:
            dt = min(max((js.stamp_ns - self._last_stamp) / 1e9, 0.1 * self.period_s), 10 * self.period_s)
        self._last_stamp = js.stamp_ns
        obs = Observation(t=js.stamp_ns / 1e9, x=js.position, x_dot=js.velocity,
                          f=conventions.interaction_force(wr.torque_z))
        out = self.law.step(obs, dt)
        self.steps += 1
        cmd = msgs.JointCommand(mode=CommandMode.POSITION, position=out.x_d, source_stamp_ns=js.stamp_ns, name=self.joint)
        if self._compute is None:
            self.ctx.publish(self.k_cmd, cmd)
        else:
            self.ctx.call_at(self.ctx.now_ns() + self._compute(), self.ctx.publish, self.k_cmd, cmd)
        self.ctx.publish(self.k_state, msgs.ControllerState(
            x=obs.x, x_dot=obs.x_dot, x_d=out.x_d, x_0=out.x_0, f=obs.f, impedance_error=out.impedance_error,
            law=self.law.name, param_names=list(out.params), params=[float(v) for v in out.params.values()]))
