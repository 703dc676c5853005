"""The simulated world of an arm experiment: one of the thesis's arms (plants/) in MuJoCo, one emulated
EPOS2 per joint in current mode, the ATI F/T sensor at the handle, and the environment acting on the handle.

Per physics step (params.physics_dt): every drive turns its current into joint torque from its own encoder
reading; the environment (the case's, sim/environments.py: free motion, constant force, the mass-damper-spring of ch. 4,
the human limb of ch. 5-6) gives the force the robot exerts on it; its reaction acts on the handle through
`xfrc_applied`, so the handle's F/T sensor measures it as the real one would. A joint-space environment
(tau_e of (2.4)) is realised by the handle force f with J^T f = tau_e (the planar arm's J is square).

The rotors' inertia G^2 J_m of the drives is part of the plant (added to MuJoCo's joint armature). The
environment's time is the controller's trial time: `TrialStart` on experiment/trial sets its origin
(before the first trial the environment exerts nothing, the experimenter has not engaged it yet). Ground
truth (`ArmTruth`) is published once per control sample, on the trial's sample instants.
"""
from __future__ import annotations

import numpy as np

from core import msgs, topics
from core.component import Component
from devices.ati import FtBoard
from sim.epos2 import Epos2Emulator
from sim.arm_plant import ArmSim
from sim.plant import InstabilityWatch
from plants.params import ARM_DRIVE, WristParams
from sim.ati import emulated_board
from core.conventions import CONTROL_PERIOD_S


class ArmWorld(Component):
    name = "sim"

    def __init__(self, plant: str, environment, node_ids, joints, drive: WristParams = ARM_DRIVE,
                 channel: str = "can0", ft: FtBoard = FtBoard(), bus_bitrate: int = 1_000_000,
                 control_period_s: float = CONTROL_PERIOD_S, arm: str = "arm", model_file=None):
        if len(node_ids) != len(joints):
            raise ValueError(f"arm world: {len(joints)} joints but {len(node_ids)} EPOS2 nodes")
        self.sim = ArmSim(plant, dt=drive.physics_dt, path=model_file)
        if self.sim.nv != len(joints):
            raise ValueError(f"arm world: plant {plant} has {self.sim.nv} joints, the scenario names {len(joints)}")
        if not self.sim.planar:
            raise ValueError(f"arm world: the handle's F/T sensor measures a planar arm's environment; {plant} "
                             f"is not planar (run it on the fast path: rig studies)")
        self.sim.model.dof_armature[:] += drive.armature
        self.unstable = InstabilityWatch(self.sim.data)
        self.halted = False   # the plant diverged: held still at its last finite state (InstabilityWatch)
        self.environment = environment
        self.drive = drive
        self.drives = [Epos2Emulator(n, drive) for n in node_ids]
        self.ati = emulated_board(ft, bus_bitrate)
        self.channel = channel
        self.joints = list(joints)
        self.steps_per_sample = max(1, int(round(control_period_s / drive.physics_dt)))
        self.arm = arm
        self.trial_origin_ns = None
        self.steps = 0
        self._wrench = np.zeros(6)

    @property
    def epos2_nodes(self) -> list:
        """The emulated drives on this world's bus."""
        return list(self.drives)

    def setup(self, ctx):
        self.ctx = ctx
        self.t0 = ctx.now_ns()
        self.sim.reset()
        for drive in self.drives:
            drive.attach(ctx, ctx.can(self.channel, node=f"epos2-{drive.node_id}"))
        self.ati.attach(ctx, ctx.can(self.channel, node="ati"), lambda: self._wrench)
        ctx.subscribe(ctx.key(topics.TRIAL), self.on_trial)
        self.k_truth = ctx.key(topics.ARM_TRUTH, arm=self.arm)
        ctx.call_every(int(self.drive.physics_dt * 1e9), self.tick)

    def on_trial(self, key, msg):
        self.trial_origin_ns = msg.start_stamp_ns

    def env_time(self, now_ns: int) -> float | None:
        return None if self.trial_origin_ns is None else max(0.0, (now_ns - self.trial_origin_ns) / 1e9)

    def _on_sample_grid(self, t_env: float | None) -> bool:
        """Truth once per control sample: on the trial's sample instants (origin + i period) once a trial runs."""
        if t_env is None:
            return self.steps % self.steps_per_sample == 0
        return int(round(t_env / self.drive.physics_dt)) % self.steps_per_sample == 0

    def tick(self):
        sim, dt = self.sim, self.drive.physics_dt
        sim.prepare()
        q, v = sim.q, sim.v
        qs, vs = q.tolist(), v.tolist()   # the drives' arithmetic on Python floats: the same values, ~3x faster per op
        tau = np.array([drv.control_tick(qs[j], vs[j], dt) for j, drv in enumerate(self.drives)])
        x, x_dot = sim.ee()
        t_env = self.env_time(self.ctx.now_ns())
        env = self.environment
        if t_env is None or self.halted:
            f = np.zeros(sim.nv if env.space == "joint" else len(x))
        else:
            f = np.asarray(env.force(t_env, q, v, sim.qacc, x, x_dot), float)
        # a joint-space tau_e as the handle force f with J^T f = tau_e (sim.ee() filled the Jacobian); no torque
        # (free motion, the boot) needs no solve and no force
        if env.space != "joint":
            f_env = -f
        else:
            f_env = -np.linalg.solve(sim.task_jacobian().T, f) if f.any() else None
        if not self.halted:
            sim.step(tau, f_env=f_env)
            if self.unstable.new():   # MuJoCo reset the diverged plant: hold it where it was instead, and say so
                self.halted = True
                why = self.unstable.event_text((self.ctx.now_ns() - self.t0) / 1e9)
                sim.reset(q=qs)
                self.ctx.event(2, "plant_unstable", why)
        self._wrench = sim.sensor_wrench()
        self.steps += 1
        if self._on_sample_grid(t_env):
            self.ctx.publish(self.k_truth, msgs.ArmTruth(
                q=q.tolist(), v=v.tolist(), x=x.tolist(), tau_motor=tau.tolist(), f=f.tolist(),
                t_env=-1.0 if t_env is None else t_env, space=env.space))
