"""`rig tune`: the regulation tuning of a scenario's EPOS2 axis (drivers/tuning.py), on the emulated drive or on
the scenario's real bus, with the same code: a `canopen` master on a python-can bus. On an arm, the other joints'
drives hold their joints where they stand while one is tuned.

Emulated: the scenario's simulated world (plant, EPOS2, ATI board) on a deterministic executor, joined by the
`riglockstep` interface, so the tuning runs in simulated time and gives the same numbers on any host. Hardware:
the scenario's [bus] (socketcan, ...), a real EPOS2 that moves a real motor within the tuning's limits.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from pathlib import Path

from drivers.tuning import Limits, MotorData, Targets, Tuner, TuningResult
from rig.scenario import Scenario

LOCKSTEP_SPEED = 1.0   # simulated s per wall s at most: the master's own time (SDO round trips, its waits) stays real
SWITCH_INTERVAL_S = 0.0005


class SessionError(RuntimeError):
    """The tuning did not start: the bus did not open, a node's EDS did not load or a node did not boot; no drive
    was enabled."""


def motor_data(scn: Scenario, node_id: int | None = None) -> tuple[int, MotorData]:
    """The axis's node id and motor data from the scenario's [driver.axis] (one definition with the plant)."""
    axes = scn.driver.axes
    ax = next((a for a in axes if a.node_id == node_id), None) if node_id is not None else axes[0]
    if ax is None:
        raise ValueError(f"no axis with node id {node_id} in {scn.path} (nodes: {', '.join(str(a.node_id) for a in axes)})")
    return ax.node_id, MotorData(torque_constant=ax.torque_constant, gear_ratio=ax.gear_ratio,
                                 gear_efficiency=ax.gear_efficiency, counts_per_turn=ax.counts_per_turn)


def plant_truth(scn: Scenario, node_id: int | None = None) -> dict:
    """The emulated axis's true values, from the plant the world simulates (plants/params.py, MuJoCo's model at its
    start: the joint's inertia from the mass matrix with the rotor's G^2 J_m, its damping and friction loss)."""
    import mujoco
    import numpy as np
    if scn.arm is None:
        from sim.plant import WristPlant
        p = scn.plant
        plant = WristPlant(p)
        plant.reset()
        model, data, k = plant.model, plant.data, 0
    else:
        from sim.arm_plant import ArmSim
        p = scn.arm_drive
        sim = ArmSim(scn.arm.arm_case.plant, dt=p.physics_dt)
        sim.model.dof_armature[:] += p.armature
        sim.reset()
        model, data = sim.model, sim.data
        k = scn.arm.node_ids.index(node_id if node_id is not None else scn.arm.node_ids[0])
    m = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, m)
    truth = {"resistance": p.motor.resistance, "inductance": p.motor.inductance, "inertia": float(m[k, k]),
             "viscous": float(model.dof_damping[k]), "coulomb": float(model.dof_frictionloss[k])}
    if model.nv > 1:
        # the other joints are held by their drives' untuned (EDS default, ~2 Hz) position loops, soft at the
        # pulses' ~10 Hz: the axis sees its inertia with them free, M_kk - M_ko M_oo^-1 M_ok (the Schur complement);
        # with them locked, M_kk
        o = [i for i in range(model.nv) if i != k]
        truth["inertia_locked"] = truth["inertia"]
        truth["inertia"] = float(m[k, k] - m[k, o] @ np.linalg.solve(m[np.ix_(o, o)], m[o, k]))
    return truth


@dataclass
class EmulatedSession:
    """The simulated world and a canopen network on it with a node per axis; `close()` ends both."""
    executor: object
    world: object
    network: object
    nodes: dict           # node id -> canopen.RemoteNode
    switch_interval: float = 0.005

    def close(self) -> None:
        try:
            self.network.disconnect()
        except Exception:  # noqa: BLE001 - the bus may already be down; nothing is left to release
            pass
        finally:
            sys.setswitchinterval(self.switch_interval)


def emulated_session(scn: Scenario) -> EmulatedSession:
    import canopen
    import can
    from devices import epos2 as E
    from executors.deterministic import DeterministicExecutor
    from rig.assembly import build
    # the canopen library's threads and the executor share one interpreter: with the default 5 ms switch interval an
    # SDO round trip costs ~7 ms of simulated time on the arm (its master waits for the interpreter while simulated
    # time runs on); at 0.5 ms, and simulated time no faster than the wall clock, 1-3 ms (epos2.md §1.10)
    switch = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    ex = DeterministicExecutor(scn.rig_id, seed=scn.seed, bitrate=scn.bus.bitrate, latency=scn.latency.message)
    world = build(scn, "sim", scn.laws[0])
    ex.add(world)
    bus = can.Bus(interface="riglockstep", channel=scn.driver.channel, executor=ex, speed=LOCKSTEP_SPEED)
    net = canopen.Network(bus)
    net.connect()
    nodes = {}
    for ax in scn.driver.axes:
        nodes[ax.node_id] = canopen.RemoteNode(ax.node_id, str(E.EDS_PATH))
        net.add_node(nodes[ax.node_id])
    session = EmulatedSession(ex, world, net, nodes, switch)
    bus.advance(E.BOOT_TIME_S + 0.05)
    if any(d.nmt_state is None for d in world.epos2_nodes):
        session.close()
        raise SessionError("an emulated node did not boot")
    return session


def hardware_session(scn: Scenario):
    """A canopen network on the scenario's [bus] with a node per axis (its EDS), or SessionError."""
    import canopen
    from devices import epos2 as E
    from rig.scenario import ScenarioError
    try:
        bus = scn.bus.open()
    except ScenarioError as exc:
        raise SessionError(str(exc)) from None
    net = canopen.Network(bus)
    net.connect()
    nodes = {}
    try:
        for ax in scn.driver.axes:
            eds = ax.eds or scn.driver.eds or str(E.EDS_PATH)
            nodes[ax.node_id] = canopen.RemoteNode(ax.node_id, eds)
            net.add_node(nodes[ax.node_id])
    except (OSError, ValueError, KeyError) as exc:
        net.disconnect()
        raise SessionError(f"node {ax.node_id}: EDS {eds} did not load: {exc}") from None
    return net, nodes


def tune(scn: Scenario, limits: Limits, targets: Targets | dict, hardware: bool = False, node_id: int | None = None,
         progress=print) -> list[tuple[TuningResult, int, dict | None]]:
    """Tune one axis (`node_id`) or all of them, the last (distal) first: the tuned ones keep their new gains in
    their drives and hold their joints while the next is tuned. `targets`: for every axis, or per node id. Per axis:
    (result, node id, the plant's true values when emulated)."""
    try:
        ids = [motor_data(scn, node_id)[0]] if node_id is not None else [a.node_id for a in reversed(scn.driver.axes)]
    except ValueError as exc:
        raise SessionError(str(exc)) from None
    if hardware:
        net, nodes = hardware_session(scn)
        close = net.disconnect
    else:
        session = emulated_session(scn)
        nodes, close = session.nodes, session.close
    try:
        out = []
        for nid in ids:
            _, motor = motor_data(scn, nid)
            if len(ids) > 1:
                progress(f"axis node {nid}")
            ax = next(a for a in scn.driver.axes if a.node_id == nid)
            within = replace(limits, joint_range=(ax.position_min, ax.position_max))
            result = Tuner(nodes[nid], motor, within, targets[nid] if isinstance(targets, dict) else targets,
                           progress=progress,
                           hold=[n for k, n in nodes.items() if k != nid]).run()
            out.append((result, nid, None if hardware else plant_truth(scn, nid)))
        return out
    finally:
        close()


def write_outputs(result: TuningResult, scn: Scenario, node_id: int, out: Path, truth: dict | None) -> dict:
    """The plot, the DCF, the axis gains for the scenario and the tables, under `out`; their paths."""
    from experiments import tuning_report as R
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{scn.name}-node{node_id}-tune"
    paths = {"plot": R.plot(result, out / f"{stem}.png", f"rig tune: {scn.name}, node {node_id}"
                            + (" (emulated)" if truth else "")),
             "dcf": out / f"{stem}.dcf", "toml": out / f"{stem}.toml"}
    paths["dcf"].write_text(R.dcf(result, node_id))
    paths["toml"].write_text(R.axis_gains_toml(result))
    return paths
