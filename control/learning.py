"""Learning impedance control (thesis ch. 2) and NN learning impedance control (ch. 3) for an n-joint arm.

All laws share the auxiliary impedance error of §2.1: with e = q - q_0 and the target impedance model
M_d e'' + C_d e' + G_d e = -tau_e (2.8), choose Lambda + Gamma = K_d, Gamma Lambda = K_p (2.12) and
    tau_l' + Gamma tau_l = K_f tau_e_hat (2.21),   z_bar = e' + Lambda e + tau_l (2.23),
    q_r' = q_0' - Lambda e - tau_l,   q_r'' = q_0'' - Lambda e' - tau_l' (2.20),
so that z_bar = q' - q_r' and z_bar -> 0 makes the arm obey the target impedance (2.16)-(2.17).
Iterative laws learn a time-indexed table theta_hat^k(t_i) updated pointwise across iterations k.

Sampled form of the pointwise learning laws (2.26), (2.48), (3.10): in continuous time theta_hat^k(t) is an
algebraic function of z_bar^k(t) that the same instant's torque uses; sampled at 1 kHz that loop is a static
gain S^-1 ||Y||^2 on z_bar and the arm diverges in the first trial (measured: |tau| > 1e20 N m with (2.67)).
Updating theta_hat(t_i) with z_bar(t_i), the sample the torque tau(t_i) cannot affect, diverges over the
iterations instead (the torque at t_i acts on z_bar from t_{i+1} on). So the torque at trial k uses the table
entry learned in trial k-1, and the entry is updated one sample later with Y(t_i) and z_bar^k(t_{i+1}): the
one-step-lead P-type form of iterative learning control.

Sign convention: tau_e is the torque the robot exerts on the environment (2.4); Y below is the Slotine-Li
regressor with Y theta = M q_r'' + C q_r' + G, i.e. minus the thesis's Y of (2.19) (its proof (2.29) uses
Y theta = -(M q_r'' + C q_r' + G)), so tau_ct = Y theta_hat and the learning law (2.26) reads
theta_hat^k = theta_hat^{k-1} - S^-1 Y^T z_bar.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from control import model as cm
from control.signals import norm, smooth_sign, spectral_norm_sq
from core.conventions import CONTROL_PERIOD_S


def split_impedance(m_d: float, c_d: float, g_d: float) -> tuple[float, float]:
    """Lambda, Gamma of (2.12) for a diagonal model: the roots of s^2 - K_d s + K_p.

    Choice: Gamma takes the smaller root, since the residual impedance error is bounded by ||M_d Gamma|| b_f
    (Theorem 1 (i)); for G_d = 0 that makes Gamma = 0 and tau_l the integral of K_f tau_e."""
    if m_d <= 0 or c_d < 0 or g_d < 0:
        raise ValueError(f"impedance model needs M_d > 0, C_d >= 0, G_d >= 0 (got {m_d}, {c_d}, {g_d})")
    k_d, k_p = c_d / m_d, g_d / m_d
    disc = k_d * k_d - 4 * k_p
    if disc < 0:
        raise ValueError(f"(2.12) has no real positive Lambda, Gamma for K_d = {k_d}, K_p = {k_p} (needs K_d^2 >= 4 K_p)")
    root = math.sqrt(disc)
    return (k_d + root) / 2, (k_d - root) / 2


@dataclass
class Reference:
    """The rest position q_0 with its derivatives on the trial's sample grid (arrays n x nv)."""
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray

    def at(self, i: int):
        i = min(i, len(self.q) - 1)
        return self.q[i], self.dq[i], self.ddq[i]


class ImpedanceErrorState:
    """tau_l filter (2.21), discretised exactly for a sample-held tau_e_hat, and the signals of (2.20)-(2.23)."""

    def __init__(self, m_d: float, c_d: float, g_d: float, nv: int):
        self.m_d, self.c_d, self.g_d = m_d, c_d, g_d
        self.lam, self.gam = split_impedance(m_d, c_d, g_d)
        self.k_f = 1.0 / m_d
        self.nv = nv
        self.reset()

    def reset(self):
        self.tau_l = np.zeros(self.nv)

    def update(self, ref: Reference, i: int, q, v, tau_e_hat, dt: float):
        """Returns z_bar, q_r', q_r'' at sample i, then advances tau_l to the next sample."""
        q0, dq0, ddq0 = ref.at(i)
        e, de = q - q0, v - dq0
        dtau_l = self.k_f * tau_e_hat - self.gam * self.tau_l
        z_bar = de + self.lam * e + self.tau_l
        v_r = dq0 - self.lam * e - self.tau_l
        a_r = ddq0 - self.lam * de - dtau_l
        if self.gam > 0:
            decay = math.exp(-self.gam * dt)
            self.tau_l = decay * self.tau_l + (1 - decay) / self.gam * self.k_f * tau_e_hat
        else:
            self.tau_l = self.tau_l + dt * self.k_f * tau_e_hat
        return z_bar, v_r, a_r


def impedance_error(trial, ref: Reference, m_d: float, c_d: float, g_d: float) -> np.ndarray:
    """w = M_d e'' + C_d e' + G_d e + tau_e (2.9) from a trial's true signals (n x nv)."""
    n = len(trial.t)
    e = trial.q - ref.q[:n]
    de = trial.v - ref.dq[:n]
    dde = trial.a - ref.ddq[:n]
    return m_d * dde + c_d * de + g_d * e + trial.f


@dataclass
class IterativeData:
    """What an iterative law changes while it runs: the impedance-error filter tau_l (2.21), the learned tables
    (one row per sample of the trial), and the table update that waits for the next sample's z_bar."""
    err: ImpedanceErrorState
    tables: dict = field(default_factory=dict)
    pending: object = None


class IterativeImpedanceLaw:
    """Common part: reference, impedance-error state, feedback K z_bar (2.22), and the learned table. The law's
    attributes are its parameters; everything it learns or filters is in `data` (IterativeData), as Pinocchio
    keeps a Model apart from its Data."""
    name = "learning"

    def __init__(self, rm: cm.RobotModel, ref: Reference, m_d: float, c_d: float, g_d: float, k_fb: float,
                 m_min: float | None = None, mu: float = 0.5):
        self.rm, self.ref = rm, ref
        self.d = rm.data()
        self.impedance = (m_d, c_d, g_d)
        self.data = self.new_data()
        self.k_fb = k_fb
        self.dt = CONTROL_PERIOD_S
        self.log: dict = {}
        self.k = 0
        self.sign_eps = 0.0
        self.m_min, self.mu = m_min, mu  # the sampled-data cap of rate_scale / sgn (None: off)
        self.dead_zone = 0.0             # rad/s: see learn_next
        self.q_filter_hz = 0.0           # Hz: see end_trial
        self.alignment = False           # trials follow one another without a reset: see start_trial
        self.widen_layer = True          # see sgn

    def new_data(self) -> IterativeData:
        return IterativeData(ImpedanceErrorState(*self.impedance, self.rm.nv))

    def reset(self, data: IterativeData | None = None) -> None:
        """Forget everything learned, the tables and the filter (or start from `data`, a snapshot)."""
        self.data = self.new_data() if data is None else data

    def table(self, key: str, shape: tuple) -> np.ndarray:
        """The learned table `key`, made (zeros) for a trial of shape[0] samples when missing or too short."""
        tab = self.data.tables.get(key)
        if tab is None or len(tab) < shape[0]:
            tab = self.data.tables[key] = np.zeros(shape)
        return tab

    def rate_scale(self, loop_gain: float) -> float:
        """Scale for the learning rates where the sampled loop needs it. One sample after the torque, z_bar moves
        by dt (M + dt K)^-1 dtau, and a pointwise update dtau = -g z_bar (g: the update's loop gain, e.g.
        S^-1 ||Y||^2) contracts z_bar only while g dt / (m_min + dt K) < 2 (m_min: the smallest eigenvalue of
        M). With m_min set, the rates are scaled down to mu times that bound, sample by sample; with None the
        thesis's rates are used as they are (the continuous-time law, which sampled at 1 kHz diverges)."""
        if self.m_min is None or loop_gain <= 0:
            return 1.0
        return min(1.0, self.mu * 2.0 * (self.m_min + self.dt * self.k_fb) / (self.dt * loop_gain))

    def sgn(self, z: np.ndarray, gain: float = 0.0) -> np.ndarray:
        """sgn of (2.24), (2.47), (2.54), (3.9); with sign_eps > 0 the smooth threshold tanh(z / eps) that
        Remark 16 allows (a sampled controller chatters on the discontinuity). With m_min set and widen_layer,
        the boundary layer widens with the switching term's `gain` so that its slope gain / eps stays within mu
        times the sampled-data bound 2 m_min / dt (a growing gain would otherwise turn it into chattering). That
        turns the high switching gain Remark 16 blames for law 2's chattering into a bounded linear one; with
        widen_layer False the layer stays sign_eps wide, the smooth threshold function as Remark 16 has it."""
        eps = self.sign_eps
        if eps > 0 and self.widen_layer and self.m_min is not None and gain > 0:
            eps = max(eps, gain * self.dt / (self.mu * 2.0 * self.m_min))
        return smooth_sign(z, eps)

    @property
    def velocity_gain(self) -> float:
        """d tau / d q' of the feedback -K z_bar: a simulator may integrate it implicitly (sim.arm_plant.ArmSim)."""
        return self.k_fb

    def learn_next(self, z_bar: np.ndarray, update) -> None:
        """Apply the previous sample's pending table update with this sample's z_bar, then queue `update`.

        With dead_zone > 0 the update sees z_bar shrunk by that radius (zero inside it): the dead-zone
        modification of robust adaptive control (Ioannou and Sun, §8.5). The thesis's laws have none; with
        measured velocities their pointwise updates integrate the noise in z_bar over the iterations, and
        B_hat, whose update s_B L^T z_bar >= 0 only grows, then chatters the switching term."""
        d = self.data
        if d.pending is not None:
            if self.dead_zone > 0:
                size = norm(z_bar)
                z_bar = z_bar * (max(0.0, 1.0 - self.dead_zone / size) if size > 0 else 0.0)
            d.pending(z_bar)
        d.pending = update

    def start_trial(self, k: int, n_steps: int, dt: float) -> None:
        """Under the alignment condition (`alignment`, set by the runner) the impedance-error filter tau_l carries
        over from the last trial, as z_bar^k(0) = z_bar^{k-1}(t_f) in the proof of Lemma 1 needs; a reset would
        make z_bar jump by tau_l at every trial start (on the rig in contact: peak w 0.17 -> 5 N m by trial 3)."""
        self.data.pending = None
        if n_steps > len(self.ref.q):
            raise ValueError(f"{self.name}: the trial has {n_steps} samples but the rest trajectory only {len(self.ref.q)}")
        self.k, self.dt = k, dt
        if not self.alignment or k == 1:
            self.data.err.reset()
        self._allocate(n_steps)

    def _allocate(self, n_steps: int) -> None:
        pass

    def learned(self) -> list[np.ndarray]:
        """The tables learned along the trial (first axis: the sample index)."""
        return list(self.data.tables.values())

    def end_trial(self) -> None:
        """With q_filter_hz > 0 every learned table is low-passed along the trial, forwards and backwards (zero
        phase), before the next trial uses it: the Q-filter of iterative learning control (Bristow et al.,
        IEEE CSM 2006), which keeps measurement noise learned at single samples from being replayed as torque.
        The thesis's laws have none (0 here by default)."""
        if self.q_filter_hz > 0:
            for table in self.learned():
                zero_phase_lowpass(table, self.q_filter_hz, self.dt)


def zero_phase_lowpass(x: np.ndarray, hz: float, dt: float) -> None:
    """First-order low-pass at `hz` along axis 0, forwards then backwards, in place."""
    a = 1.0 - math.exp(-2.0 * math.pi * hz * dt)
    for i in range(1, len(x)):
        x[i] = x[i - 1] + a * (x[i] - x[i - 1])
    for i in range(len(x) - 2, -1, -1):
        x[i] = x[i + 1] + a * (x[i] - x[i + 1])


class LearningImpedanceRegressor(IterativeImpedanceLaw):
    """Law 1, §2.2: tau = tau_ct + tau_fb + tau_com + tau_e_hat (2.18) with tau_ct = Y theta_hat (2.19),
    tau_fb = -K z_bar (2.22), tau_com = -b_f sgn(z_bar) (2.24), and the learning law (2.26)
    theta_hat^k(t) = theta_hat^{k-1}(t) - S^-1 Y^T z_bar^k(t). Y from Pinocchio (control.model), theta^0 = 0.
    Defaults K = 50 I, as (2.67); the thesis gives no S for this law, so S^-1 = 20 I as S_0^-1 of (2.67)."""
    name = "learning_regressor"

    def __init__(self, rm, ref, m_d=0.1, c_d=8.0, g_d=0.1, k_fb=50.0, s_inv=20.0, b_f=0.01, m_min=None, mu=0.5):
        super().__init__(rm, ref, m_d, c_d, g_d, k_fb, m_min, mu)
        self.s_inv, self.b_f = s_inv, b_f

    def _allocate(self, n_steps):
        self.table("theta", (n_steps, self.rm.n_params))

    def step(self, obs):
        z, v_r, a_r = self.data.err.update(self.ref, obs.i, obs.q, obs.v, obs.f, self.dt)
        Y = cm.slotine_li_regressor(self.rm, self.d, obs.q, obs.v, v_r, a_r)
        theta = self.data.tables["theta"][obs.i]
        tau = Y @ theta - self.k_fb * z - self.b_f * self.sgn(z) + obs.f

        gain = self.s_inv * self.rate_scale(self.s_inv * spectral_norm_sq(Y))

        def update(z_next, theta=theta, Y=Y):
            theta -= gain * (Y.T @ z_next)
        self.learn_next(z, update)
        self.log = {"z_bar": z}
        return tau


class LearningImpedanceBound(IterativeImpedanceLaw):
    """Law 2, §2.3: tau_0 = tau_ct,0 + tau_fb + tau_e_hat (2.45), tau_ct,0 = -Y_0 theta_hat_0 (2.46) with
    Y_0 = [||q_r''|| sgn(z_bar), ||q'|| ||q_r'|| sgn(z_bar), sgn(z_bar)] (2.47) and the learning law (2.48)
    theta_hat_0^k = theta_hat_0^{k-1} + S_0^-1 Y_0^T z_bar; theta_hat_0 estimates [k_M, k_C, k_G + b_f].
    Defaults (2.66)-(2.67): M_d = 0.1 I, C_d = 8 I, G_d = 0.1 I, K = 50 I, S_0 = 0.05 I, theta^0 = 0."""
    name = "learning_bound"

    def __init__(self, rm, ref, m_d=0.1, c_d=8.0, g_d=0.1, k_fb=50.0, s0=0.05, m_min=None, mu=0.5):
        super().__init__(rm, ref, m_d, c_d, g_d, k_fb, m_min, mu)
        if s0 <= 0:
            raise ValueError(f"S_0 must be positive definite, got {s0}")
        self.s_inv = 1.0 / s0

    def _allocate(self, n_steps):
        self.table("theta", (n_steps, 3))

    def step(self, obs):
        z, v_r, a_r = self.data.err.update(self.ref, obs.i, obs.q, obs.v, obs.f, self.dt)
        theta = self.data.tables["theta"][obs.i]
        scale = np.array([norm(a_r), norm(obs.v) * norm(v_r), 1.0])
        sg = self.sgn(z, float(np.abs(theta) @ scale))
        Y0 = np.column_stack([scale[0] * sg, scale[1] * sg, sg])
        tau = -Y0 @ theta - self.k_fb * z + obs.f
        gain = self.s_inv * self.rate_scale(self.s_inv * spectral_norm_sq(Y0))

        def update(z_next, theta=theta, Y0=Y0):
            theta += gain * (Y0.T @ z_next)
        self.learn_next(z, update)
        self.log = {"z_bar": z, "theta_hat": self.data.tables["theta"][obs.i].copy()}
        return tau


class HighGainImpedance(IterativeImpedanceLaw):
    """Law 3, (2.53)-(2.55): tau_0 = -(K_1 ||q_r''|| + K_2 ||q'|| ||q_r'|| + K_3) sgn(z_bar) - K z_bar + tau_e_hat
    with known bounds k_1 >= k_M, k_2 >= k_C, k_3 >= k_G + b_f (Assumption 2). Not iterative: nothing is learned.
    `known_bounds(rm)` gives k_M, k_C, k_G of a model by sampling its workspace."""
    name = "high_gain"

    def __init__(self, rm, ref, k_1, k_2, k_3, m_d=0.1, c_d=8.0, g_d=0.1, k_fb=50.0, m_min=None, mu=0.5):
        super().__init__(rm, ref, m_d, c_d, g_d, k_fb, m_min, mu)
        if min(k_1, k_2, k_3) <= 0:
            raise ValueError(f"(2.54) needs positive K_1, K_2, K_3 (got {k_1}, {k_2}, {k_3})")
        self.k_1, self.k_2, self.k_3 = k_1, k_2, k_3

    def step(self, obs):
        z, v_r, a_r = self.data.err.update(self.ref, obs.i, obs.q, obs.v, obs.f, self.dt)
        gain = self.k_1 * norm(a_r) + self.k_2 * norm(obs.v) * norm(v_r) + self.k_3
        self.log = {"z_bar": z}
        return -gain * self.sgn(z, gain) - self.k_fb * z + obs.f


class PDPosition:
    """Baseline: PD position control on the rest trajectory with gravity compensation,
    tau = G(q) + K_P (q_0 - q) + K_D (q_0' - q'), which ignores the interaction force (the stiff position control
    that ch. 1 sets impedance control against). Defaults K_P = 20 N m/rad, K_D = 1 N m s/rad: critically damped
    or better on the planar arms, and K_D dt / M_min < 1 so it also runs at 1 kHz with a sample of delay."""
    name = "pd_position"

    def __init__(self, rm: cm.RobotModel, ref: Reference, k_p: float = 20.0, k_d: float = 1.0):
        if k_p <= 0 or k_d < 0:
            raise ValueError(f"PD position control needs K_P > 0 and K_D >= 0 (got {k_p}, {k_d})")
        self.rm, self.ref, self.d = rm, ref, rm.data()
        self.k_p, self.k_d = k_p, k_d
        self.log: dict = {}

    @property
    def velocity_gain(self) -> float:
        return self.k_d

    def start_trial(self, k: int, n_steps: int, dt: float) -> None:
        pass

    def end_trial(self) -> None:
        pass

    def step(self, obs):
        q0, dq0, _ = self.ref.at(obs.i)
        e = q0 - obs.q
        self.log = {"e": e}
        return cm.gravity(self.rm, self.d, obs.q) + self.k_p * e + self.k_d * (dq0 - obs.v)


def known_bounds(rm: cm.RobotModel, samples: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """k_M >= ||M(q)||, k_C >= ||C(q, q')|| / ||q'||, k_G >= ||G(q)|| (Property 4, spectral norms) by sampling."""
    rng = np.random.default_rng(seed)
    d = rm.data()
    k_m = k_c = k_g = 0.0
    for _ in range(samples):
        q = rng.uniform(-math.pi, math.pi, rm.nv)
        v = rng.normal(size=rm.nv)
        k_m = max(k_m, np.linalg.norm(cm.mass_matrix(rm, d, q), 2))
        k_c = max(k_c, np.linalg.norm(cm.coriolis(rm, d, q, v), 2) / np.linalg.norm(v))
        k_g = max(k_g, np.linalg.norm(cm.gravity(rm, d, q)))
    return k_m, k_c, k_g


def min_inertia(rm: cm.RobotModel, samples: int = 500, seed: int = 0) -> float:
    """The smallest eigenvalue of M(q) over the workspace, by sampling: the m_min of the sampled learning bound."""
    rng = np.random.default_rng(seed)
    d = rm.data()
    return min(float(np.linalg.eigvalsh(cm.mass_matrix(rm, d, rng.uniform(-math.pi, math.pi, rm.nv))).min())
               for _ in range(samples))


class _Gaussians:
    """Gaussian RBF nodes exp(-||u - mu_l||^2 / sigma^2) of (3.2)."""

    def __init__(self, p: int, dim: int, center: float, variance: float):
        if p < 1 or variance <= 0:
            raise ValueError(f"need p >= 1 nodes and a positive variance (got {p}, {variance})")
        self.mu = np.full((p, dim), center)
        self.var = variance

    def __call__(self, u: np.ndarray) -> np.ndarray:
        return np.exp(-((u[None, :] - self.mu) ** 2).sum(axis=1) / self.var)


class NNLearningImpedance(IterativeImpedanceLaw):
    """Law 4, ch. 3: tau_nn = M_hat q_r'' + C_hat q_r' + G_hat (3.8) - K z_bar (2.22) - L B_hat (3.9) + tau_e_hat
    (3.7), each element of M, C, G an RBF network (3.1)-(3.6), learned pointwise across iterations by (3.10):
        Theta_M^k = Theta_M^{k-1} - S_M^-1 xi_M(q) z_bar q_r''^T,   Theta_C^k = ... - S_C^-1 xi_C(q, q') z_bar q_r'^T,
        Theta_G^k = Theta_G^{k-1} - S_G^-1 xi_G(q) z_bar,            B_hat^k = B_hat^{k-1} + S_B^-1 L^T z_bar,
    with L = [sgn(z_bar), sgn(z_bar) ||q_r''||, sgn(z_bar) ||q_r'||] estimating B = [b_f + b_G, b_M, b_C].
    Choices: (3.10) prints z_bar q_r'^T in the M update too; the proof (3.15)-(3.24) needs q_r'', which we use.
    L prints ||q_r'|| twice; b_M multiplies ||q_r''|| in (3.24), which we use.
    Defaults §3.3: p = 10 nodes per element, centres 0.1, variances 1, K = I, S_M = 0.33, S_C = 0.25,
    S_G = 0.33, S_B = 0.67, M_d = 0.1 I, C_d = 8 I, G_d = 8 I."""
    name = "nn_learning"

    def __init__(self, rm, ref, m_d=0.1, c_d=8.0, g_d=8.0, k_fb=1.0, nodes=10, center=0.1, variance=1.0,
                 s_m=0.33, s_c=0.25, s_g=0.33, s_b=0.67, m_min=None, mu=0.5):
        super().__init__(rm, ref, m_d, c_d, g_d, k_fb, m_min, mu)
        n = rm.nv
        self.xi_m = _Gaussians(nodes, n, center, variance)
        self.xi_c = _Gaussians(nodes, 2 * n, center, variance)
        self.xi_g = self.xi_m
        self.s_m, self.s_c, self.s_g, self.s_b = (1.0 / s for s in (s_m, s_c, s_g, s_b))
        self.nodes = nodes

    def _allocate(self, n_steps):
        n, p = self.rm.nv, self.nodes
        tables = self.data.tables
        if not tables or len(tables["M"]) < n_steps:
            self.data.tables = {"M": np.zeros((n_steps, n, n, p)), "C": np.zeros((n_steps, n, n, p)),
                                "G": np.zeros((n_steps, n, p)), "B": np.zeros((n_steps, 3))}

    def step(self, obs):
        z, v_r, a_r = self.data.err.update(self.ref, obs.i, obs.q, obs.v, obs.f, self.dt)
        xm = self.xi_m(obs.q)
        xc = self.xi_c(np.concatenate([obs.q, obs.v]))
        tm, tc, tg, tb = (self.data.tables[key][obs.i] for key in ("M", "C", "G", "B"))
        n_a, n_v = norm(a_r), norm(v_r)
        sg = self.sgn(z, float(np.abs(tb) @ [1.0, n_a, n_v]))
        L = np.column_stack([sg, sg * n_a, sg * n_v])
        m_hat, c_hat, g_hat = tm @ xm, tc @ xc, tg @ xm
        tau = m_hat @ a_r + c_hat @ v_r + g_hat - self.k_fb * z - L @ tb + obs.f
        # the update's loop gain: dtau = -(s_M |xi_M|^2 |q_r''|^2 + s_C |xi_C|^2 |q_r'|^2 + s_G |xi_G|^2 + s_B |L|^2) z_bar
        xm2, xc2 = float(xm @ xm), float(xc @ xc)
        r = self.rate_scale(self.s_m * xm2 * float(a_r @ a_r) + self.s_c * xc2 * float(v_r @ v_r)
                            + self.s_g * xm2 + self.s_b * spectral_norm_sq(L))
        s_m, s_c, s_g, s_b = (r * x for x in (self.s_m, self.s_c, self.s_g, self.s_b))

        def update(zn, tm=tm, tc=tc, tg=tg, tb=tb, a_r=a_r, v_r=v_r, xm=xm, xc=xc, L=L):
            tm -= s_m * np.multiply.outer(np.outer(zn, a_r), xm)   # z_bar_i q_r''_j xi_l
            tc -= s_c * np.multiply.outer(np.outer(zn, v_r), xc)
            tg -= s_g * np.outer(zn, xm)
            tb += s_b * (L.T @ zn)
        self.learn_next(z, update)
        self.log = {"z_bar": z, "norm_M": norm(tm), "norm_C": norm(tc),
                    "norm_G": norm(tg), "norm_B": norm(tb)}
        return tau
