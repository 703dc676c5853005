"""Task-space laws for an n-joint arm: the human-robot collaboration studies of ch. 5 and ch. 6.

- `PositionBasedArm`: Fig. 6.1. A one-dimensional outer law per task axis (any law of control.laws, e.g.
  zero-force regulation (6.4)-(6.24)) turns the measured force into x_d; the inner loop tracks
  q_d = integral of J^-1 x_d' (§6.3) with the adaptive computed-torque law of Slotine and Li ([28] of the
  thesis, which §6.4 adopts): tau = Y(q, q', q_r', q_r'') theta_hat - K_D s, s = q' - q_r',
  q_r' = q_d' - Lambda (q - q_d), theta_hat' = -Gamma Y^T s.
- `AdaptiveImpedanceArm`: the adaptive impedance control (5.10)-(5.14) in the Cartesian space with the rest
  position x_0 from the RBF intention estimate (5.3)-(5.9), or fixed (the zero-stiffness baseline).

Sign convention as control.learning: f is the force the robot exerts on the human, e = x - x_0, and the
robot dynamics (2.6) read M_R x'' + C_R x' + G_R = u - f; the thesis's (5.12)-(5.13) carry the opposite sign
of e and f, which we convert here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from control import model as cm
from control.interface import Observation
from control.laws import RBFIntention
from control.learning import split_impedance
from control.signals import norm, spectral_norm


class DerivativeFilter:
    """x, x', x'' of a sampled signal u through the critically damped second-order filter x'' = w^2 (u - x) - 2 w x'
    (bandwidth w, rad/s), discretised with semi-implicit Euler: a_k = w^2 (u_k - x_(k-1)) - 2 w x'_(k-1),
    x'_k = x'_(k-1) + dt a_k, x_k = x_(k-1) + dt x'_k; used where a law needs derivatives of a computed trajectory.
    The update is linear: [x_k; x'_k; x''_k] = F [x_(k-1); x'_(k-1); u_k] with F = `transition(dt)`."""

    def __init__(self, w: float = 60.0):
        self.w = w
        self.z = None   # [x; x'; u] (3 x n): the state and the last input, from the first sample on (at rest there)
        self._F = None

    def transition(self, dt: float) -> np.ndarray:
        """F of [x_k; x'_k; x''_k] = F [x_(k-1); x'_(k-1); u_k]."""
        w2, c = self.w * self.w, 1.0 - 2.0 * self.w * dt
        return np.array([[1.0 - dt * dt * w2, dt * c, dt * dt * w2],
                         [-dt * w2, c, dt * w2],
                         [-w2, -2.0 * self.w, w2]])

    def step(self, u: np.ndarray, dt: float):
        """x, x', x'' after one sample of u: new arrays every step (the filter never writes into what it returned)."""
        if self.z is None:
            u = np.asarray(u, float)
            self.z = np.zeros((3,) + u.shape)
            self.z[0] = u
            self._F = (dt, self.transition(dt))
        if self._F[0] != dt:
            self._F = (dt, self.transition(dt))
        z = self.z
        z[2] = u
        y = self._F[1] @ z
        z[:2] = y[:2]
        return y[0], y[1], y[2]


@dataclass
class PositionBasedData:
    """What the position-based arm changes while it runs: the inner loop's estimates theta_hat, q_d, the held
    coordinates of the axes without an outer law (the outer laws keep their own data), and the workspace of the
    inner loop's linear part (`PositionBasedArm.reference_map`): z = [q_d filter's x, x'; q_d; q; q']."""
    theta: np.ndarray
    q_d: np.ndarray | None = None
    x_hold: np.ndarray | None = None
    qf: DerivativeFilter = field(default_factory=DerivativeFilter)   # q_d's filter: its bandwidth and transition
    Y: np.ndarray | None = None   # the regressor's workspace, rewritten every sample
    z: np.ndarray | None = None
    reference_map: np.ndarray | None = None


class PositionBasedArm:
    """Fig. 6.1 on an arm: outer 1-D laws per task axis -> x_d -> q_d -> adaptive inner loop (6.28)-(6.30).

    outer: {task axis index: law}; axes without a law hold their initial coordinate. Inner-loop defaults
    (the thesis gives none): Lambda = 30 1/s, K_D = 5 N m s/rad, Gamma = 1, theta_hat(0) = 0."""

    def __init__(self, rm: cm.RobotModel, outer: dict, lam: float = 30.0, k_d: float = 5.0, gamma: float = 1.0,
                 name: str | None = None):
        self.rm, self.d = rm, rm.data()
        self.outer = outer
        self.lam, self.k_d, self.gamma = lam, k_d, gamma
        self.name = name or "position_based_" + "_".join(getattr(law, "name", "law") for law in outer.values())
        self.data = PositionBasedData(np.zeros(rm.n_params))
        self.desired_regressor = False  # Y on q_d, q_d', q_d'' (Sadegh and Horowitz's desired compensation)
        self.leakage = 0.0     # 1/s: sigma-modification theta' = -Gamma Y^T s - leakage theta (0: none)
        self.log = {}

    @property
    def velocity_gain(self) -> float:
        return self.k_d

    def start_trial(self, k, n_steps, dt):
        self.dt = dt
        self.data = PositionBasedData(np.zeros(self.rm.n_params))
        for law in self.outer.values():
            law.reset()

    def end_trial(self):
        pass

    def reference_map(self, F: np.ndarray) -> np.ndarray:
        """The inner loop's linear part as one matrix R: [q_d, q_d', q_d'', e, q_r', q_r'', K_D s, Gamma dt s] =
        R [x, x' of q_d's filter; q_d from the inverse kinematics; q; q'], from the filter's transition F
        (DerivativeFilter) and e = q - q_d, q_r' = q_d' - Lambda e, q_r'' = q_d'' - Lambda (q' - q_d'),
        s = q' - q_r' (6.28)-(6.30); one product per sample in place of a dozen on n-vectors."""
        lam = self.lam
        q_d, dq_d, ddq_d = F
        rows = [np.r_[q_d, 0.0, 0.0], np.r_[dq_d, 0.0, 0.0], np.r_[ddq_d, 0.0, 0.0],
                np.r_[-q_d, 1.0, 0.0],                          # e
                np.r_[dq_d + lam * q_d, -lam, 0.0],             # q_r'
                np.r_[ddq_d + lam * dq_d, 0.0, -lam]]           # q_r''
        s = np.r_[-dq_d - lam * q_d, lam, 1.0]
        return np.array(rows + [self.k_d * s, (self.gamma * self.dt) * s])

    def step(self, obs):
        st = self.data
        if st.x_hold is None:
            st.x_hold = np.array(obs.x, float)
            st.q_d = obs.q.copy()
            st.Y = np.empty((self.rm.nv, self.rm.n_params))
            st.z = np.zeros((5, self.rm.nv))
            st.z[0] = st.q_d   # the filter at rest at q(0)
            st.reference_map = self.reference_map(st.qf.transition(self.dt))
        x_d = st.x_hold.copy()
        first = None
        for axis, law in self.outer.items():
            out = law.step(Observation(t=obs.t, x=float(obs.x[axis]), x_dot=float(obs.x_dot[axis]),
                                       f=float(obs.f[axis])), self.dt)
            x_d[axis] = out.x_d
            if first is None:
                first = out
        # q_d: one Gauss-Newton step of the inverse kinematics per sample (the integral of J^-1 x_d' of §6.3)
        st.q_d = cm.ik_step(self.rm, self.d, st.q_d, x_d)
        z = st.z
        z[2], z[3], z[4] = st.q_d, obs.q, obs.v
        q_d, dq_d, ddq_d, e, v_r, a_r, k_d_s, gamma_dt_s = st.reference_map @ z
        z[0], z[1] = q_d, dq_d
        if self.desired_regressor:
            # the measured q' enters Y through q_r'' = q_d'' - Lambda (q' - q_d') and s alike: their noise is
            # correlated, Y^T s has a bias ~ Lambda |n|^2 and theta drifts; on the desired trajectory it has none
            Y = cm.slotine_li_regressor(self.rm, self.d, q_d, dq_d, dq_d, ddq_d, out=st.Y)
        else:
            Y = cm.slotine_li_regressor(self.rm, self.d, obs.q, obs.v, v_r, a_r, out=st.Y)
        tau = Y @ st.theta - k_d_s
        if self.leakage:
            st.theta -= Y.T @ gamma_dt_s + (self.leakage * self.dt) * st.theta
        else:
            st.theta -= Y.T @ gamma_dt_s
        theta = st.theta
        self.log = {"x_d": x_d, "e_1": x_d - obs.x, "q_err": e, "theta_norm": math.sqrt(theta @ theta),
                    **(first.params if first is not None else {})}
        return tau


@dataclass
class AdaptiveImpedanceData:
    """What the adaptive impedance law changes while it runs: k_hat of (5.14), f_l of (5.12), the start pose, the
    intention estimators, the rest position's derivative filter and the last Jacobian."""
    k_hat: np.ndarray = field(default_factory=lambda: np.zeros(3))
    f_l: np.ndarray | None = None
    x_start: np.ndarray | None = None
    est: list | None = None
    x0f: DerivativeFilter = field(default_factory=DerivativeFilter)
    J_prev: np.ndarray | None = None


class AdaptiveImpedanceArm:
    """Adaptive impedance control (5.13)-(5.14) with the rest position x_0 = x_h_hat of the RBF estimator
    (5.3)-(5.9) per task axis ("intention"), or x_0 = x(0) fixed ("zero stiffness", the baseline of §5.4).

    z = x' - x_r', x_r' = x_0' - Lambda e - f_l, f_l' + Gamma f_l = K_f f (5.11)-(5.12) with e = x - x_0;
    u = -K_x z - sum_j k_j phi_j^2 z / (phi_j ||z|| + sigma_j) + f (5.13), tau = J^T u (Remark 28);
    k_j' = -a_j k_j + b_j phi_j^2 ||z||^2 / (phi_j ||z|| + sigma_j) (5.14) with
    phi_1 = ||J^-T|| ||J^-1|| (||x_r''|| + ||J^-1|| ||J'|| ||x_r'||), phi_2 = ||J^-T|| ||J^-1|| ||q'|| ||x_r'||,
    phi_3 = ||J^-T||. Defaults §5.4: M_x = 0.1 I, C_x = 10 I, G_x = 0, K_x = I, a_j = sigma_j = 1/(t + 10)^2,
    b_j = 2, k(0) = 0; alpha = 0.06, p = 10, mu_i = 0, eta_i = 20."""

    def __init__(self, rm: cm.RobotModel, intention: bool, m_x=0.1, c_x=10.0, g_x=0.0, k_x=1.0, b=2.0,
                 alpha=0.06, nodes=10, rbf_center=0.0, rbf_width=20.0):
        self.rm, self.d = rm, rm.data()
        self.intention = intention
        self.name = "intention_impedance" if intention else "zero_stiffness"
        self.lam, self.gam = split_impedance(m_x, c_x, g_x)
        self.k_f = 1.0 / m_x
        self.k_x, self.b = k_x, b
        self.alpha, self.nodes, self.rbf_center, self.rbf_width = alpha, nodes, rbf_center, rbf_width
        self.sigma_min = 0.0   # floor of sigma_j (0: the thesis's 1/(t + 10)^2, which makes the term a sgn(z) in time)
        self.rbf_spans = None  # (f, x, x') half-ranges: a 27-node grid over them instead of the one-centre network
        self.log = {}

    def start_trial(self, k, n_steps, dt):
        self.dt = dt
        self.data = AdaptiveImpedanceData()

    def end_trial(self):
        pass

    def step(self, obs):
        st = self.data
        x, xd, f = np.asarray(obs.x, float), np.asarray(obs.x_dot, float), np.asarray(obs.f, float)
        n = len(x)
        if st.x_start is None:
            st.x_start = x.copy()
            st.f_l = np.zeros(n)
            st.est = [RBFIntention(self.alpha, x[a], self.nodes, self.rbf_center, self.rbf_width,
                                   spans=None if self.rbf_spans is None else self.rbf_spans[a]) for a in range(n)]
        if self.intention:
            r = [np.array([f[a], x[a], xd[a]]) for a in range(n)]
            x_h = np.array([st.est[a].value(obs.t, r[a]) for a in range(n)])
            for a in range(n):
                st.est[a].update(obs.t, r[a], f[a], self.alpha, self.dt)
        else:
            x_h = st.x_start
        x0, dx0, ddx0 = st.x0f.step(x_h, self.dt)
        e, de = x - x0, xd - dx0
        dfl = self.k_f * f - self.gam * st.f_l
        v_r = dx0 - self.lam * e - st.f_l
        a_r = ddx0 - self.lam * de - dfl
        z = xd - v_r
        J = cm.jacobian(self.rm, self.d, obs.q)
        J_dot = np.zeros_like(J) if st.J_prev is None else (J - st.J_prev) / self.dt
        st.J_prev = J
        Ji = np.linalg.inv(J)
        nJi = spectral_norm(Ji)
        nJit = nJi   # ||J^-T|| = ||J^-1||
        n_v_r = norm(v_r)
        phi = np.array([nJit * nJi * (norm(a_r) + nJi * spectral_norm(J_dot) * n_v_r),
                        nJit * nJi * norm(obs.v) * n_v_r, nJit])
        a_j = 1.0 / (obs.t + 10.0) ** 2
        sigma = max(a_j, self.sigma_min)
        nz = norm(z)
        robust = sum(st.k_hat[j] * phi[j] ** 2 / (phi[j] * nz + sigma) for j in range(3)) * z
        u = -self.k_x * z - robust + f
        st.k_hat += self.dt * (-a_j * st.k_hat + self.b * phi ** 2 * nz ** 2 / (phi * nz + sigma))
        st.f_l = st.f_l + self.dt * dfl
        self.log = {"x_0": x0.copy(), "z": z.copy(), "k_hat": st.k_hat.copy()}
        return J.T @ u

    @property
    def velocity_gain(self) -> float:
        return 0.0
