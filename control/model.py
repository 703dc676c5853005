"""The controller's robot model, built with Pinocchio from the plant's MJCF file (the same file MuJoCo simulates).

As in Pinocchio itself, a constant `pin.Model` is kept apart from a mutable `pin.Data` workspace, and the
quantities the thesis's laws need are plain functions over (model, data): M(q), C(q, q')v, G(q), the
end-effector Jacobian, and the Slotine-Li regressor Y(q, q', q_r', q_r'') of Property 3, (2.5)/(2.19).

For a planar two-link arm (two z-axis revolute joints, the thesis's 2-DOF arms) the end-effector kinematics, the
inverse kinematics' Newton step and the regressor, which the laws evaluate every sample, come in closed form (`Planar2`:
the regressor 2.6 x, the kinematics 1.3 x faster than Pinocchio's passes); tests/unit/plants/test_models.py holds them
to Pinocchio's to rounding.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from plants import mjcf_path


@dataclass(frozen=True)
class RobotModel:
    """Constant part: the Pinocchio model, the end-effector frame and the rows of the task space."""
    pin_model: pin.Model
    ee_frame: int
    task_rows: tuple[int, ...]   # rows of the LOCAL_WORLD_ALIGNED 6xN Jacobian that span the task space
    name: str
    task_index: object = field(init=False, repr=False, compare=False)   # task_rows as an index: a slice where they are contiguous
    planar: "Planar2 | None" = field(init=False, repr=False, compare=False)   # closed forms: a planar 2-link arm

    def __post_init__(self):
        r = self.task_rows
        contiguous = list(r) == list(range(r[0], r[0] + len(r)))
        object.__setattr__(self, "task_index", slice(r[0], r[0] + len(r)) if contiguous else np.array(r))
        object.__setattr__(self, "planar", Planar2.of(self.pin_model, self.ee_frame) if self.task_rows == (0, 1)
                           else None)

    @property
    def nv(self) -> int:
        return self.pin_model.nv

    def data(self) -> pin.Data:
        return self.pin_model.createData()

    @property
    def n_params(self) -> int:
        """Length of the regressor's parameter vector: 10 inertial parameters per body plus armature per joint."""
        return 10 * (self.pin_model.njoints - 1) + self.nv


def _z_angle(R: np.ndarray) -> float | None:
    """The angle of a rotation about z, or None if R is not one."""
    a = math.atan2(R[1, 0], R[0, 0])
    c, s = math.cos(a), math.sin(a)
    return a if np.allclose(R, [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], atol=1e-12) else None


@dataclass(frozen=True)
class Planar2:
    """The constant geometry of a planar two-link arm, for its kinematics and regressor in closed form.

    Joint 1 sits at o_1 = t_1 turned alpha_1 about z, joint 2 at a (in link 1's frame) turned alpha_2, the end
    effector at b (in link 2's frame) turned beta; the link angles are theta_1 = alpha_1 + q_1 and
    theta_2 = theta_1 + alpha_2 + q_2, and g is gravity's x-y part. With h_i = m_i c_i and I_i about joint i,
    M_11 = I_1 + I_2 + m_2 |a|^2 + 2 gam, M_12 = I_2 + gam, M_22 = I_2 with gam = a . R(alpha_2 + q_2) h_2;
    C in the Christoffel form: C_11 = gam' q_2', C_12 = gam' (q_1' + q_2'), C_21 = -gam' q_1', C_22 = 0 (so
    M' - 2C is skew); G = dU/dq with U = -sum_i (m_i g . o_i + g . R(theta_i) h_i). Y theta = M q_r'' + C q_r' + G is
    linear in (m_i, h_i, I_i), the columns of Pinocchio's parameters [m, m c, I] that a z rotation moves."""
    t1: tuple[float, float]
    alpha1: float
    a: tuple[float, float]
    alpha2: float
    b: tuple[float, float]
    beta: float
    g: tuple[float, float]

    @staticmethod
    def of(m: pin.Model, ee_frame: int) -> "Planar2 | None":
        """The closed form's constants if `m` is two z revolute joints in series with the end effector on the second
        and every placement a z rotation with a translation in the x-y plane, else None."""
        if m.njoints != 3 or m.nq != 2 or any(m.joints[j].shortname() != "JointModelRZ" for j in (1, 2)):
            return None
        if m.parents[2] != 1 or m.frames[ee_frame].parentJoint != 2:
            return None
        places = (m.jointPlacements[1], m.jointPlacements[2], m.frames[ee_frame].placement)
        angles = [_z_angle(np.asarray(p.rotation)) for p in places]
        if any(a is None for a in angles) or any(abs(p.translation[2]) > 1e-12 for p in places[1:]):
            return None
        (t1, a, b), (alpha1, alpha2, beta) = ((tuple(map(float, p.translation[:2])) for p in places), angles)
        return Planar2(t1, alpha1, a, alpha2, b, beta, tuple(map(float, m.gravity.linear[:2])))

    def _points(self, q1: float, q2: float) -> tuple[float, float, float, float, float]:
        """The end effector (x, y), joint 2's origin (o2x, o2y) and theta_2."""
        th1 = self.alpha1 + q1
        th2 = th1 + self.alpha2 + q2
        c1, s1, c2, s2 = math.cos(th1), math.sin(th1), math.cos(th2), math.sin(th2)
        (ax, ay), (bx, by), (tx, ty) = self.a, self.b, self.t1
        o2x = tx + c1 * ax - s1 * ay
        o2y = ty + s1 * ax + c1 * ay
        return o2x + c2 * bx - s2 * by, o2y + s2 * bx + c2 * by, o2x, o2y, th2

    def point_jacobian(self, q) -> tuple[np.ndarray, np.ndarray, float]:
        """phi(q) (x, y), J(q) (x-y rows) and theta_2, the second link's angle (what the orientation needs)."""
        x, y, o2x, o2y, th2 = self._points(*(q.tolist() if isinstance(q, np.ndarray) else map(float, q)))
        tx, ty = self.t1
        return np.array([x, y]), np.array([[ty - y, o2y - y], [x - tx, x - o2x]]), th2

    def ik_step(self, q: np.ndarray, x_target: np.ndarray) -> np.ndarray:
        """q + J(q)^-1 (x_target - phi(q)): the values `ik_step` gives, on floats."""
        q1, q2 = q.tolist()
        x, y, o2x, o2y, _ = self._points(q1, q2)
        (tx, ty), (xt, yt) = self.t1, x_target.tolist()
        d1, d2 = _solve2(ty - y, o2y - y, x - tx, x - o2x, xt - x, yt - y)
        return np.array([q1 + d1, q2 + d2])

    def kinematics(self, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """phi(q) (x, y), the end-effector frame's orientation and J(q) (x-y rows): the values `ee_kinematics` gives."""
        p, J, th2 = self.point_jacobian(q)
        ce, se = math.cos(th2 + self.beta), math.sin(th2 + self.beta)
        return p, np.array([[ce, -se, 0.0], [se, ce, 0.0], [0.0, 0.0, 1.0]]), J

    def regressor(self, q, v, v_r, a_r, out: np.ndarray) -> np.ndarray:
        """Y(q, q', q_r', q_r'') of (2.19) into `out` (2 x 22: Pinocchio's 10 parameters per body, the armature)."""
        q1, q2 = q.tolist()
        v1, _v2 = v.tolist()
        v2 = v1 + _v2
        r1, r2 = v_r.tolist()
        d1, d2 = a_r.tolist()
        th1 = self.alpha1 + q1
        phi = self.alpha2 + q2
        c1, s1, cp, sp = math.cos(th1), math.sin(th1), math.cos(phi), math.sin(phi)
        c2, s2 = c1 * cp - s1 * sp, s1 * cp + c1 * sp   # theta_2 = theta_1 + phi
        (ax, ay), (gx, gy) = self.a, self.g
        # gam = gam_x h_2x + gam_y h_2y, and gam' = gam_y h_2x - gam_x h_2y
        gam_x, gam_y = ax * cp + ay * sp, ay * cp - ax * sp
        m_row1 = 2.0 * d1 + d2                                 # what gam multiplies in row 1 of M q_r''
        c_row1 = _v2 * r1 + v2 * r2                           # what gam' multiplies in row 1 of C q_r'
        c_row2 = -v1 * r1
        gr2x, gr2y = gx * s2 - gy * c2, gx * c2 + gy * s2     # the gravity columns of h_2 (both rows)
        out.fill(0.0)
        out[0, 1] = gx * s1 - gy * c1                         # h_1
        out[0, 2] = gx * c1 + gy * s1
        out[0, 9] = d1                                        # I_1
        out[0, 10] = (ax * ax + ay * ay) * d1 - (gy * (c1 * ax - s1 * ay) - gx * (s1 * ax + c1 * ay))   # m_2
        out[0, 11] = m_row1 * gam_x + c_row1 * gam_y + gr2x   # h_2
        out[0, 12] = m_row1 * gam_y - c_row1 * gam_x + gr2y
        out[0, 19] = out[1, 19] = d1 + d2                     # I_2
        out[1, 11] = d1 * gam_x + c_row2 * gam_y + gr2x
        out[1, 12] = d1 * gam_y - c_row2 * gam_x + gr2y
        out[0, 20] = d1                                       # the armature: diag(q_r'')
        out[1, 21] = d2
        return out


EE_SITE = {"wrist": "ft_sensor"}


def load(name: str, path: Path | None = None, gravity=(0.0, 0.0, -9.81)) -> RobotModel:
    """The Pinocchio model of a plant from its MJCF; Pinocchio ignores <option gravity> (docs/reference/control.md §2.1), so
    gravity is set here. Planar plants use the x-y rows of the Jacobian, the others all six."""
    m = pin.buildModelFromMJCF(str(path or mjcf_path(name)))
    m.gravity = pin.Motion(np.array(gravity, float), np.zeros(3))
    site = EE_SITE.get(name, "ee")
    ee = m.getFrameId(site)
    if ee >= m.nframes:
        raise ValueError(f"{name}: the MJCF has no site {site!r} for the end-effector frame")
    rows = (0, 1) if name.startswith("planar2") else (5,) if name == "wrist" else tuple(range(6))
    return RobotModel(m, ee, rows, name)


def with_armature(rm: RobotModel, armature) -> RobotModel:
    """The same plant with rotor inertia G^2 J_m added on every joint (the drives of the rig's arms)."""
    m = rm.pin_model.copy()
    m.armature = np.asarray(m.armature, float) + np.broadcast_to(np.asarray(armature, float), (m.nv,))
    return RobotModel(m, rm.ee_frame, rm.task_rows, rm.name)


def mass_matrix(rm: RobotModel, d: pin.Data, q) -> np.ndarray:
    """M(q) of (2.4), rotor armature included; crba fills the upper triangle only."""
    M = pin.crba(rm.pin_model, d, np.asarray(q, float))
    return np.triu(M) + np.triu(M, 1).T


def bias(rm: RobotModel, d: pin.Data, q, v) -> np.ndarray:
    """C(q, q')q' + G(q)."""
    return pin.nonLinearEffects(rm.pin_model, d, np.asarray(q, float), np.asarray(v, float))


def coriolis(rm: RobotModel, d: pin.Data, q, v) -> np.ndarray:
    """C(q, q') in the Christoffel form (so M' - 2C is skew-symmetric, Property 2)."""
    return pin.computeCoriolisMatrix(rm.pin_model, d, np.asarray(q, float), np.asarray(v, float)).copy()


def gravity(rm: RobotModel, d: pin.Data, q) -> np.ndarray:
    """G(q)."""
    return pin.computeGeneralizedGravity(rm.pin_model, d, np.asarray(q, float)).copy()


def jacobian(rm: RobotModel, d: pin.Data, q) -> np.ndarray:
    """J(q) of (2.2): end-effector Jacobian in the world-aligned frame, task rows only."""
    if rm.planar is not None:
        return rm.planar.point_jacobian(q)[1]
    return jacobian_full(rm, d, q)[rm.task_index]


def jacobian_full(rm: RobotModel, d: pin.Data, q) -> np.ndarray:
    J = pin.computeFrameJacobian(rm.pin_model, d, np.asarray(q, float), rm.ee_frame, pin.LOCAL_WORLD_ALIGNED)
    return np.array(J).reshape(6, rm.nv)  # a 1-DOF model comes back as a vector


def ee_kinematics(rm: RobotModel, d: pin.Data, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """phi(q) of (2.1), the end-effector frame's orientation and J(q) of (2.2) from one kinematics pass:
    computeFrameJacobian also places the frame (the values `ee_pose` and `jacobian` give, in one pass instead of two)."""
    if rm.planar is not None:
        return rm.planar.kinematics(q)
    J = pin.computeFrameJacobian(rm.pin_model, d, np.asarray(q, float), rm.ee_frame, pin.LOCAL_WORLD_ALIGNED)
    pose = d.oMf[rm.ee_frame]
    p = pose.translation
    return ((p[rm.task_index].copy() if max(rm.task_rows) < 3 else p.copy()), pose.rotation.copy(),
            np.array(J).reshape(6, rm.nv)[rm.task_index])


def ik_step(rm: RobotModel, d: pin.Data, q, x_target) -> np.ndarray:
    """One Newton step of the inverse kinematics toward x_target: q + J(q)^-1 (x_target - phi(q)) (a square task
    Jacobian; np.linalg.LinAlgError where J is singular)."""
    if rm.planar is not None:
        return rm.planar.ik_step(np.asarray(q, float), np.asarray(x_target, float))
    p, _, J = ee_kinematics(rm, d, q)
    return np.asarray(q, float) + solve(J, np.asarray(x_target, float) - p)


def _solve2(a: float, b: float, c: float, d: float, u: float, w: float) -> tuple[float, float]:
    """x with [[a, b], [c, d]] x = [u, w] by Cramer's rule."""
    det = a * d - b * c
    if det == 0.0 or not math.isfinite(det):
        raise np.linalg.LinAlgError("Singular matrix")
    return (d * u - b * w) / det, (a * w - c * u) / det


def solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b; a 2x2 system in closed form (np.linalg.solve costs ~5.8 us on it, this ~1.2 us, and the 2-DOF
    arm pays it every sample; agrees with np.linalg.solve to rounding), any other through np.linalg.solve."""
    if A.shape == (2, 2):
        return np.array(_solve2(*A.ravel().tolist(), *b.tolist()))
    return np.linalg.solve(A, b)


def ee_pose(rm: RobotModel, d: pin.Data, q) -> tuple[np.ndarray, np.ndarray]:
    """phi(q) of (2.1) (task rows of the translation for planar plants) and the orientation of the end-effector
    frame (the handle's F/T sensor frame) in the world, from one forward-kinematics pass."""
    if rm.planar is not None:
        return rm.planar.kinematics(q)[:2]
    pin.framesForwardKinematics(rm.pin_model, d, np.asarray(q, float))
    pose = d.oMf[rm.ee_frame]
    p = pose.translation
    return (p[rm.task_index].copy() if max(rm.task_rows) < 3 else p.copy()), pose.rotation.copy()


def ee_position(rm: RobotModel, d: pin.Data, q) -> np.ndarray:
    """phi(q) of (2.1): the end-effector position (task rows of the translation for planar plants)."""
    return ee_pose(rm, d, q)[0]


def jacobian_dot_times_v(rm: RobotModel, d: pin.Data, q, v) -> np.ndarray:
    """J'(q, q') q' (task rows), for x'' = J q'' + J' q' of (2.3)."""
    q, v = np.asarray(q, float), np.asarray(v, float)
    pin.forwardKinematics(rm.pin_model, d, q, v, np.zeros_like(v))
    a = pin.getFrameClassicalAcceleration(rm.pin_model, d, rm.ee_frame, pin.LOCAL_WORLD_ALIGNED)
    return np.concatenate([a.linear, a.angular])[rm.task_index]


def true_parameters(rm: RobotModel) -> np.ndarray:
    """theta of (2.5): per body [m, m c, I about the joint origin] (Pinocchio's order) and then the armature."""
    m = rm.pin_model
    inertial = [m.inertias[j].toDynamicParameters() for j in range(1, m.njoints)]
    return np.concatenate(inertial + [np.asarray(m.armature, float)])


def slotine_li_regressor(rm: RobotModel, d: pin.Data, q, v, v_r, a_r, out: np.ndarray | None = None) -> np.ndarray:
    """Y with Y theta = M(q) q_r'' + C(q, q') q_r' + G(q) (Property 3 in the form (2.19) uses).

    Pinocchio's regressor gives Y(q, v, a) theta = M a + C(q, v) v + G. The Christoffel C satisfies
    C(q, v) w = C(q, w) v, so C(q, q') q_r' = [h(q, q'+q_r') - h(q, q'-q_r')] / 4 with h(q, v) = C(q, v) v;
    hence Y = Y(q, 0, q_r'') + [Y(q, q'+q_r', 0) - Y(q, q'-q_r', 0)] / 4 (gravity cancels in the difference).
    The last nv columns carry the armature: diag(q_r''). `out` (nv x n_params), if given, receives Y (a law that
    calls this every sample keeps one).
    """
    if out is None:
        out = np.empty((rm.nv, rm.n_params))
    q, v, v_r, a_r = np.asarray(q, float), np.asarray(v, float), np.asarray(v_r, float), np.asarray(a_r, float)
    if rm.planar is not None:
        return rm.planar.regressor(q, v, v_r, a_r, out)
    m = rm.pin_model
    nv = m.nv
    body = out[:, :-nv]
    z = np.zeros(nv)
    body[:] = pin.computeJointTorqueRegressor(m, d, q, z, a_r)
    y_p = pin.computeJointTorqueRegressor(m, d, q, v + v_r, z).copy()
    y_p -= pin.computeJointTorqueRegressor(m, d, q, v - v_r, z)
    y_p /= 4.0
    body += y_p
    arm = out[:, -nv:]
    arm.fill(0.0)
    arm.flat[::nv + 1] = a_r   # diag(q_r''), written in place
    return out
