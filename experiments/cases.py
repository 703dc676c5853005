"""The arm experiments of the thesis as named cases, one definition for both places they run: the fast path's
simulation studies (experiments/studies.py) and the rig (sim/arm_world.py + services/arm_controller.py through
CAN, the emulated EPOS2 drives and the handle's F/T sensor).

A case names the plant, the environment, the laws that may run on it (the chapter's law first, then its
comparisons and baselines), the trial length T and the number of trials. `build_law(case, law, rm, dt)` builds
a law with the chapter's parameters for a model and a sample time.

Rig variants (name ends in "-rig") differ from the fast path's cases where the rig is physically different:
- the rest trajectory goes out and comes back (1 s each way, (2.64)'s profile), so q_0(0) = q_0(T) and the
  alignment condition of Remark 11 / Lemma 1 (2.40) holds: a trial starts where the last one stopped;
- the feedback gain K of (2.22): the thesis's continuous-time K = 50 cannot run at 1 kHz with a sample of
  command delay (stable only for K dt / M_min < 1, M_min 3e-3 kg m^2 on the ch. 2 arm), so K = 1;
- the plant carries the drives' rotor inertia (sim.params.ARM_DRIVE) and the controller's model knows it.
"""
from __future__ import annotations

import contextlib
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from control import learning as L
from control import model as cm
from control import stability
from plants import INITIAL_Q, model_path
from plants.arms import NOMINAL, ArmVariation
from control import signals, trajectory
from sim.environments import ConstantForce, FreeMotion, HumanLimb, MassDamperSpring
from core.conventions import ARM_CONTROL_PERIOD_S, CONTROL_PERIOD_S

# Ch. 2 (experiments/studies.py explains the measured alternatives). (2.64) starts at x = 1 m, outside a 0.4 m arm; we
# keep its profile and t_f = 1 s and move 0.1 m from the arm's start (0.273, 0.273) along -X.
CH2_DX = -0.1
CH2_LEARNING = dict(k_fb=5.0, s_inv=200.0, mu=0.5)
CH2_SIGN_EPS = 0.01   # smooth sgn (Remark 16): b_f sgn(z_bar) alone makes |w| chatter at 0.4 N m at 1 kHz
CH2_IMPEDANCE = (0.1, 8.0, 0.1)   # M_d, C_d, G_d of (2.67)
CH2_B_F = 0.01                    # b_f of (2.24): the bound on the friction and disturbance
# Ch. 3: the thesis's rates of §3.3 capped at half the sampled-data bound, and for both laws the same smooth
# threshold tanh(z_bar / eps) in place of sgn (Remark 16), its layer fixed (widen_layer off): the comparison of
# §3.3 / Figs. 3.11-3.12 is about law 2's switching gain, which covers the whole dynamics, against law 4's B_hat,
# which covers only the NN's approximation error. Measured at k = 30, TV of tau NN vs law 2 (free; contact):
# eps 0.01: 54.6 vs 142 (both chatter; 80.3 vs 197), 0.03: 0.506 vs 147 (20.9 vs 148, NN's w no longer shrinks
# in contact), 0.1: 0.511 vs 16.8 (15.5 vs 94.0; the force noise alone gives 13.7), 0.3: 1.70 vs 0.500 (law 2's
# slope is then within the sampled-data bound). Widening the layer with the gain (the sampled-data remedy used
# in ch. 2 and on the rig) removes the high gain itself: 0.5045 vs 0.5027, and neither chatters.
CH3_DX = 0.1
CH3_MU = 0.5
CH3_SIGN_EPS = 0.1
CH3_IMPEDANCE = (0.1, 8.0, 8.0)   # (3.31)
RIG_K_FB = 1.0
# Measured signals on the rig: z_bar carries the velocity estimate's and the F/T sensor's noise (3.5e-3 rad/s
# at sample rate on the ch. 3 case). Then B_hat, whose update s_B L^T z_bar >= 0 rectifies noise, only grows and
# its switching term B_hat [1, |q_r''|, |q_r'|] sgn(z_bar) chatters (measured on ch3-free-rig, 8 trials: w RMS
# 0.039 -> 4.3 N m, the tracking error still learned 0.0014 -> 0.0003 rad by trial 2). A dead zone of 0.02 rad/s
# on the update, a boundary layer of 0.2 rad/s (~50 x the noise) and a 10 Hz Q-filter (control/learning.py
# learn_next, sgn, end_trial): w RMS 0.039 -> 0.024 over 10 trials. Boundary layer 0.1: w RMS grows to 0.21.
RIG_LEARNING = dict(k_fb=RIG_K_FB, dead_zone=0.02, q_filter_hz=10.0, sign_eps=0.2, widen_layer=True)
# (5.13)-(5.14) on measured signals: with sigma_j = 1/(t + 10)^2 -> 0 the robust term is k_j phi_j sgn(z) and
# k_j' ~ b_j phi_j ||z|| >= 0 rectifies noise: on the rig k_1 grew to 50-70 and the law demanded |tau| up to
# 4e3 N m (clamped by the drives). A floor sigma_j >= 30 (a boundary layer phi_1 ||z|| < 30, phi_1 ~ 100):
# |tau| <= 0.8 N m, RMS |x - x_h| 2.1 mm (17 mm without the floor) over 30 s.
RIG_ROBUST_CH5 = dict(sigma_min=30.0)
# Law 5 on the planar arm (the thesis runs it on the PUMA560 only): ch. 4's profile 12 s^5 - 30 s^4 + 20 s^3 of
# 0.3 rad on each joint in 1 s and back in the next, from the start pose; the environment of §4.3 about that
# pose. The PUMA's gains scaled to the planar arm's inertia (K_D dt / M_min < 1 at 800 Hz with a sample of
# delay) and C_x^0 = G_x^0 = 1 for the apparent inertia diag M(q(0)) ~ (0.09, 0.012) kg m^2.
CH4_PLANAR = dict(k_p=(20.0, 20.0), k_d=(1.0, 1.0), s_1=(0.2, 0.2), c_init=1.0, g_init=1.0, ab_c=0.2, ab_g=0.2)
CH4_PLANAR_DQ = 0.3
# M_E: §4.3's 0.01 kg m^2 is < 1 % of the PUMA's joint inertias but 0.7 x the planar arm's second joint (0.014):
# an environment mass realised from the measured acceleration then rings at the physics rate (the sensor saw
# 2.5 N m at 4 kHz). Scaled to the same 1 % share of the arm's inertia.
CH4_PLANAR_M_E = 1e-4
# as RIG_LEARNING for (4.26)-(4.28), and the layer of k_hat sgn(y) widened with k_hat (its slope stays within a
# quarter of the one-sample bound: with a sample of delay the fixed layer chattered at 1 N m by trial 3)
RIG_IMPEDANCE_LEARNING = dict(sign_eps=0.2, dead_zone=0.02, layer_mu=0.25)
# The position-based inner loop of ch. 6 (Slotine and Li, §6.4) on measured signals: q' enters both Y (through
# q_r'') and s, so Y^T s carries a bias ~ Lambda |noise|^2 and theta drifted (||theta|| 0.04 -> 30 in 1.5 s with the
# observer; 0.04 -> 4.8 in 16 s with a 100 Hz velocity filter; the drives clamped 92 % of the commands). The
# regressor on the desired trajectory (Sadegh and Horowitz) and a leakage of 2 1/s (sigma-modification):
# ||theta|| <= 0.03, no command limited, RMS f per period 3.28, 1.75, 0.94, 0.51, 0.27 N.
RIG_INNER_LOOP = dict(desired_regressor=True, leakage=2.0)
# Ch. 2's lighter arm (M_min 3.1e-3 kg m^2 with the rotors) with a sample of command delay: at mu = 0.5 of the
# one-sample bound law 1 diverges by trial 2 (w 0.15 -> 50 N m); mu = 0.1 learns (tracking 0.95 -> 0.4 mrad).
RIG_LEARNING_CH2 = dict(RIG_LEARNING, mu=0.1)
# Ch. 2's G_d = 0.1 N m/rad (80 x softer than ch. 3's) turns the F/T sensor's drift into position: the emulated
# Mini40's offset random walk (sim/ati.py, an assumed 0.5 counts/sqrt(s) per gauge) moved the arm off q_0 trial by
# trial (law 1 over 10 trials, biased at start-up only: max |q - q_0| 0.95 -> 1.34 mrad; with the random walk
# off, 1.00 -> 0.46). So the free-motion trial ends with 0.5 s at rest on q_0 and the controller asks the driver
# for a fresh bias 0.15 s into it (200 readings, 0.25 s at 800 Hz), as one re-zeroes an unloaded F/T sensor.
CH2_REBIAS_AT_S = 2.15


@dataclass(frozen=True)
class ArmCase:
    name: str
    chapter: str
    plant: str
    laws: tuple[str, ...]
    environment: Callable[[], object]    # a sim.environments Environment
    trial_s: float                       # T, s
    trials: int
    noise: float = 0.0                   # fast path: uniform measurement noise (Assumption 1); the rig's sensor has its own
    seed: int = 0                        # fast path: of the noise's generator
    dx: float = 0.0                      # m along X of the rest trajectory (iterative cases)
    out_and_back: bool = False           # rest trajectory back to its start at T (alignment condition)
    tuning: dict = field(default_factory=dict)  # attributes set on the laws that have them (k_fb, mu, dead_zone, ...)
    description: str = ""
    rebias_at_s: float | None = None     # rig, free motion: re-bias the handle sensor at this t of every trial
                                         # (the arm back at rest on q_0, the handle unloaded)
    arm: ArmVariation = NOMINAL          # the simulated arm changed away from the thesis's values
    law_model: str = "plant"             # the law's model: "plant" (built from the simulated, varied arm) or
                                         # "nominal" (the thesis's arm: a model error of the size of `arm`)
    dt: float = CONTROL_PERIOD_S         # fast path: the control and physics period, s (the rig: its scenario's)

    def __post_init__(self):
        if self.law_model not in ("plant", "nominal"):
            raise ValueError(f"law_model must be 'plant' or 'nominal', got {self.law_model!r}")
        if not (1e-4 <= self.dt <= 0.01):
            raise ValueError(f"dt must lie in [0.0001, 0.01] s, got {self.dt}")
        if self.trial_s < 10 * self.dt or self.trials < 1:
            raise ValueError(f"need trial_s >= 10 dt and trials >= 1, got {self.trial_s}, {self.trials}")


def _q_start(plant: str) -> tuple:
    return tuple(INITIAL_Q[plant])


CH6_GAMMA = 0.01   # §6.4


@dataclass(frozen=True)
class Person:
    """The hand at the handle of ch. 5 and 6: the limb (C_h, K_h and delta's b_x, b_v of HumanLimb, on task axes
    `axes`) and its intention x_h: "constant" (x_h = target along X), "periodic" (offset + amplitude
    sin(2 pi t / period) along X; §6.4: 0.2 + 0.1 sin(pi t / 2), so T of (6.14) is 4 s) or "circle" (§5.4:
    start + radius (sin rate t, cos rate t - 1): from the handle's start at t = 0, centre radius below it). Called:
    the environment (a HumanLimb).
    The one place for every value a case, its law and its study's windows read."""
    kind: str = "periodic"
    target: float = 0.25                 # m
    offset: float = 0.2                  # m
    amplitude: float = 0.1               # m
    period: float = 4.0                  # s
    start: tuple = (0.2, 0.0)            # m, the circle's point at t = 0 (the arm's end-effector at its start)
    radius: float = 0.1                  # m
    rate: float = 0.1                    # rad/s along the circle
    c_h: float = 1.0                     # N s/m (§6.4; §5.4: 0.5)
    k_h: float = 50.0                    # N/m (§6.4; §5.4: 11)
    b_x: float = 0.4                     # (§6.4; §5.4: 0.1)
    b_v: float = 0.1
    axes: tuple = (0,)

    def __post_init__(self):
        if self.kind not in ("constant", "periodic", "circle"):
            raise ValueError(f"intention kind must be 'constant', 'periodic' or 'circle', got {self.kind!r}")
        if not (self.period > 0 and self.k_h > 0 and self.c_h >= 0 and self.radius >= 0):
            raise ValueError(f"period and K_h must be positive, C_h and the radius >= 0, got period {self.period}, "
                             f"K_h {self.k_h}, C_h {self.c_h}, radius {self.radius}")

    def x_h(self, t: float) -> np.ndarray:
        if self.kind == "constant":
            return np.array([self.target, 0.0])
        if self.kind == "periodic":
            return np.array([self.offset + self.amplitude * math.sin(2 * math.pi * t / self.period), 0.0])
        return np.array([self.start[0] + self.radius * math.sin(self.rate * t),
                         self.start[1] - self.radius + self.radius * math.cos(self.rate * t)])

    def __call__(self) -> HumanLimb:
        return HumanLimb(self.x_h, self.c_h, self.k_h, self.b_x, self.b_v, tuple(self.axes))


CH5_PERSON = Person(kind="circle", c_h=0.5, k_h=11.0, b_x=0.1, b_v=0.1, axes=(0, 1))   # §5.4


@dataclass(frozen=True)
class JointContact:
    """The time-varying environment of §4.3 on every joint (sim.environments.MassDamperSpring): M_E, C_E, G_E times
    sin^2(pi t) until t_release, zero after. Called: the environment."""
    n: int = 6
    m_e: float = 0.01
    c_e: float = 0.1
    g_e: float = 20.0
    t_release: float = 1.0

    def __post_init__(self):
        if self.n < 1 or min(self.m_e, self.c_e, self.g_e) < 0 or self.t_release <= 0:
            raise ValueError(f"JointContact needs n >= 1, M_E, C_E, G_E >= 0 and t_release > 0, got {self}")

    def __call__(self):
        return MassDamperSpring(self.n, self.m_e, self.c_e, self.g_e, self.t_release)


CASES = {c.name: c for c in (
    ArmCase("ch2-free", "2", "planar2_ch2", ("learning_regressor", "learning_bound", "high_gain", "pd_position"),
            lambda: FreeMotion(2), 1.0, 80, dx=CH2_DX, description="§2.4.2 first case: free motion"),
    ArmCase("ch2-contact", "2", "planar2_ch2", ("learning_regressor", "learning_bound", "high_gain", "pd_position"),
            lambda: ConstantForce(0.1, 2), 1.0, 20, noise=0.01, dx=CH2_DX,
            description="§2.4.2 second case: constant force 0.1 N m on each joint, noise 0.01"),
    ArmCase("ch2-free-rig", "2", "planar2_ch2", ("learning_regressor", "learning_bound", "high_gain", "pd_position"),
            lambda: FreeMotion(2), 2.5, 10, dx=CH2_DX, out_and_back=True, tuning=RIG_LEARNING_CH2,
            rebias_at_s=CH2_REBIAS_AT_S,
            description="ch. 2 laws on the rig: free motion, out and back, alignment condition, the handle sensor "
                        "re-biased at rest in every trial"),
    ArmCase("ch3-free", "3", "planar2_ch3", ("nn_learning", "learning_bound", "pd_position"), lambda: FreeMotion(2), 1.0, 30,
            dx=CH3_DX, description="§3.3 first case: free motion"),
    ArmCase("ch3-contact", "3", "planar2_ch3", ("nn_learning", "learning_bound", "pd_position"),
            lambda: ConstantForce(0.02, 2), 1.0, 30, noise=0.01, dx=CH3_DX,
            description="§3.3 second case: constant force 0.02 N m on each joint, noise 0.01"),
    ArmCase("ch3-free-rig", "3", "planar2_ch3", ("nn_learning", "learning_bound", "pd_position"), lambda: FreeMotion(2), 2.0,
            10, dx=CH3_DX, out_and_back=True, tuning=RIG_LEARNING,
            description="ch. 3 laws on the rig: free motion, out and back, alignment condition"),
    ArmCase("ch3-contact-rig", "3", "planar2_ch3", ("nn_learning", "learning_bound", "pd_position"),
            lambda: ConstantForce(0.02, 2), 2.0, 10, dx=CH3_DX, out_and_back=True, tuning=RIG_LEARNING,
            description="ch. 3 laws on the rig: constant force 0.02 N m on each joint through the handle"),
    ArmCase("ch4-planar-rig", "4", "planar2_ch3", ("impedance_learning",),
            lambda: MassDamperSpring(2, m_e=CH4_PLANAR_M_E, x_e=_q_start("planar2_ch3")), 2.0, 10,
            tuning=RIG_IMPEDANCE_LEARNING,
            description="law 5 on the rig: the planar arm of §3.3, ch. 4's environment about the start, "
                        "joint-space out and back"),
    ArmCase("ch4-c50", "4", "puma560", ("impedance_learning",), JointContact(), 5.0, 8,
            tuning={"cost": (50.0, 0.0, 1.0)}, description="§4.3 first case: C = [50, 0, 1], the arm stiffens"),
    ArmCase("ch4-c3", "4", "puma560", ("impedance_learning",), JointContact(), 5.0, 8,
            tuning={"cost": (3.0, 0.0, 1.0)}, description="§4.3 second case: C = [3, 0, 1], the arm complies"),
    ArmCase("ch5-circle", "5", "planar2_ch5", ("intention_impedance", "zero_stiffness"),
            CH5_PERSON, 30.0, 1,
            description="§5.4: the human intends a circle of radius 0.1 m"),
    ArmCase("ch5-circle-rig", "5", "planar2_ch5", ("intention_impedance", "zero_stiffness"),
            CH5_PERSON, 30.0, 1,
            tuning=RIG_ROBUST_CH5, description="ch. 5 on the rig: the circle, sigma_j of (5.13)-(5.14) floored"),
    ArmCase("ch6-p2p", "6", "planar2_ch6", ("zero_force_p2p",), Person(kind="constant"), 10.0, 1,
            description="§6.4 first case: point-to-point x_h = 0.25 m"),
    ArmCase("ch6-periodic", "6", "planar2_ch6", ("zero_force_periodic", "zero_force_p2p"),
            Person(), 20.0, 1, description="§6.4: x_h = 0.2 + 0.1 sin(pi t / 2), (6.14) vs (6.8)"),
    ArmCase("ch6-nn", "6", "planar2_ch6", ("zero_force_nn", "zero_force_p2p"), Person(), 4.0, 1,
            description="§6.4: one period of x_h as the non-periodic case, NN (6.24)"),
)}
# law 5's control: the same inner loop with the impedance fixed at C_x^0, G_x^0 (experiments/studies.py ch. 4 says why)
CASES["ch4-planar-fixed-rig"] = dataclasses.replace(
    CASES["ch4-planar-rig"], name="ch4-planar-fixed-rig", tuning=dict(RIG_IMPEDANCE_LEARNING, ab_c=0.0, ab_g=0.0),
    description="law 5's inner loop on the rig with the impedance fixed (alpha beta_C = alpha beta_G = 0)")
# ch. 6 on the rig: the same cases with the inner loop made robust to measured signals (RIG_INNER_LOOP)
for _name in ("ch6-p2p", "ch6-periodic", "ch6-nn"):
    CASES[_name + "-rig"] = dataclasses.replace(CASES[_name], name=_name + "-rig", tuning=RIG_INNER_LOOP,
                                                description=CASES[_name].description + ", on the rig")

ARM_LAWS = ("learning_regressor", "learning_bound", "high_gain", "nn_learning", "intention_impedance",
            "zero_stiffness", "zero_force_p2p", "zero_force_periodic", "zero_force_nn", "pd_position",
            "impedance_learning")


_OVERRIDES: dict[str, dict] = {}   # per case, the changes `overrides` has in force


def get(name: str) -> ArmCase:
    """The case `name` of the registry, with the changes of any `overrides` in force."""
    try:
        base = CASES[name]
    except KeyError:
        raise ValueError(f"unknown arm case {name!r} (known: {', '.join(CASES)})") from None
    return varied(base, _OVERRIDES.get(name, {}))


def varied(case: ArmCase, changes: dict) -> ArmCase:
    """`case` with `changes`, dotted paths into its fields: {"environment.k_h": 80.0, "trial_s": 30.0,
    "tuning.alpha": 0.02}; a ValueError in one line names an unknown parameter, a value of the wrong type, or a
    value the parameter's own checks refuse."""
    for path, value in changes.items():
        case = _replaced(case, path.split("."), value, f"{case.name}.{path}")
    return case


def plant_file(case: ArmCase):
    """The MJCF file of the case's simulated arm (its variation applied)."""
    return model_path(case.plant, case.arm)


def plant(case: ArmCase, dt: float | None = None):
    """The case's simulated arm (sim.arm_plant.ArmSim) at period dt (the case's by default)."""
    from sim.arm_plant import ArmSim
    return ArmSim(case.plant, dt=case.dt if dt is None else dt, path=plant_file(case))


def law_model(case: ArmCase) -> cm.RobotModel:
    """The Pinocchio model the case's laws are built on: of the simulated arm, or of the thesis's ("nominal")."""
    return cm.load(case.plant, plant_file(case) if case.law_model == "plant" else None)


def tuning_unused(case: ArmCase) -> list[str]:
    """The keys of `case.tuning` that none of its laws has (a misspelt gain would otherwise change nothing)."""
    rm = cm.load(case.plant)
    laws = [_build_law(case, law, rm, case.dt) for law in case.laws]
    return [k for k in case.tuning if not any(hasattr(law, k) for law in laws)]


def _replaced(obj, keys: list[str], value, where: str):
    key, rest = keys[0], keys[1:]
    if isinstance(obj, dict):
        if rest:
            raise ValueError(f"{where}: {key!r} is a plain value, it has no parameter {rest[0]!r}")
        return {**obj, key: value}
    if not dataclasses.is_dataclass(obj):
        raise ValueError(f"{where}: {'.'.join(where.split('.')[1:-len(keys)])} is fixed in experiments/cases.py, "
                         f"it has no parameters to set")
    names = [f.name for f in dataclasses.fields(obj)]
    if key not in names:
        raise ValueError(f"{where}: unknown parameter {key!r} (known: {', '.join(names)})")
    current = getattr(obj, key)
    if rest:
        new = _replaced(current, rest, value, where)
    elif isinstance(current, bool) or isinstance(value, bool):
        if not isinstance(value, bool) or not isinstance(current, (bool, type(None))):
            raise ValueError(f"{where}: expected {type(current).__name__}, got {value!r}")
        new = value
    elif isinstance(current, float) and isinstance(value, (int, float)):
        new = float(value)
    elif isinstance(current, tuple) and isinstance(value, (list, tuple)):
        new = tuple(value)
    elif current is None or isinstance(value, type(current)):
        new = value
    else:
        raise ValueError(f"{where}: expected {type(current).__name__}, got {value!r}")
    try:
        return dataclasses.replace(obj, **{key: new})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def check(changes: dict[str, dict]) -> None:
    """ValueError in one line for the first change of {case: {path: value}} that `varied` refuses, or that sets a
    law parameter no law of the case has (built once here, not at every `get`)."""
    for name, ch in changes.items():
        get(name)
        case = varied(CASES[name], ch)
        keys = [p.split(".", 1)[1] for p in ch if p.startswith("tuning.")]
        unused = [k for k in keys if k in tuning_unused(case)] if keys else []
        if unused:
            raise ValueError(f"{name}.tuning.{unused[0]}: no law of the case has a parameter {unused[0]!r} "
                             f"(laws: {', '.join(case.laws)})")


@contextlib.contextmanager
def overrides(changes: dict[str, dict]):
    """Within the block, `get(name)` returns case `name` varied by `changes[name]` (every change checked first)."""
    check(changes)
    saved = dict(_OVERRIDES)
    for name, ch in changes.items():
        _OVERRIDES[name] = {**_OVERRIDES.get(name, {}), **ch}
    try:
        yield
    finally:
        _OVERRIDES.clear()
        _OVERRIDES.update(saved)


def parse_settings(items: list[str]) -> dict[str, dict]:
    """`CASE.PATH=VALUE` strings (VALUE a TOML value: 80, 0.5, "circle", [0.2, -0.1]) as {case: {path: value}}."""
    import tomllib
    out: dict[str, dict] = {}
    for item in items:
        target, eq, text = item.partition("=")
        name, dot, path = target.strip().partition(".")
        if not eq or not dot or not path:
            raise ValueError(f"--set {item!r}: expected CASE.PARAMETER=VALUE, e.g. ch6-periodic.environment.k_h=80")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            raise ValueError(f"--set {item!r}: {text.strip()!r} is not a TOML value (strings in quotes)") from None
        out.setdefault(name, {})[path] = value
    return out


def rest_trajectory(case: ArmCase, rm: cm.RobotModel, t_trial: float, dt: float) -> L.Reference:
    """q_0 = integral of J^-1 x_0' (§2.4.1) for the case's minimum-jerk Cartesian move of dx along X in 1 s from
    the arm's start; out and back: the return in the next second, then at rest (q_0(T) = q_0(0))."""
    q_start = np.array(_q_start(case.plant), float)
    x0 = cm.ee_position(rm, rm.data(), q_start)
    dx = case.dx

    def x_of_t(t):
        if case.out_and_back and t > 1.0:
            p, dp, ddp = signals.min_jerk(t - 1.0, 1.0)
            p, dp, ddp = 1.0 - p, -dp, -ddp
        else:
            p, dp, ddp = signals.min_jerk(t, 1.0)
        return x0 + np.array([dx * p, 0.0]), np.array([dx * dp, 0.0]), np.array([dx * ddp, 0.0])
    n = int(round(t_trial / dt))
    return L.Reference(*trajectory.joint_reference(rm, x_of_t, q_start, n, dt))


def joint_out_and_back(case: ArmCase, dt: float):
    """q_0 of a joint-space case: ch. 4's profile of CH4_PLANAR_DQ on every joint in 1 s from the start pose and
    back in the next second, then at rest (q_0(T) = q_0(0): the alignment condition)."""
    from control.impedance_learning import puma_task_trajectory
    n = int(round(case.trial_s / dt))
    start = np.array(_q_start(case.plant))
    q1, dq1, ddq1 = puma_task_trajectory(n, dt, t_f=1.0, nv=len(start))   # 0 -> 2 rad at t_f
    scale = CH4_PLANAR_DQ / 2.0
    back = np.arange(n) * dt > 1.0
    k = np.clip(np.arange(n) - int(round(1.0 / dt)), 0, n - 1)
    q = np.where(back[:, None], 2.0 - q1[k], q1) * scale + start
    dq = np.where(back[:, None], -dq1[k], dq1) * scale
    ddq = np.where(back[:, None], -ddq1[k], ddq1) * scale
    return q, dq, ddq


def build_law(case: ArmCase, law: str, rm: cm.RobotModel, dt: float | None = None, delay: int = 0):
    """The law `law` with the case's chapter parameters on model `rm` at sample time dt (the case's by default),
    refused in one line when one of its loops is beyond its sampled-data limit (control/stability.py) with `delay`
    samples between a measurement and its command (0: the fast path, whose simulator integrates a law's velocity
    feedback implicitly; 1: the rig, where the command of a sample acts at the next SYNC)."""
    dt = case.dt if dt is None else dt
    obj = _tuned_law(case, law, rm, dt)
    stability.refuse(sampled_loops(case, obj, rm, dt, delay), f"case {case.name}, law {law} at dt = {dt:g} s")
    return obj


def _tuned_law(case: ArmCase, law: str, rm: cm.RobotModel, dt: float):
    """The law with the chapter's parameters and the case's tuning set on it, before any guard."""
    obj = _build_law(case, law, rm, dt)
    for attr, value in case.tuning.items():
        if hasattr(obj, attr):
            setattr(obj, attr, value)
    return obj


def sampled_loops(case: ArmCase, law, rm: cm.RobotModel, dt: float, delay: int = 0) -> list:
    """The sampled loops of a built law of `case` (control/stability.py Loop), each with its gain and its bound at
    period dt and `delay` samples of command delay. A velocity feedback is a loop only where it is explicit
    (delay > 0: the fast path's simulator integrates it implicitly, sim/arm_plant.py set_velocity_gain)."""
    from control.arm import AdaptiveImpedanceArm, DerivativeFilter, PositionBasedArm
    from control.impedance_learning import ImpedanceLearning
    from control.laws import ZeroForceAdaptive
    loops = []
    name = getattr(law, "name", type(law).__name__)
    if isinstance(law, L.IterativeImpedanceLaw):
        m_min = law.m_min if law.m_min is not None else L.min_inertia(rm)
        if delay > 0:
            loops.append(stability.first_order(name, "impedance-error feedback K z_bar", "(2.22)", law.k_fb / m_min, dt,
                                               delay, "K (k_fb)", "Theorems 1-4: any K > 0"))
        if law.m_min is not None:
            loops.append(stability.capped_rate(name, law.mu))
    elif isinstance(law, ImpedanceLearning):
        m_min = L.min_inertia(rm)
        if delay > 0:
            loops.append(stability.first_order(name, "inner-loop damping K_D", "(4.26)", float(np.max(law.k_d)) / m_min,
                                               dt, delay, "K_D (k_d)", "Theorem 5: any K_D > 0"))
        else:
            loops.append(stability.oscillator(name, "inner-loop stiffness K_P", "(4.26)",
                                              math.sqrt(float(np.max(law.k_p)) / m_min), dt, "K_P (k_p)",
                                              "Theorem 5: any K_P > 0"))
    elif isinstance(law, AdaptiveImpedanceArm):
        q0 = np.array(_q_start(case.plant), float)
        J = cm.jacobian(rm, rm.data(), q0)
        lam_x = np.linalg.inv(J @ np.linalg.solve(cm.mass_matrix(rm, rm.data(), q0), J.T))   # task-space inertia
        loops.append(stability.first_order(name, "feedback K_x z", "(5.13)", law.k_x / float(np.linalg.eigvalsh(lam_x).min()),
                                           dt, delay, "K_x", "Theorem 6: any K_x > 0"))
        loops.append(stability.derivative_filter(name, DerivativeFilter().w, dt))   # x_0's, made at the first sample
        if law.intention:
            loops.append(stability.first_order(name, "intention estimate against the limb", "(5.9)",
                                               law.alpha * law.nodes * getattr(case.environment, "k_h", 0.0), dt,
                                               delay, "alpha", "(5.9): no bound given"))
    elif isinstance(law, PositionBasedArm):
        m_min = L.min_inertia(rm)
        if delay > 0:
            loops.append(stability.first_order(name, "inner-loop damping K_D", "(6.28)", law.k_d / m_min, dt, delay,
                                               "K_D", "Slotine and Li: any K_D > 0"))
        loops.append(stability.derivative_filter(name, law.data.qf.w, dt))
        k_h = getattr(case.environment, "k_h", 0.0)
        for zf in law.outer.values():
            if not isinstance(zf, ZeroForceAdaptive):
                continue
            estimate = zf.estimate_loop(k_h, dt, delay, name)
            loops.append(estimate)
            if estimate.dimensionless:   # (6.14): a table updated once per period, no per-sample integrator
                continue
            # ... and through the inner loop, on the arm's slowest axis (the largest eigenvalue of M at the start)
            q0 = np.array(_q_start(case.plant), float)
            m_max = float(np.linalg.eigvalsh(cm.mass_matrix(rm, rm.data(), q0)).max())
            G = stability.pd_tracking(m_max, law.k_d, law.lam, law.data.qf.w, dt, delay)
            loops.append(stability.through_position_loop(name, "intention estimate through the inner loop",
                                                         estimate.equation, estimate.gain, G, "gamma",
                                                         f"{estimate.theorem} (x tracks x_d exactly)"))
    return loops


def _build_law(case: ArmCase, law: str, rm: cm.RobotModel, dt: float):
    if law not in case.laws:
        raise ValueError(f"arm case {case.name}: law {law!r} does not run on it (laws: {', '.join(case.laws)})")
    if case.chapter in ("2", "3"):
        ref = rest_trajectory(case, rm, case.trial_s, dt)
        if law == "pd_position":
            return L.PDPosition(rm, ref)
        m_min = L.min_inertia(rm)
        if case.chapter == "2":
            md, cd, gd = CH2_IMPEDANCE
            if law == "learning_regressor":
                obj = L.LearningImpedanceRegressor(rm, ref, m_min=m_min, **CH2_LEARNING)
            elif law == "learning_bound":
                obj = L.LearningImpedanceBound(rm, ref, m_d=md, c_d=cd, g_d=gd, m_min=m_min)
            else:
                k_m, k_c, k_g = L.known_bounds(rm)   # (2.54): K_3 >= k_G + b_f, b_f as law 1's (2.24)
                obj = L.HighGainImpedance(rm, ref, k_m, k_c, k_g + CH2_B_F, m_d=md, c_d=cd, g_d=gd, m_min=m_min)
            obj.sign_eps = CH2_SIGN_EPS
            return obj
        md, cd, gd = CH3_IMPEDANCE
        if law == "nn_learning":
            obj = L.NNLearningImpedance(rm, ref, m_min=m_min, mu=CH3_MU)
        else:
            obj = L.LearningImpedanceBound(rm, ref, m_d=md, c_d=cd, g_d=gd, k_fb=1.0, s0=0.04,
                                           m_min=m_min, mu=CH3_MU)
        obj.sign_eps, obj.widen_layer = CH3_SIGN_EPS, False
        return obj
    if case.chapter == "4":
        from control.impedance_learning import ImpedanceLearning, puma_task_trajectory
        if case.plant == "puma560":   # §4.3: every joint 0 -> 2 rad in T, the law's own (the thesis's) gains
            return ImpedanceLearning(rm, *puma_task_trajectory(int(round(case.trial_s / dt)), dt, case.trial_s))
        q0, dq0, ddq0 = joint_out_and_back(case, dt)
        return ImpedanceLearning(rm, q0, dq0, ddq0, cost=(50.0, 0.0, 1.0), q_start=q0[0], **CH4_PLANAR)
    if case.chapter == "5":
        from control.arm import AdaptiveImpedanceArm
        return AdaptiveImpedanceArm(rm, intention=(law == "intention_impedance"))
    from control.arm import PositionBasedArm
    from control.laws import ZeroForceAdaptive
    # §6.4: gamma = 0.01, the literal (6.4) (K_h = 50 makes it fast enough), no velocity filter in simulation
    intention = {"zero_force_p2p": "constant", "zero_force_periodic": "periodic", "zero_force_nn": "rbf"}[law]
    zf = ZeroForceAdaptive(gamma=CH6_GAMMA, velocity_filter_hz=0.0, cancel_impedance=True, intention=intention,
                           M_x=0.1, C_x=10.0, period=case.environment.period)   # the person's period: T of (6.14)
    return PositionBasedArm(rm, {0: zf}, name=law)


LIMITS_HEADER = ("| case | law | loop | equation | runs at | limit | margin | the thesis |\n"
                 "|---|---|---|---|---|---|---|---|")


def limits(names=None) -> list[str]:
    """The sampled loops of every law of the named cases (all when empty), as table rows: the fast path's at the
    case's dt, without delay; a rig case ("-rig") at the rig arm's period with its sample of delay."""
    rows = []
    for name in names or CASES:
        c = get(name)
        rig = name.endswith("-rig")
        dt, delay = (ARM_CONTROL_PERIOD_S, 1) if rig else (c.dt, 0)
        rm = law_model(c)
        for law in c.laws:
            obj = _tuned_law(c, law, rm, dt)    # unguarded: a loop beyond its limit is printed, not refused
            for lp in sampled_loops(c, obj, rm, dt, delay):
                where = "per period" if lp.quantity == "gamma K_h" else f"dt {dt * 1e3:g} ms, delay {delay}"
                rows.append(f"| {name} | {law} | {lp.name} | {lp.equation} | {lp.quantity} = {lp.product:.3g} "
                            f"({where}) | {lp.bound:.3g} | {lp.margin:.3g} | {lp.theorem} |")
    return rows


def joint_reference(case: ArmCase, rm: cm.RobotModel, dt: float):
    """q_0, q_0', q_0'' over one trial for the cases that track one (ch. 2-4), else None."""
    if case.chapter in ("2", "3"):
        ref = rest_trajectory(case, rm, case.trial_s, dt)
        return ref.q, ref.dq, ref.ddq
    if case.chapter == "4":
        if case.plant == "puma560":
            from control.impedance_learning import puma_task_trajectory
            return puma_task_trajectory(int(round(case.trial_s / dt)), dt, case.trial_s)
        return joint_out_and_back(case, dt)
    return None


def impedance_of(case: ArmCase) -> tuple[float, float, float]:
    """M_d, C_d, G_d of the case's target impedance (the iterative chapters)."""
    return CH2_IMPEDANCE if case.chapter == "2" else CH3_IMPEDANCE
