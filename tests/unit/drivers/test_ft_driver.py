"""The F/T driver end to end against the emulated Mini40: round trip of known wrenches (with and without bias and
tool gravity compensation, each calibration, both products), noise at rest, the filter chain against its design,
saturation and overload flags, lost replies and bias on request."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.driver import Driver, DriverConfig
from core.msgs import CommandMode
from drivers.ft import FtConfig, LowPass, MovingMean, rotation_axis_angle, rotation_rpy, tool_gravity_wrench
from core import msgs, topics
from core.component import Component
from executors.deterministic import DeterministicExecutor
from rig.scenario import axis_from_plant
from sim.drives import AxisBench
from plants.params import WristParams
from sim.ati import emulated_board

P = WristParams()
AXIS = axis_from_plant(P, {"joint": "j1", "node_id": 1})


class FtBench(Component):
    """One EPOS2 axis and the Mini40: the sensor carries a tool (mass, centre of mass) and an external load
    `load(t)` in the sensor frame; it turns with the joint about `joint_axis`."""
    name = "ftbench"

    def __init__(self, ft: FtConfig, load, tool_mass=0.0, tool_com=(0, 0, 0)):
        self.axes = AxisBench([1], P)
        self.ft = ft
        self.board = emulated_board(ft)
        self.load = load
        self.tool = (tool_mass, np.array(tool_com, dtype=float))

    def true_wrench(self) -> np.ndarray:
        q = self.axes.plants[1].q
        R = rotation_axis_angle(self.ft.joint_axis, q) @ rotation_rpy(self.ft.mount_rpy)
        return np.asarray(self.load(self.ctx.now_ns() / 1e9), dtype=float) + tool_gravity_wrench(*self.tool, R)

    def setup(self, ctx):
        self.ctx = ctx
        self.axes.setup(ctx)
        self.board.attach(ctx, ctx.can("can0", node="ati"), self.true_wrench)


class Recorder(Component):
    name = "rec"

    def __init__(self, position=lambda t: 0.0):
        self.wrenches, self.events = [], []
        self.position = position

    def setup(self, ctx):
        self.ctx = ctx
        ctx.subscribe(ctx.key(topics.WRENCH, sensor="ft"), lambda k, m: self.wrenches.append((ctx.now_ns(), m)))
        ctx.subscribe(ctx.key(topics.EVENTS, source="driver"), lambda k, m: self.events.append((ctx.now_ns(), m)))
        ctx.subscribe(ctx.key(topics.JOINT_STATE, joint="j1"), self.on_state)

    def on_state(self, key, m):
        self.ctx.publish(self.ctx.key(topics.COMMAND, joint="j1"), msgs.JointCommand(
            mode=CommandMode.POSITION, position=self.position(self.ctx.now_ns() / 1e9), source_stamp_ns=m.stamp_ns, name="j1"))

    def between(self, t0, t1):
        rows = [(m, t) for t, m in self.wrenches if t0 * 1e9 <= t < t1 * 1e9]
        w = np.array([[m.force_x, m.force_y, m.force_z, m.torque_x, m.torque_y, m.torque_z] for m, _ in rows])
        return w, [m.flags for m, _ in rows], np.array([t / 1e9 for _, t in rows])

    def codes(self):
        return [e.code for _, e in self.events]


def run(ft: FtConfig, load, seconds, hook=None, position=lambda t: 0.0, period=0.001, **bench_kw):
    ex = DeterministicExecutor("rig", seed=7)
    bench = FtBench(ft, load, **bench_kw)
    drv = Driver(DriverConfig(axes=[AXIS], period_s=period, sensor="ft", ft=ft))
    rec = Recorder(position)
    ex.add(bench, drv, rec)
    if hook:
        hook(ex, bench, drv, rec)
    ex.run(int(seconds * 1e9))
    assert drv.error is None, drv.error
    return bench, drv, rec


LOAD = np.array([3.0, -2.0, 10.0, 0.3, -0.2, 0.8])


def step_load(t_on=1.0, load=LOAD):
    return lambda t: load if t >= t_on else np.zeros(6)


@pytest.mark.parametrize("calibration", ["SI-20-1", "SI-40-2", "SI-80-4"])
@pytest.mark.parametrize("product", ["netcanoem", "netft-long", "netft-short"])
def test_a_known_wrench_comes_back_within_the_noise(calibration, product):
    ft = FtConfig(protocol=product.split("-")[0], netft_short=product.endswith("short"), calibration=calibration)
    load = LOAD * {"SI-20-1": 0.5, "SI-40-2": 1.0, "SI-80-4": 2.0}[calibration]
    # the long Net F/T reply (4 frames) and one EPOS2 axis need 1.02 ms of bus time: a 1.5 ms cycle
    bench, drv, rec = run(ft, step_load(1.0, load), 1.6, period=0.0015 if product == "netft-long" else 0.001)
    w, flags, _ = rec.between(1.05, 1.6)
    noise = bench.board.cal.noise
    n = len(w)
    # the error of the mean: the noise of n readings and of the bias (200 readings at start)
    assert np.all(np.abs(w.mean(axis=0) - load) < 4 * noise * math.sqrt(1 / n + 1 / 200) + 1e-4 * np.abs(load)), \
        (w.mean(axis=0) - load) / noise
    assert not any(f & ~msgs.FLAG_STALE_SENSOR for f in flags)
    assert "ft_biased" in rec.codes()


def test_without_bias_the_offsets_stay_and_the_flag_says_so():
    ft = FtConfig(bias_at_start=False)
    bench, drv, rec = run(ft, step_load(0.0), 1.0)
    w, flags, _ = rec.between(0.5, 1.0)
    assert np.abs(w.mean(axis=0) - LOAD).max() > 10 * bench.board.cal.noise.max()  # the gauge offsets
    assert all(not f & msgs.FLAG_FT_UNBIASED for f in flags)  # bias was not asked for: not flagged


def test_bias_on_request_re_zeroes_the_unloaded_sensor():
    def hook(ex, bench, drv, rec):
        ex.call_at(int(1.2e9), lambda: bench.board.transducer.offset_jump(2, 800))  # offsets moved
        ex.call_at(int(1.5e9), lambda: rec.ctx.publish(rec.ctx.key(topics.FT_BIAS, sensor="ft"), msgs.BiasRequest(samples=100)))
    bench, drv, rec = run(FtConfig(), lambda t: np.zeros(6), 2.0, hook=hook)
    jumped, _, _ = rec.between(1.3, 1.5)
    after, _, _ = rec.between(1.7, 2.0)
    noise = bench.board.cal.noise
    assert np.abs(jumped.mean(axis=0)).max() > 20 * noise.max()
    assert np.all(np.abs(after.mean(axis=0)) < 5 * noise)
    assert [e.text for _, e in rec.events if e.code == "ft_biased"][-1].startswith("F/T bias taken from 100 readings")


@pytest.mark.parametrize("compensate", [True, False])
def test_tool_gravity_compensation_while_the_wrist_turns(compensate):
    mass, com = 0.25, (0.0, 0.01, 0.04)
    ft = FtConfig(tool_mass=mass if compensate else 0.0, tool_com=com, joint_axis=(1.0, 0.0, 0.0))
    bench, drv, rec = run(ft, step_load(1.0), 3.5, tool_mass=mass, tool_com=com,
                          position=lambda t: 0.0 if t < 1.5 else min(1.0, (t - 1.5)))  # turn 1 rad from 1.5 s
    w, _, _ = rec.between(2.8, 3.5)
    err = np.abs(w.mean(axis=0) - LOAD)
    shift = np.abs(tool_gravity_wrench(mass, com, rotation_axis_angle((1, 0, 0), 1.0)) - tool_gravity_wrench(mass, com, np.eye(3)))
    noise = bench.board.cal.noise
    assert shift.max() > 1.0  # the tool weight moves by > 1 N between the two poses
    if compensate:
        assert np.all(err < 6 * noise + 0.01 * shift)  # the joint angle of the state is <= 1 ms old
    else:
        assert np.allclose(err, shift, rtol=0.05, atol=6 * noise.max())


def test_noise_at_rest_over_10_s_matches_the_configured_levels():
    bench, drv, rec = run(FtConfig(), lambda t: np.zeros(6), 11.0)
    w, _, _ = rec.between(1.0, 11.0)
    assert len(w) > 9900
    ratio = w.std(axis=0) / bench.board.cal.noise
    assert np.all(np.abs(ratio - 1) < 0.2), ratio


@pytest.mark.parametrize("flt, f_hz", [({"type": "lowpass", "cutoff_hz": 30.0, "order": 2}, 10.0),
                                       ({"type": "lowpass", "cutoff_hz": 30.0, "order": 2}, 60.0),
                                       ({"type": "lowpass", "cutoff_hz": 20.0, "order": 1}, 50.0),
                                       ({"type": "moving_mean", "n": 4}, 125.0)])
def test_filter_attenuation_matches_its_design(flt, f_hz):
    amp = np.array([2.0, 0, 0, 0, 0, 0.2])
    ft = FtConfig(filters=[flt])
    bench, drv, rec = run(ft, lambda t: amp * math.sin(2 * math.pi * f_hz * t) if t > 1.0 else np.zeros(6), 2.5)
    w, _, t = rec.between(1.5, 2.5)
    X = np.column_stack([np.sin(2 * math.pi * f_hz * t), np.cos(2 * math.pi * f_hz * t), np.ones_like(t)])
    measured = []
    for axis in (0, 5):
        coef, *_ = np.linalg.lstsq(X, w[:, axis], rcond=None)
        measured.append(math.hypot(coef[0], coef[1]) / amp[axis])
    design = LowPass(flt["cutoff_hz"], 1000.0, flt["order"]).gain(f_hz) if flt["type"] == "lowpass" \
        else MovingMean(flt["n"]).gain(f_hz, 1000.0)
    board = 1 / math.sqrt(1 + (f_hz / bench.board.transducer.p.filter_cutoff_hz) ** 2)  # its internal low-pass
    np.testing.assert_allclose(measured, design * board, rtol=0.03)


def test_overload_and_saturation_are_flagged_and_told_never_clipped_silently():
    rated = np.array(FtConfig().rated)
    over = np.zeros(6)
    over[2] = 1.1 * rated[2]
    huge = np.zeros(6)
    huge[5] = 3.0 * rated[5]
    loads = [(1.0, 0.5 * rated * np.array([1, 0, 0, 0, 0, 0])), (1.3, over), (1.6, huge), (1.9, np.zeros(6))]

    def load(t):
        current = np.zeros(6)
        for t_on, value in loads:
            if t >= t_on:
                current = value
        return current
    bench, drv, rec = run(FtConfig(), load, 2.2)
    for (t0, t1), want in (((1.05, 1.3), 0), ((1.35, 1.6), msgs.FLAG_FT_OVERLOAD),
                           ((1.65, 1.9), msgs.FLAG_FT_SATURATED | msgs.FLAG_FT_OVERLOAD), ((1.95, 2.2), 0)):
        _, flags, _ = rec.between(t0, t1)
        got = {f & (msgs.FLAG_FT_OVERLOAD | msgs.FLAG_FT_SATURATED) for f in flags}
        assert got == {want}, (t0, got)
    assert {"ft_overload", "ft_saturated"} <= set(rec.codes())
    sat = next(e.text for _, e in rec.events if e.code == "ft_saturated")
    assert "gauge ADC too" in sat


def test_a_lost_reply_is_flagged_in_the_same_cycle():
    def hook(ex, bench, drv, rec):
        ex.call_at(int(1.2e9), lambda: bench.board.drop_replies(3))
    bench, drv, rec = run(FtConfig(), step_load(1.0), 1.5, hook=hook)
    w, flags, t = rec.between(1.15, 1.3)
    stale = [k for k, f in enumerate(flags) if f & msgs.FLAG_STALE_SENSOR]
    assert len(stale) == 3 and stale == list(range(stale[0], stale[0] + 3))
    stamps = [m.stamp_ns for tt, m in rec.wrenches if 1.15e9 <= tt < 1.3e9]
    assert np.all(np.diff(stamps) == 1_000_000)  # one wrench per cycle, the stale ones included
    assert drv.ft_replies_lost == 3 and rec.codes().count("ft_reply_lost") == 3
    assert np.allclose(w[stale[0]], w[stale[0] - 1])  # the last reading, repeated and flagged


def test_board_status_errors_are_flagged_and_named():
    def hook(ex, bench, drv, rec):
        ex.call_at(int(1.2e9), lambda: bench.board.can_bus_error())
    bench, drv, rec = run(FtConfig(), step_load(1.0), 1.4, hook=hook)
    _, flags, _ = rec.between(1.21, 1.4)
    assert all(f & msgs.FLAG_FT_STATUS_ERROR for f in flags)
    assert "CAN bus error" in next(e.text for _, e in rec.events if e.code == "ft_status")


def test_control_frame_transform():
    ft = FtConfig(control_frame="hand", control_rpy=(0.0, 0.0, math.pi / 2), control_xyz=(0.0, 0.0, 0.05))
    bench, drv, rec = run(ft, step_load(1.0), 1.4)
    w, _, _ = rec.between(1.1, 1.4)
    f = rotation_rpy((0, 0, math.pi / 2)) @ LOAD[:3]
    tau = rotation_rpy((0, 0, math.pi / 2)) @ LOAD[3:] + np.cross([0, 0, 0.05], f)
    np.testing.assert_allclose(w.mean(axis=0), np.concatenate([f, tau]), atol=0.01)
    assert rec.wrenches[-1][1].frame_id == "hand"
