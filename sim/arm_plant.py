"""MuJoCo plant of a named arm (plants/): joint torques in; state, end-effector pose and the F/T reading out.

Used by the fast path (experiments/fastpath.py) and by the arm world of the rig (sim/arm_world.py).
"""
from __future__ import annotations

import mujoco
import numpy as np

from plants import INITIAL_Q, mjcf_path
from plants.arms import puma_joint_friction
from core.conventions import CONTROL_PERIOD_S
from sim.plant import ft_rows, ft_wrench


class ArmSim:
    """MuJoCo plant of a named arm. Joint torques in; state, end-effector pose and the F/T reading out."""
    COULOMB_WIDTH = 1e-3   # rad/s: tanh(q' / width) in place of sgn(q')

    def __init__(self, name: str, dt: float = CONTROL_PERIOD_S, coulomb: bool = True, path=None):
        """`path`: the plant's MJCF file when not the shipped one (plants.model_path of a varied arm)."""
        self.name = name
        self.model = mujoco.MjModel.from_xml_path(str(path or mjcf_path(name)))
        self.model.opt.timestep = dt
        self.data = mujoco.MjData(self.model)
        self.dt = dt
        self.nv = self.model.nv
        self.q_init = np.array(INITIAL_Q[name], float)
        site = "ft_sensor" if name == "wrist" else "ee"
        self._site = self.model.site(site).id
        self._handle = self.model.site_bodyid[self._site]
        self._jp = np.zeros((3, self.nv))
        self._jr = np.zeros((3, self.nv))
        self._task = (0, 1) if name.startswith("planar2") else None
        self._rows = None if self._task is None else slice(self._task[0], self._task[-1] + 1)   # the task's rows, contiguous
        assert self._task is None or self._task == tuple(range(self._rows.start, self._rows.stop))
        self._ft = ft_rows(self.model)
        # views into mjData's buffers, made once (MuJoCo's accessors build a new array object on every access, and
        # a step reads or writes each of them a few times); the buffers live as long as `data`
        d = self.data
        self._qpos, self._qvel, self._ctrl, self._qfrc = d.qpos, d.qvel, d.ctrl, d.qfrc_applied
        self._xf = d.xfrc_applied[self._handle]
        self._x = d.site_xpos[self._site] if self._rows is None else d.site_xpos[self._site, self._rows]
        self._jp_task = self._jp if self._rows is None else self._jp[self._rows]
        # Corke's asymmetric Coulomb friction (docs/reference/control.md §3.1), smoothed over COULOMB_WIDTH
        self.k_v = np.zeros(self.model.nu)
        self._k_v_on = False   # any K_v at all (the rig's arms have none: ctrl is then the torque itself)
        self._coulomb = None
        if name == "puma560" and coulomb:
            _, _, tc_pos, tc_neg = puma_joint_friction()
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
        return self._qpos.copy()

    @property
    def v(self) -> np.ndarray:
        return self._qvel.copy()

    def set_velocity_gain(self, k_v) -> None:
        """The part -K_v q' of the torque a law commands is integrated implicitly (implicitfast treats the
        actuators' velocity bias implicitly), so stiff velocity feedback that the thesis's continuous-time
        studies use stays stable at 1 kHz; `step` subtracts K_v q' from ctrl, so the torque applied at the
        sample instant is still exactly the law's."""
        self.k_v = np.broadcast_to(np.asarray(k_v, float), (self.model.nu,)).copy()
        self._k_v_on = bool(self.k_v.any())
        self.model.actuator_biasprm[:, 2] = -self.k_v   # `step` adds the friction's slope where the plant has one

    def prepare(self) -> None:
        """Position- and velocity-dependent quantities for the current state (mj_step1; docs/reference/control.md §1.2)."""
        mujoco.mj_step1(self.model, self.data)

    def ee(self) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position and velocity (task rows for the planar arm: x, y)."""
        mujoco.mj_jacSite(self.model, self.data, self._jp, self._jr, self._site)
        return self._x.copy(), self._jp_task @ self._qvel   # the planar arm's task rows (x, y); else all three

    @property
    def planar(self) -> bool:
        return self._task is not None

    def task_jacobian(self) -> np.ndarray:
        """The handle's translational Jacobian in the task rows, as of the last `ee()`."""
        return self._jp[list(self._task)] if self._task is not None else self._jp.copy()

    def sensor_wrench(self) -> np.ndarray:
        """The wrench the handle applies to its F/T sensor in the sensor frame (ATI convention: minus MuJoCo's
        parent-on-child reading), as of the last step."""
        return ft_wrench(self.data, self._ft)

    def step(self, tau: np.ndarray, tau_env: np.ndarray | None = None, f_env: np.ndarray | None = None) -> None:
        """Finish the step begun by `prepare` with motor torques `tau`; the environment acts by the joint torque `tau_env` (what it
        exerts on the robot, i.e. -tau_e of (2.4)) or by the force `f_env` on the handle (task rows), which the
        handle's F/T sensor sees (xfrc_applied; docs/reference/control.md §1.3)."""
        d = self.data
        if self._coulomb is None:
            self._ctrl[:] = tau + self.k_v * self._qvel if self._k_v_on else tau
        else:
            # the smoothed Coulomb friction's slope (up to 2.7e4 N m s/rad on joint 1) integrated implicitly with the
            # law's K_v: explicitly, dt slope / M ~ 6 and the plant itself chattered near q' = 0 (torque TV in the
            # ch. 4 contact 2.4e3 N m on joint 2, 12 vs 1.1 N m of force ripple on joint 1 without friction)
            pos, neg = self._coulomb
            s = np.tanh(self._qvel / self.COULOMB_WIDTH)
            tc = np.where(s > 0, pos, neg)
            friction = tc * s
            k_v = self.k_v + tc * (1.0 - s * s) / self.COULOMB_WIDTH
            self.model.actuator_biasprm[:, 2] = -k_v
            self._ctrl[:] = tau + k_v * self._qvel - friction
        self._qfrc[:] = 0.0 if tau_env is None else tau_env
        xf = self._xf
        xf[:] = 0.0
        if f_env is not None:
            if self._rows is not None:
                xf[self._rows] = f_env
            else:
                xf[:3] = f_env[:3]
        dv = self._qvel.copy()
        mujoco.mj_step2(self.model, d)
        # the acceleration the step realised (qacc is the explicit one, before the implicit velocity terms)
        np.subtract(self._qvel, dv, out=dv)
        dv /= self.dt
        self.qacc = dv
