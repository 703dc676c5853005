"""The controller's robot model, built with Pinocchio from the plant's MJCF file (the same file MuJoCo simulates).

As in Pinocchio itself, a constant `pin.Model` is kept apart from a mutable `pin.Data` workspace, and the
quantities the thesis's laws need are plain functions over (model, data): M(q), C(q, q')v, G(q), the
end-effector Jacobian, and the Slotine-Li regressor Y(q, q', q_r', q_r'') of Property 3, (2.5)/(2.19).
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

    def __post_init__(self):
        r = self.task_rows
        contiguous = list(r) == list(range(r[0], r[0] + len(r)))
        object.__setattr__(self, "task_index", slice(r[0], r[0] + len(r)) if contiguous else np.array(r))

    @property
    def nv(self) -> int:
        return self.pin_model.nv

    def data(self) -> pin.Data:
        return self.pin_model.createData()

    @property
    def n_params(self) -> int:
        """Length of the regressor's parameter vector: 10 inertial parameters per body plus armature per joint."""
        return 10 * (self.pin_model.njoints - 1) + self.nv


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
    return jacobian_full(rm, d, q)[rm.task_index]


def jacobian_full(rm: RobotModel, d: pin.Data, q) -> np.ndarray:
    J = pin.computeFrameJacobian(rm.pin_model, d, np.asarray(q, float), rm.ee_frame, pin.LOCAL_WORLD_ALIGNED)
    return np.array(J).reshape(6, rm.nv)  # a 1-DOF model comes back as a vector


def ee_kinematics(rm: RobotModel, d: pin.Data, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """phi(q) of (2.1), the end-effector frame's orientation and J(q) of (2.2) from one kinematics pass:
    computeFrameJacobian also places the frame (the values `ee_pose` and `jacobian` give, in one pass instead of two)."""
    J = pin.computeFrameJacobian(rm.pin_model, d, np.asarray(q, float), rm.ee_frame, pin.LOCAL_WORLD_ALIGNED)
    pose = d.oMf[rm.ee_frame]
    p = pose.translation
    return ((p[rm.task_index].copy() if max(rm.task_rows) < 3 else p.copy()), pose.rotation.copy(),
            np.array(J).reshape(6, rm.nv)[rm.task_index])


def solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b; a 2x2 system in closed form (np.linalg.solve costs ~5.8 us on it, this ~1.2 us, and the 2-DOF
    arm pays it every sample; agrees with np.linalg.solve to rounding), any other through np.linalg.solve."""
    if A.shape == (2, 2):
        a, b_, c, d = A.ravel().tolist()
        det = a * d - b_ * c
        if det == 0.0 or not math.isfinite(det):
            raise np.linalg.LinAlgError("Singular matrix")
        u, w = b.tolist()
        return np.array([(d * u - b_ * w) / det, (a * w - c * u) / det])
    return np.linalg.solve(A, b)


def ee_pose(rm: RobotModel, d: pin.Data, q) -> tuple[np.ndarray, np.ndarray]:
    """phi(q) of (2.1) (task rows of the translation for planar plants) and the orientation of the end-effector
    frame (the handle's F/T sensor frame) in the world, from one forward-kinematics pass."""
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
    m = rm.pin_model
    nv = m.nv
    q, v, v_r, a_r = np.asarray(q, float), np.asarray(v, float), np.asarray(v_r, float), np.asarray(a_r, float)
    if out is None:
        out = np.empty((nv, rm.n_params))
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
