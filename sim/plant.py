"""MuJoCo model of the Nancy wrist: constant model (`mjModel`) apart from mutable state (`mjData`).

Kinematic chain: forearm (fixed) -> wrist hinge about +z (armature G^2 J_m, viscous and Coulomb friction)
-> flange -> F/T sensor site -> plate -> hand (the limb's mass, M_h of (5.1)). The limb's spring-damper
(5.2) acts on the hand through `xfrc_applied`, so the simulated sensor measures it (MuJoCo applies
forces injected into qfrc_applied outside the sensor's view: docs/reference/control.md §1.3).
"""
from __future__ import annotations

import logging
import math

import mujoco
import numpy as np

from plants.params import WristParams
from plants.wrist import wrist_mjcf

# MuJoCo's own warnings go to the `mujoco` logger (stderr unless logging is configured) instead of its default
# handler, which prints them and appends them to MUJOCO_LOG.TXT in whatever directory a run was started from; the
# project's checks (`InstabilityWatch`) say what they mean for the run
mujoco.set_mju_user_warning(lambda text: logging.getLogger("mujoco").warning("MuJoCo: %s", text))

UNSTABLE = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQPOS,
            mujoco.mjtWarning.mjWARN_BADCTRL)
_UNSTABLE_SLICE = slice(min(map(int, UNSTABLE)), max(map(int, UNSTABLE)) + 1)   # the four are adjacent
assert sorted(int(w) for w in UNSTABLE) == list(range(_UNSTABLE_SLICE.start, _UNSTABLE_SLICE.stop))
_UNSTABLE_WHAT = {mujoco.mjtWarning.mjWARN_BADQACC: "acceleration", mujoco.mjtWarning.mjWARN_BADQVEL: "velocity",
                  mujoco.mjtWarning.mjWARN_BADQPOS: "position", mujoco.mjtWarning.mjWARN_BADCTRL: "actuator input"}


class InstabilityWatch:
    """MuJoCo's counters of a non-finite or huge acceleration, velocity, position or actuator input (mjWARN_BADQACC,
    BADQVEL, BADQPOS, BADCTRL) for one mjData. On those MuJoCo resets the state to the model's initial one and goes
    on (its auto-reset), so a simulation that diverged would continue from there as if nothing happened: `new()`
    after each step says whether one of them rose since the last call (a list of four ints: ~0.3 us), and the
    worlds then hold the plant still at its state before that step and publish a `plant_unstable` event."""

    def __init__(self, data: mujoco.MjData):
        self.counts = data.warning.number[_UNSTABLE_SLICE]   # a live view
        self.data = data
        self._seen = self.counts.tolist()

    def new(self) -> bool:
        now = self.counts.tolist()
        if now == self._seen:
            return False
        # compared one by one: MuJoCo's reset clears every counter before it counts the warning that caused it
        risen = any(n > s for n, s in zip(now, self._seen))
        self._seen = now
        return risen

    def event_text(self, t_s: float) -> str:
        """What a world's `plant_unstable` event says."""
        return (f"the plant's simulation went unstable at {t_s:.3f} s (MuJoCo: a non-finite or huge "
                f"{self.what()}); the world holds the plant still where it was from here on, so the run's physics "
                f"past this is not the plant's")

    def what(self) -> str:
        """The quantities MuJoCo found bad, each with the index (DOF or actuator) of its last one:
        "acceleration (index 0)"."""
        return ", ".join(f"{_UNSTABLE_WHAT[w]} (index {int(self.data.warning[int(w)].lastinfo)})"
                         for w in UNSTABLE if self.data.warning[int(w)].number > 0) or "nothing"


def ft_rows(model: mujoco.MjModel) -> slice | np.ndarray:
    """The sensordata rows of the F/T sensor's force, then its torque (sensors `ft_force`, `ft_torque`): a slice when
    the torque follows the force (every shipped model; no index array to gather through each step), else indices."""
    f, t = int(model.sensor("ft_force").adr[0]), int(model.sensor("ft_torque").adr[0])
    return slice(f, f + 6) if t == f + 3 else np.r_[f:f + 3, t:t + 3]


def ft_wrench(data: mujoco.MjData, rows: slice | np.ndarray) -> np.ndarray:
    """The wrench the tool side applies to the sensor, in the sensor frame (ATI convention): MuJoCo's force/torque
    sensors report what the parent exerts on the child subtree, so minus that."""
    return -data.sensordata[rows]


class WristPlant:
    """The wrist's physics: `step(tau_motor, tau_human)` advances one physics step (joint torques, N m)."""

    def __init__(self, params: WristParams):
        self.params = params
        self.model = mujoco.MjModel.from_xml_string(wrist_mjcf(params))
        self.data = mujoco.MjData(self.model)
        self._hand = self.model.body("hand").id
        self._jnt_qpos = self.model.joint("wrist").qposadr[0]
        self._jnt_dof = self.model.joint("wrist").dofadr[0]
        self._ft = ft_rows(self.model)
        self._site = self.model.site("ft_sensor").id
        self.tau_human = 0.0

    @property
    def q(self) -> float:
        return float(self.data.qpos[self._jnt_qpos])

    @property
    def q_dot(self) -> float:
        return float(self.data.qvel[self._jnt_dof])

    @property
    def time(self) -> float:
        return float(self.data.time)

    def step(self, tau_motor: float, tau_human: float) -> None:
        """Motor torque at the joint (after the gear) and the torque the human applies about the axis."""
        d = self.data
        d.ctrl[0] = tau_motor
        self.tau_human = tau_human
        # tangential force at the hand's centre (which is its grip point), world frame
        pos = d.xipos[self._hand]
        r = math.hypot(pos[0], pos[1])
        force = tau_human / r
        d.xfrc_applied[self._hand, 0] = -force * pos[1] / r
        d.xfrc_applied[self._hand, 1] = force * pos[0] / r
        mujoco.mj_step(self.model, d)

    def sensor_wrench(self) -> np.ndarray:
        """Wrench the tool side (plate + hand) applies to the sensor, in the sensor frame (ATI convention)."""
        return ft_wrench(self.data, self._ft)

    def reset(self, q: float = 0.0) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._jnt_qpos] = q
        mujoco.mj_forward(self.model, self.data)
