"""Arm controller service: runs one arm law of the thesis (control/) on the bus, trial after trial.

Per SYNC the driver publishes one JointState per joint and the handle's Wrench, all with the SYNC's stamp;
when the whole set of one stamp has arrived, the service builds what the law measures (control.interface.Obs: q, the
velocity estimate, the task position and velocity from its Pinocchio model, the interaction force) and
publishes the law's joint torques as torque commands answering that stamp, plus its internal state.

Interaction force: the sensor reports the wrench the handle applies to it in the sensor frame; the handle is
pushed by the environment, so the force the robot exerts on the environment (the thesis's f, (2.4)/(5.2)) is
f = -R(q) F_sensor in the world, its task rows for task-space laws (ch. 5-6) and tau_e = J^T f for the
joint-space laws (ch. 2-4).

Trials: trial k has round(T / period) samples; at its end the law's `end_trial` runs and trial k+1 starts at the
next sample where the arm is (the alignment condition, Remark 11); `TrialStart` on experiment/trial announces each
(the simulated environment takes its time from it). After the last trial the service commands zero torque once
and stops, so the driver takes its safe state on its command timeout with the arm at rest. A joint state flagged
FLAG_SAFE_STATE (a drive fault, a lost node, ...) ends the experiment there: no trial starts or resumes on a
driver in its safe state. A case with `rebias_at_s` (free motion, the arm at rest on q_0 then) asks the driver for
a fresh F/T bias at that time of every trial (BiasRequest on wrench/<sensor>/bias).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from control import model as cm
from core.msgs import CommandMode
from core import msgs, topics
from core.component import Component
from control.interface import Obs
from core.conventions import CONTROL_PERIOD_S


class VelocityFilter:
    """First-order low-pass of the drives' velocities at `hz` (0: pass-through). The drive's velocity is a 1 ms
    encoder difference, one quadcount per ms at its finest (0.018 rad/s on the rig's arm joints)."""

    def __init__(self, hz: float):
        if hz < 0:
            raise ValueError(f"velocity filter: cut-off {hz} Hz must be >= 0")
        self.hz = hz
        self.v = None

    def step(self, q, v, tau, tau_e, dt: float) -> np.ndarray:
        if self.v is None or self.hz <= 0:
            self.v = np.array(v, float)
        else:
            self.v = self.v + (1.0 - math.exp(-2.0 * math.pi * self.hz * dt)) * (v - self.v)
        return self.v.copy()


class VelocityObserver:
    """q' from the encoder angles through a model-based observer: the arm's forward dynamics (Pinocchio ABA)
    with the measured motor torques and interaction force predict, the angle error corrects,
        q_hat' = v_hat + 2 w (q - q_hat),   v_hat' = M^-1 (tau - tau_e - C v_hat - G) + w^2 (q - q_hat)
    (both poles at -w). The laws' q_r'' = q_0'' - Lambda e' carries the velocity noise times Lambda (~80 1/s in
    ch. 3): differencing quantised angles gives a'' noise that their feed-forward replays as torque chatter.
    Measured on the ch. 3 rig case: RMS |w| over 8 trials 0.037 -> 0.017 N m with w = 30 rad/s, where the
    low-pass of the drives' velocity lets it grow to 0.15 N m."""

    def __init__(self, rm: cm.RobotModel, w: float = 30.0):
        if w <= 0:
            raise ValueError(f"velocity observer: bandwidth {w} rad/s must be positive")
        self.rm, self.d, self.w = rm, rm.data(), w
        self.q = None

    def step(self, q, v, tau, tau_e, dt: float) -> np.ndarray:
        if self.q is None:
            self.q, self.v = np.array(q, float), np.array(v, float)
        a = pin.aba(self.rm.pin_model, self.d, self.q, self.v, np.asarray(tau, float) - tau_e)
        err = q - self.q
        self.q = self.q + dt * (self.v + 2.0 * self.w * err)
        self.v = self.v + dt * (np.asarray(a) + self.w * self.w * err)
        return self.v.copy()


VELOCITY_ESTIMATES = ("observer", "filter")


def flatten_log(log: dict) -> tuple[list[str], list[float]]:
    """A law's logged signals as names and numbers ("z_bar[0]", ...)."""
    names, values = [], []
    for key, val in log.items():
        if type(val) is float:
            names.append(key)
            values.append(val)
            continue
        arr = np.asarray(val, float).ravel()
        if arr.size == 1:
            names.append(key)
            values.append(float(arr[0]))
        else:
            names += _element_names(key, arr.size)
            values += arr.tolist()
    return names, values


@functools.lru_cache(maxsize=1024)
def _element_names(key: str, n: int) -> list[str]:
    return [f"{key}[{i}]" for i in range(n)]


@dataclass(frozen=True)
class ArmTrials:
    """What the service runs: `trials` trials of `trial_s` each of one arm case (experiments/cases.py), the law's
    force in joint space (tau_e of (2.4)) or task space (f), and the time of each trial to re-bias the F/T sensor at."""
    name: str
    trials: int
    trial_s: float
    space: str                          # "joint" or "task"
    rebias_at_s: float | None = None


class ArmControllerService(Component):
    name = "controller"

    def __init__(self, law, rm: cm.RobotModel, plan: ArmTrials, joints, sensor: str = "arm_ft",
                 period_s: float = CONTROL_PERIOD_S, velocity: str = "observer", velocity_bandwidth: float = 30.0):
        """`law`: an arm law (control/interface.py ArmLaw) built for model `rm` at sample time `period_s`."""
        if plan.space not in ("joint", "task"):
            raise ValueError(f"arm controller: space {plan.space!r} is not 'joint' or 'task'")
        self.plan = plan
        self.rm = rm
        self.d = self.rm.data()
        self.law = law
        if hasattr(self.law, "alignment"):
            self.law.alignment = True   # trial after trial without a reset (Remark 11)
        self.joints = list(joints)
        if len(self.joints) != self.rm.nv:
            raise ValueError(f"arm controller: {rm.name} has {self.rm.nv} joints, the scenario names {len(self.joints)}")
        self.sensor = sensor
        self.period_s = period_s
        self.n = int(round(plan.trial_s / period_s))
        if velocity not in VELOCITY_ESTIMATES:
            raise ValueError(f"arm controller: velocity {velocity!r} is not one of {', '.join(VELOCITY_ESTIMATES)}")
        # observer: bandwidth in rad/s; filter: cut-off in Hz (0 = the drives' velocity as it comes)
        self.vel = VelocityObserver(self.rm, velocity_bandwidth) if velocity == "observer" else \
            VelocityFilter(velocity_bandwidth)
        self.k = 0
        self.i = 0
        self.done = False
        self.aborted: str | None = None
        self.steps = 0
        self._states: dict[str, object] = {}
        self._wrench = None
        self._last_stamp = None

    def setup(self, ctx):
        self.ctx = ctx
        for j in self.joints:
            ctx.subscribe(ctx.key(topics.JOINT_STATE, joint=j), self.on_state)
        ctx.subscribe(ctx.key(topics.WRENCH, sensor=self.sensor), self.on_wrench)
        self.k_cmd = [ctx.key(topics.COMMAND, joint=j) for j in self.joints]
        self.k_state = ctx.key(topics.ARM_CONTROLLER)
        self.k_trial = ctx.key(topics.TRIAL)
        self.k_bias = ctx.key(topics.FT_BIAS, sensor=self.sensor)
        self.i_rebias = None if self.plan.rebias_at_s is None else int(round(self.plan.rebias_at_s / self.period_s))

    def on_state(self, key, msg):
        self._states[msg.name] = msg
        self._try_step()

    def on_wrench(self, key, msg):
        self._wrench = msg
        self._try_step()

    def _try_step(self):
        wr = self._wrench
        if wr is None or self.done or wr.stamp_ns == self._last_stamp:
            return
        states = [self._states.get(j) for j in self.joints]
        if any(s is None or s.stamp_ns != wr.stamp_ns for s in states):
            return
        self._last_stamp = wr.stamp_ns
        if any(st.flags & msgs.FLAG_SAFE_STATE for st in states):
            if self.k:   # a trial cut by the driver's safe state breaks the alignment condition: end the experiment
                self.done = True
                self.aborted = f"the driver took its safe state in trial {self.k} at t = {self.i * self.period_s:.3f} s"
                self.ctx.event(2, "experiment_aborted", f"{self.law.name}: {self.aborted}; no further commands")
            return
        self._step(wr.stamp_ns, states, wr)

    def _start_trial(self, stamp_ns: int):
        self.k += 1
        self.i = 0
        self.law.start_trial(self.k, self.n, self.period_s)
        self.ctx.publish(self.k_trial, msgs.TrialStart(trial=self.k, start_stamp_ns=stamp_ns, duration=self.plan.trial_s,
                                                       trials=self.plan.trials, condition="align"))
        self.ctx.event(0, "trial", f"{self.law.name}: trial {self.k}/{self.plan.trials} ({self.plan.name})")

    def _release(self, stamp_ns: int):
        """Zero torque on every joint once: the drives would otherwise hold the last torque until the driver's
        command timeout (0.25 s), and the arm would run into its quick stop at speed."""
        for key, j in zip(self.k_cmd, self.joints):
            self.ctx.publish(key, msgs.JointCommand(mode=CommandMode.TORQUE, effort=0.0, source_stamp_ns=stamp_ns, name=j))

    def interaction_force(self, R: np.ndarray, wr) -> np.ndarray:
        """The thesis's f in the task rows from the sensor's reading (R: the sensor frame in the world)."""
        return (-R @ np.array([wr.force_x, wr.force_y, wr.force_z]))[self.rm.task_index]

    def _step(self, stamp_ns: int, states, wr):
        if self.k == 0 or self.i >= self.n:
            if self.k:
                self.law.end_trial()
            if self.k >= self.plan.trials:
                self.done = True
                self._release(stamp_ns)
                self.ctx.event(0, "experiment_done", f"{self.law.name}: {self.plan.trials} trial(s) of {self.plan.trial_s} s "
                                                     f"done; torques released")
                return
            self._start_trial(stamp_ns)
        if self.i == self.i_rebias:
            self.ctx.publish(self.k_bias, msgs.BiasRequest(samples=0))   # 0: the driver's bias_samples
        q = np.array([s.position for s in states])
        x, R, J = cm.ee_kinematics(self.rm, self.d, q)
        f_task = self.interaction_force(R, wr)
        tau_e = J.T @ f_task
        f = f_task if self.plan.space == "task" else tau_e   # what the law measures: task force or tau_e of (2.4)
        v = self.vel.step(q, np.array([s.velocity for s in states]), np.array([s.effort for s in states]), tau_e,
                          self.period_s)
        x_dot = J @ v
        obs = Obs(self.i, self.i * self.period_s, q, v, x, x_dot, f)
        tau = np.asarray(self.law.step(obs), float)
        if not np.all(np.isfinite(tau)):
            self.done = True
            self.ctx.event(2, "non_finite_torque", f"{self.law.name}: non-finite torque {tau} at trial {self.k}, "
                                                    f"t = {obs.t:.3f} s: stopped commanding")
            return
        for key, j, tj in zip(self.k_cmd, self.joints, tau):
            self.ctx.publish(key, msgs.JointCommand(mode=CommandMode.TORQUE, effort=float(tj), source_stamp_ns=stamp_ns, name=j))
        names, values = flatten_log(getattr(self.law, "log", {}))
        self.ctx.publish(self.k_state, msgs.ArmControllerState(
            trial=self.k, t=obs.t, q=q.tolist(), v=v.tolist(), x=x.tolist(), f=f.tolist(), tau=tau.tolist(),
            law=self.law.name, param_names=names, params=values))
        self.i += 1
        self.steps += 1
