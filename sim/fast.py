"""The fast path: one plant, one environment and one law stepped in a plain loop at 1 kHz, trial after trial.

This is the simulation-study executor of the thesis's chapters (the multi-process rig runs the Nancy wrist).
The plant is MuJoCo from the plant's MJCF (sim/arms.py); the law sees only measured signals and its own
Pinocchio model. Iterative laws keep their learned state across trials; between trials the runner applies
the resetting condition (back to q(0), q' = 0) or the alignment condition (start where the last trial
stopped; thesis Remark 11, Lemma 1 (2.40)) and stops early once a trial's error measure is within a bound.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Callable, Protocol

import mujoco
import numpy as np

from sim import arms


class ArmSim:
    """MuJoCo plant of a named arm. Joint torques in; state, end-effector pose and the F/T reading out."""
    COULOMB_WIDTH = 1e-3   # rad/s: tanh(q' / width) in place of sgn(q')

    def __init__(self, name: str, dt: float = 1e-3, coulomb: bool = True):
        self.name = name
        self.model = mujoco.MjModel.from_xml_path(str(arms.mjcf_path(name)))
        self.model.opt.timestep = dt
        self.data = mujoco.MjData(self.model)
        self.dt = dt
        self.nv = self.model.nv
        self.q_init = np.array(arms.INITIAL_Q[name], float)
        site = "ft_sensor" if name == "wrist" else "ee"
        self._site = self.model.site(site).id
        self._handle = self.model.site_bodyid[self._site]
        self._jp = np.zeros((3, self.nv))
        self._jr = np.zeros((3, self.nv))
        self._task = (0, 1) if name.startswith("planar2") else None
        self._ft = (self.model.sensor("ft_force").adr[0], self.model.sensor("ft_torque").adr[0])
        # Corke's asymmetric Coulomb friction (control.md §3.1), smoothed over COULOMB_WIDTH
        self.k_v = np.zeros(self.model.nu)
        self._coulomb = None
        if name == "puma560" and coulomb:
            _, _, tc_pos, tc_neg = arms.puma_joint_friction()
            self._coulomb = (tc_pos, tc_neg)
        self.reset()

    def reset(self, q=None, v=None) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self.q_init if q is None else q
        self.data.qvel[:] = 0.0 if v is None else v
        mujoco.mj_forward(self.model, self.data)
        self.qacc = np.zeros(self.nv)

    @property
    def t(self) -> float:
        return float(self.data.time)

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos.copy()

    @property
    def v(self) -> np.ndarray:
        return self.data.qvel.copy()

    def set_velocity_gain(self, k_v) -> None:
        """The part -K_v q' of the torque a law commands is integrated implicitly (implicitfast treats the
        actuators' velocity bias implicitly), so stiff velocity feedback that the thesis's continuous-time
        studies use stays stable at 1 kHz; `step` subtracts K_v q' from ctrl, so the torque applied at the
        sample instant is still exactly the law's."""
        self.k_v = np.broadcast_to(np.asarray(k_v, float), (self.model.nu,)).copy()
        self.model.actuator_biasprm[:, 2] = -self.k_v   # `step` adds the friction's slope where the plant has one

    def prepare(self) -> None:
        """Position- and velocity-dependent quantities for the current state (mj_step1; control.md §1.2)."""
        mujoco.mj_step1(self.model, self.data)

    def ee(self) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position and velocity (task rows for the planar arm: x, y)."""
        mujoco.mj_jacSite(self.model, self.data, self._jp, self._jr, self._site)
        p = self.data.site_xpos[self._site].copy()
        pv = self._jp @ self.data.qvel
        if self._task is not None:
            return p[list(self._task)], pv[list(self._task)]
        return p, pv

    @property
    def planar(self) -> bool:
        return self._task is not None

    def task_jacobian(self) -> np.ndarray:
        """The handle's translational Jacobian in the task rows, as of the last `ee()`."""
        return self._jp[list(self._task)] if self._task is not None else self._jp.copy()

    def sensor_wrench(self) -> np.ndarray:
        """The wrench the handle applies to its F/T sensor in the sensor frame (ATI convention: minus MuJoCo's
        parent-on-child reading), as of the last step."""
        f, t = self._ft
        return -np.concatenate([self.data.sensordata[f:f + 3], self.data.sensordata[t:t + 3]])

    def step(self, tau: np.ndarray, tau_env: np.ndarray | None = None, f_env: np.ndarray | None = None) -> None:
        """Finish the step begun by `prepare` with motor torques `tau`; the environment acts by the joint torque `tau_env` (what it
        exerts on the robot, i.e. -tau_e of (2.4)) or by the force `f_env` on the handle (task rows), which the
        handle's F/T sensor sees (xfrc_applied; control.md §1.3)."""
        d = self.data
        if self._coulomb is None:
            d.ctrl[:] = tau + self.k_v * d.qvel
        else:
            # the smoothed Coulomb friction's slope (up to 2.7e4 N m s/rad on joint 1) integrated implicitly with the
            # law's K_v: explicitly, dt slope / M ~ 6 and the plant itself chattered near q' = 0 (torque TV in the
            # ch. 4 contact 2.4e3 N m on joint 2, 12 vs 1.1 N m of force ripple on joint 1 without friction)
            pos, neg = self._coulomb
            s = np.tanh(d.qvel / self.COULOMB_WIDTH)
            tc = np.where(s > 0, pos, neg)
            friction = tc * s
            k_v = self.k_v + tc * (1.0 - s * s) / self.COULOMB_WIDTH
            self.model.actuator_biasprm[:, 2] = -k_v
            d.ctrl[:] = tau + k_v * d.qvel - friction
        d.qfrc_applied[:] = 0.0 if tau_env is None else tau_env
        d.xfrc_applied[self._handle] = 0.0
        if f_env is not None:
            f3 = np.zeros(3)
            if self._task is not None:
                f3[list(self._task)] = f_env
            else:
                f3[:] = f_env[:3]
            d.xfrc_applied[self._handle, :3] = f3
        v_before = d.qvel.copy()
        mujoco.mj_step2(self.model, d)
        # the acceleration the step realised (qacc is the explicit one, before the implicit velocity terms)
        self.qacc = (d.qvel - v_before) / self.dt


@dataclass
class Obs:
    """What a law measures at one control instant."""
    i: int                 # sample index within the trial
    t: float               # s since the trial started
    q: np.ndarray          # rad
    v: np.ndarray          # rad/s
    x: np.ndarray          # end-effector position (task space), m
    x_dot: np.ndarray      # m/s
    f: np.ndarray          # measured interaction force: joint torque tau_e (ch. 2, 3, 4) or task force f (ch. 5, 6)


class ArmLaw(Protocol):
    name: str

    def start_trial(self, k: int, n_steps: int, dt: float) -> None: ...
    def step(self, obs: Obs) -> np.ndarray: ...
    def end_trial(self) -> None: ...


class Environment(Protocol):
    space: str   # "joint" (tau_e on the joints) or "task" (force f at the handle)

    def force(self, t: float, q: np.ndarray, v: np.ndarray, a: np.ndarray, x: np.ndarray, x_dot: np.ndarray) -> np.ndarray:
        """The force the robot exerts on the environment (tau_e of (2.4), f of (2.6)/(4.16)/(5.2))."""


@dataclass
class FreeMotion:
    """No contact: tau_e = 0 (the first case of ch. 2 and ch. 3)."""
    n: int
    space: str = "joint"

    def force(self, t, q, v, a, x, x_dot):
        return np.zeros(self.n)


@dataclass
class ConstantForce:
    """A constant interaction force on every joint (the second case of §2.4.2: 0.1; §3.3: 0.02 N m)."""
    value: float
    n: int
    space: str = "joint"

    def force(self, t, q, v, a, x, x_dot):
        return np.full(self.n, self.value)


@dataclass
class Trial:
    k: int
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    x: np.ndarray
    x_dot: np.ndarray
    tau: np.ndarray
    f: np.ndarray         # true interaction force
    f_meas: np.ndarray    # measured
    logs: dict = field(default_factory=dict)   # per-step signals the law exposes (law.log)
    learned: list = field(default_factory=list)  # the law's learned tables after the trial (keep_learned)


def run_trials(sim: ArmSim, law: ArmLaw, env: Environment, duration: float, trials: int,
               noise: float = 0.0, condition: str = "reset", stop: Callable[[Trial], bool] | None = None,
               seed: int = 0, progress: bool = False, keep_learned: bool = False) -> list[Trial]:
    """Run `trials` repetitions of `duration` seconds. `noise` is the amplitude of the uniform force
    measurement noise (Assumption 1). condition: "reset" (resetting condition) or "align" (alignment
    condition (2.40)). `stop(trial)` ends the run early when it returns True (the stop rule on the error bound).
    keep_learned: each Trial keeps a copy of the law's learned tables (`law.learned()`) as they end the trial."""
    if condition not in ("reset", "align"):
        raise ValueError(f"condition must be 'reset' or 'align', got {condition!r}")
    if duration <= 0 or trials < 1:
        raise ValueError(f"need duration > 0 and trials >= 1 (got {duration}, {trials})")
    rng = np.random.default_rng(seed)
    if hasattr(law, "alignment"):
        law.alignment = condition == "align"
    n = int(round(duration / sim.dt))
    nv = sim.nv
    out: list[Trial] = []
    sim.reset()
    for k in range(1, trials + 1):
        if condition == "reset" or k == 1:
            sim.reset()
        else:
            q_end, v_end = sim.q, sim.v
            sim.reset(q_end, v_end)
        law.start_trial(k, n, sim.dt)
        sim.set_velocity_gain(getattr(law, "velocity_gain", 0.0))
        sim.prepare()
        x0, _ = sim.ee()
        nf = len(env.force(0.0, sim.q, sim.v, sim.qacc, x0, np.zeros_like(x0)))
        rec = {key: np.zeros((n, dim)) for key, dim in
               (("q", nv), ("v", nv), ("a", nv), ("x", len(x0)), ("xd", len(x0)), ("tau", nv), ("f", nf), ("fm", nf))}
        logs: dict[str, list] = {}
        for i in range(n):
            t = i * sim.dt
            sim.prepare()
            q, v = sim.q, sim.v
            x, x_dot = sim.ee()
            f = env.force(t, q, v, sim.qacc, x, x_dot)
            f_meas = f + (rng.uniform(-noise, noise, f.shape) if noise > 0 else 0.0)
            tau = np.asarray(law.step(Obs(i, t, q, v, x, x_dot, f_meas)), float)
            if not np.all(np.isfinite(tau)):
                raise FloatingPointError(f"{law.name}: non-finite torque at trial {k}, t = {t:.3f} s")
            if env.space == "joint":
                sim.step(tau, tau_env=-f)
            else:
                sim.step(tau, f_env=-f)
            for key, val in (("q", q), ("v", v), ("a", sim.qacc), ("x", x), ("xd", x_dot), ("tau", tau), ("f", f), ("fm", f_meas)):
                rec[key][i] = val
            for key, val in getattr(law, "log", {}).items():
                logs.setdefault(key, []).append(np.array(val, float))
        law.end_trial()
        trial = Trial(k, np.arange(n) * sim.dt, rec["q"], rec["v"], rec["a"], rec["x"], rec["xd"], rec["tau"],
                      rec["f"], rec["fm"], {key: np.array(v) for key, v in logs.items()},
                      [np.array(x) for x in getattr(law, "learned", list)()] if keep_learned else [])
        out.append(trial)
        if progress:
            print(f"\r  {law.name}: trial {k}/{trials}", end="", file=sys.stderr, flush=True)
        if stop is not None and stop(trial):
            break
    if progress:
        print(file=sys.stderr)
    return out


def slug(text: str) -> str:
    """A name for files and key expressions: runs of anything but letters, digits, '.', '-' become one '_'."""
    import re
    return re.sub(r"[^A-Za-z0-9.-]+", "_", text).strip("_")


def write_trials(path, study: str, case: str, law_name: str, trials: list[Trial]) -> int:
    """The trials of one run as an MCAP log (one TrialSample per control sample on nancy/studies/study/<study>/
    <case>, on one time line: trial k starts at (k - 1) T); returns the number of messages."""
    from rig import msgs, topics
    from rig.mcaplog import LogWriter
    if not trials:
        return 0
    key = topics.key("studies", topics.STUDY, study=study, case=slug(case))
    n = len(trials[0].t)
    dt = float(trials[0].t[1] - trials[0].t[0]) if n > 1 else 1e-3
    writer = LogWriter(path, metadata={"study": study, "case": case, "law": law_name, "trials": len(trials)})
    enc = msgs.TrialSample.encode
    try:
        for tr in trials:
            base = (tr.k - 1) * n
            for i in range(len(tr.t)):
                stamp = int(round((base + i) * dt * 1e9))
                writer.write(key, enc(msgs.TrialSample(
                    stamp_ns=stamp, trial=tr.k, t=float(tr.t[i]), q=tr.q[i].tolist(), v=tr.v[i].tolist(),
                    x=tr.x[i].tolist(), tau=tr.tau[i].tolist(), f=tr.f[i].tolist(), f_meas=tr.f_meas[i].tolist(),
                    law=law_name)), stamp)
    finally:
        writer.close()
    return writer.messages


def total_variation(x: np.ndarray) -> float:
    """Sum of |x[i+1] - x[i]| over time and components: the chattering measure of ch. 3."""
    return float(np.abs(np.diff(x, axis=0)).sum())


def min_jerk(t, t_f: float = 1.0):
    """s(t) = 6 s^5 - 15 s^4 + 10 s^3 with s = t / t_f, and its first two time derivatives (2.64), (3.30)."""
    s = np.clip(np.asarray(t, float) / t_f, 0.0, 1.0)
    p = 6 * s ** 5 - 15 * s ** 4 + 10 * s ** 3
    dp = (30 * s ** 4 - 60 * s ** 3 + 30 * s ** 2) / t_f
    ddp = (120 * s ** 3 - 180 * s ** 2 + 60 * s) / t_f ** 2
    return p, dp, ddp


def joint_reference(rm, x_of_t: Callable, q_start: np.ndarray, n: int, dt: float):
    """q_0 = integral of J^{-1}(q_0) x_0' dt (§2.4.1, Fig. 4.1): the joint-space rest trajectory for a Cartesian
    one, integrated with RK4 along q_0 itself. Returns q_0, q_0', q_0'' sampled at i dt.

    q_0' and q_0'' are taken as the plant's integrator relates its own samples (semi-implicit Euler:
    q_{i+1} = q_i + dt q'_{i+1}, q''_i = (q'_{i+1} - q'_i) / dt), so an arm that follows q_0 sample by sample has
    e = e' = e'' = 0 exactly. With the instantaneous q_0'(t_i) the sampled e' of a perfect tracker is
    dt/2 q_0'' (3e-3 rad/s on the ch. 2 move), and C_d e' alone kept |w| at 0.025 N m: the floor the learning
    of ch. 2 could not go below."""
    from control import model as cm
    d = rm.data()

    def qdot(q, t):
        return np.linalg.solve(cm.jacobian(rm, d, q), x_of_t(t)[1])

    q = np.array(q_start, float)
    qs = np.zeros((n + 1, len(q)))   # one sample past the trial, for its last q_0''
    for i in range(n + 1):
        t = i * dt
        qs[i] = q
        k1 = qdot(q, t)
        k2 = qdot(q + dt / 2 * k1, t + dt / 2)
        k3 = qdot(q + dt / 2 * k2, t + dt / 2)
        k4 = qdot(q + dt * k3, t + dt)
        q = q + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    dq_p = np.vstack([qdot(qs[0], 0.0)[None, :], np.diff(qs, axis=0) / dt])
    ddq_p = np.diff(dq_p, axis=0) / dt
    return qs[:n], dq_p[:n], ddq_p


def rms(x) -> float:
    x = np.asarray(x, float)
    return float(math.sqrt(np.mean(x ** 2))) if x.size else math.nan


@dataclass
class HumanLimb:
    """The human limb of ch. 5 and ch. 6 acting at the handle: per task axis
    f = C_h x' + K_h (x - x_h(t)) - (b_x x - b_v x') / (1 + x^2 + x'^2 + t^2), the force the robot exerts on the
    hand (the thesis's simulation form; (5.2) prints K_h (x_h - x), the opposite sign of the same model).
    §5.4: C_h = 0.5, K_h = 11, b = (0.1, 0.1), x_h a circle of radius 0.1 m; §6.4: C_h = 1, K_h = 50,
    b = (0.4, 0.1), X axis only. `axes` lists the task axes the hand pushes along."""
    intention: Callable[[float], np.ndarray]
    c_h: float
    k_h: float
    b_x: float
    b_v: float
    axes: tuple[int, ...]
    n: int = 2
    space: str = "task"

    def force(self, t, q, v, a, x, x_dot):
        x_h = np.asarray(self.intention(t), float)
        f = np.zeros(self.n)
        for ax in self.axes:
            xi, vi = x[ax], x_dot[ax]
            delta = -(self.b_x * xi - self.b_v * vi) / (1 + xi * xi + vi * vi + t * t)
            f[ax] = self.c_h * vi + self.k_h * (xi - x_h[ax]) + delta
        return f


def circle_intention(t):
    """x_h of §5.4: x = 0.2 + 0.1 sin(0.1 t), y = -0.1 + 0.1 cos(0.1 t); it passes through the handle's start
    (0.2, 0) at t = 0."""
    return np.array([0.2 + 0.1 * math.sin(0.1 * t), -0.1 + 0.1 * math.cos(0.1 * t)])


@dataclass
class MassDamperSpring:
    """The time-varying environment of §4.3 on every joint, (4.16) with x_E = 0:
    f = M_E q'' + C_E q' + G_E (q - x_E), M_E = 0.01 s, C_E = 0.1 s, G_E = 20 s with s = sin^2(pi t), all zero
    for t > t_release (the force drops to zero at t = 1 s)."""
    n: int
    m_e: float = 0.01
    c_e: float = 0.1
    g_e: float = 20.0
    t_release: float = 1.0
    x_e: tuple | None = None   # the environment's rest position (None: q = 0, as §4.3)
    space: str = "joint"

    def force(self, t, q, v, a, x, x_dot):
        if t > self.t_release:
            return np.zeros(self.n)
        s = math.sin(math.pi * t) ** 2
        e = q if self.x_e is None else q - np.asarray(self.x_e, float)
        return s * (self.m_e * a + self.c_e * v + self.g_e * e)
