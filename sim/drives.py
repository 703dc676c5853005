"""A bench of motor axes on one CAN bus: one emulated EPOS2 per node, each driving its own wrist-like plant.

For the driver's multi-node behaviour (the 2-DOF arm uses two nodes, the PUMA560 six) and the bus benchmark:
the axes are mechanically independent (each a WristPlant without a hand), so what is tested is the drive,
the bus and the driver, not an arm's dynamics.
"""
from __future__ import annotations

from core.component import Component
from sim.epos2 import Epos2Emulator
from plants.params import WristParams
from sim.plant import WristPlant


class AxisBench(Component):
    name = "sim"

    def __init__(self, node_ids=(1, 2), params: WristParams = WristParams(), channel: str = "can0", **epos_kwargs):
        self.params = params
        self.channel = channel
        self.plants = {n: WristPlant(params) for n in node_ids}
        self.drives = {n: Epos2Emulator(n, params, **epos_kwargs) for n in node_ids}

    @property
    def epos2_nodes(self) -> list:
        """The emulated drives on this world's bus."""
        return list(self.drives.values())

    def setup(self, ctx):
        self.ctx = ctx
        for n, drive in self.drives.items():
            self.plants[n].reset()
            drive.attach(ctx, ctx.can(self.channel, node=f"epos2-{n}"))
        ctx.call_every(int(self.params.physics_dt * 1e9), self.tick)

    def tick(self):
        dt = self.params.physics_dt
        for n, drive in self.drives.items():
            plant = self.plants[n]
            plant.step(drive.control_tick(plant.q, plant.q_dot, dt), 0.0)
