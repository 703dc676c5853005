"""Placement is configuration: the processes each placement makes of a scenario's components."""
import re

import pytest

from rig.launcher import plan, start_waves
from rig.placement import services_for
from rig.placement import Process, RealtimeConfig, needs_hub, processes
from rig.scenario import DEFAULT_SCENARIO, ScenarioError, load


def test_fastloop_puts_the_1khz_loop_and_the_person_in_one_process_with_the_bus_and_the_recorder_beside_it():
    scn = load(DEFAULT_SCENARIO)
    procs = processes(services_for(scn), scn.realtime)
    assert [p.components for p in procs] == [("recorder",), ("sim", "controller", "human", "driver")]
    assert [p.batch_s for p in procs] == [0.0, 0.02]
    assert procs[-1].in_process_can and not needs_hub(procs)
    assert [n for n, _ in plan(scn)] == ["router", "recorder", "sim,controller,human,driver"]
    arm = processes(("recorder", "sim", "controller", "driver"), scn.realtime)   # an arm case: no person
    assert [p.components for p in arm] == [("recorder",), ("sim", "controller", "driver")]


def test_split_is_one_process_per_component_with_the_can_hub_between_sim_and_driver():
    scn = load(DEFAULT_SCENARIO)
    procs = processes(services_for(scn), scn.realtime, "split")
    assert all(len(p.components) == 1 and p.batch_s == 0 for p in procs) and needs_hub(procs)
    assert [n for n, _ in plan(scn, placement="split")] == ["router", "canbus", "recorder", "sim", "controller",
                                                            "human", "driver"]
    # a world without its driver (an outside master drives it) still needs the hub; a lone recorder does not
    assert needs_hub([Process(("sim",))]) and not needs_hub([Process(("recorder",))])


def test_processes_start_in_waves_the_router_then_the_hub_and_recorder_then_the_rest_then_the_drivers():
    scn = load(DEFAULT_SCENARIO)
    names = lambda placement: [n for n, _ in plan(scn, placement=placement)]
    assert start_waves(names("split")) == [["router"], ["canbus", "recorder"], ["sim", "controller", "human"],
                                           ["driver"]]
    assert start_waves(names("fastloop")) == [["router"], ["recorder"], ["sim,controller,human,driver"]]
    assert start_waves(names("sim,driver/controller")) == [["router"], ["recorder"], ["controller", "human"],
                                                           ["sim,driver"]]
    # a recorder grouped with the driver starts with it, last; every process is in exactly one wave, in plan order
    mixed = ["router", "canbus", "sim", "recorder,driver"]
    assert start_waves(mixed) == [["router"], ["canbus"], ["sim"], ["recorder,driver"]]
    for placement in ("split", "fastloop", "sim,driver/controller", "driver,sim/controller"):
        procs, waves = names(placement), start_waves(names(placement))
        assert sorted(n for w in waves for n in w) == sorted(procs) and all(waves), placement
        assert all(w == [n for n in procs if n in w] for w in waves), placement
        assert waves[0] == ["router"] and any("driver" in n.split(",") for n in waves[-1]), placement


def test_only_the_process_holding_the_whole_loop_on_the_virtual_bus_runs_ahead_and_by_at_most_a_batch():
    from rig.placement import COMPONENTS, HARDWARE_COMPONENTS
    cfg = RealtimeConfig()
    assert cfg.lead == 0.01 and cfg.lead <= cfg.batch
    assert [p.runs_ahead for p in processes(COMPONENTS, cfg, "fastloop")] == [False, True]
    # the controller outside answers the loop's sensor sets within the cycle: nobody runs ahead of it
    assert not any(p.runs_ahead for p in processes(COMPONENTS, cfg, "driver,sim/controller"))
    assert not any(p.runs_ahead for p in processes(COMPONENTS, cfg, "split"))
    # on hardware the bus is real: the loop keeps to the wall clock
    assert not any(p.runs_ahead for p in processes(HARDWARE_COMPONENTS, cfg, "fastloop"))
    assert RealtimeConfig(lead=0.02).lead == 0.02 and RealtimeConfig(lead=0.0).lead == 0.0
    for lead, batch in ((0.021, 0.02), (-0.001, 0.02), (0.002, 0.0)):
        with pytest.raises(ValueError, match=re.escape(f"lead {lead} s is outside 0 .. batch ({batch:g} s)")):
            RealtimeConfig(lead=lead, batch=batch)


def test_realtime_section_is_checked(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT_SCENARIO.read_text() + '\n[realtime]\nplacement = "everywhere"\n')
    with pytest.raises(ScenarioError, match=r"\[realtime\] placement 'everywhere' is not one of fastloop, split"):
        load(bad)
    bad.write_text(DEFAULT_SCENARIO.read_text() + '\n[realtime]\nmax_missed = 1.5\n')
    with pytest.raises(ScenarioError, match=r"max_missed 1.5 is a fraction"):
        load(bad)
    ok = tmp_path / "ok.toml"
    ok.write_text(DEFAULT_SCENARIO.read_text() + '\n[realtime]\nplacement = "split"\noverrun = 0.002\n')
    scn = load(ok)
    assert scn.realtime.placement == "split" and scn.overrun_s == 0.002
    assert load(DEFAULT_SCENARIO).overrun_s == load(DEFAULT_SCENARIO).period   # default: one control period
    with pytest.raises(ValueError, match="placement 'cluster' is not one of fastloop, split nor groups"):
        processes(("sim",), RealtimeConfig(), "cluster")


def test_any_grouping_is_a_placement_and_the_others_run_alone():
    from rig.placement import COMPONENTS, HARDWARE_COMPONENTS, groups
    assert groups("sim, driver/controller") == (("sim", "driver"), ("controller",))
    procs = processes(COMPONENTS, RealtimeConfig(), "driver,sim/controller")
    # start order kept inside a process and across them, the driver's process last (it starts the cycle)
    assert [p.components for p in procs] == [("recorder",), ("controller",), ("human",), ("sim", "driver")]
    assert procs[-1].in_process_can and not needs_hub(procs)
    assert [p.batch_s for p in procs] == [0.0] * 4           # the controller outside needs the loop's messages at once
    procs = processes(COMPONENTS, RealtimeConfig(batch=0.05), "sim,controller,driver/human")
    assert [(p.components, p.batch_s) for p in procs] == [(("recorder",), 0.0), (("human",), 0.0),
                                                          (("sim", "controller", "driver"), 0.05)]
    # the same spec for a hardware run: the components it does not have are left out
    procs = processes(HARDWARE_COMPONENTS, RealtimeConfig(), "sim,controller,driver/human")
    assert [(p.components, p.batch_s) for p in procs] == [(("recorder",), 0.0), (("controller", "driver"), 0.02)]
    sim_alone = processes(COMPONENTS, RealtimeConfig(), "controller,driver")
    assert needs_hub(sim_alone) and [p.name for p in sim_alone][-1] == "controller+driver"
    # a component left alone sends every message at once, even where it is the run's whole fast loop (a world
    # without its driver, for an outside master); a group of it batches, as fastloop always did
    assert [p.batch_s for p in processes(("recorder", "sim"), RealtimeConfig(), "split")] == [0.0, 0.0]
    assert [p.batch_s for p in processes(("recorder", "sim"), RealtimeConfig(), "controller,driver")] == [0.0, 0.0]
    assert [p.batch_s for p in processes(("recorder", "sim"), RealtimeConfig(), "fastloop")] == [0.0, 0.02]
    # the named placements are groupings too
    assert [p.components for p in processes(COMPONENTS, RealtimeConfig(), "sim,controller,driver,human")] == \
        [p.components for p in processes(COMPONENTS, RealtimeConfig(), "fastloop")]


@pytest.mark.parametrize("spec, error", [
    ("sim/sim", "placement 'sim/sim': sim in more than one place"),
    ("sim,driver,sim", "sim in more than one place"),
    ("canbus/sim", "'canbus' is not a component (recorder, sim, controller, human, driver)"),
    ("sim,,driver", "'' is not a component"),
    ("", "placement '' is not one of fastloop, split"),
    (3, "placement 3 is not one of fastloop, split"),
])
def test_a_bad_grouping_is_refused_in_one_line(spec, error, tmp_path):
    from rig.placement import groups
    with pytest.raises(ValueError, match=re.escape(error)):
        groups(spec)
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT_SCENARIO.read_text() + f'\n[realtime]\nplacement = {spec!r}\n'.replace("'", '"'))
    with pytest.raises(ScenarioError, match=r"\[realtime\] placement") as info:
        load(bad)
    assert "\n" not in str(info.value)


def test_the_cli_takes_a_grouping_and_refuses_a_bad_one(capsys):
    from rig.cli import parser
    args = parser().parse_args(["run", "scenarios/wrist_point_to_point.toml", "--executor", "lockstep",
                                "--placement", "sim,driver/controller,human"])
    assert args.placement == "sim,driver/controller,human"
    with pytest.raises(SystemExit):
        parser().parse_args(["run", "x.toml", "--placement", "sim/ati"])
    assert "--placement: placement 'sim/ati': 'ati' is not a component" in capsys.readouterr().err


@pytest.mark.parametrize("view", [0.0, -0.1, 11.0])
def test_a_view_period_outside_its_range_is_refused(view):
    with pytest.raises(ValueError, match=re.escape(f"view {view} s is outside 0.001 .. 10 s")):
        RealtimeConfig(view=view)


def test_spin_under_sched_fifo_is_refused_in_one_line_and_elsewhere_allowed(tmp_path):
    from rig.launcher import RT_PRIORITY_ENV, RigProcesses
    from rig.placement import spin_refusal
    assert spin_refusal(RealtimeConfig(spin=0.001), "s.toml", fifo=False) is None
    assert spin_refusal(RealtimeConfig(), "s.toml", fifo=True) is None
    text = spin_refusal(RealtimeConfig(spin=0.001), "s.toml", fifo=True)
    assert text.startswith("s.toml: [realtime] spin 0.001 s under SCHED_FIFO") and "\n" not in text
    scn = load(DEFAULT_SCENARIO)
    scn.realtime.spin = 0.001
    with pytest.raises(RuntimeError, match=re.escape("[realtime] spin 0.001 s under SCHED_FIFO")):
        RigProcesses(scn, "impedance", tmp_path / "x.mcap", env={RT_PRIORITY_ENV: "10"})
    RigProcesses(scn, "impedance", tmp_path / "x.mcap", pin=True)   # pinned at normal priority: starts nothing yet
    with pytest.raises(ValueError, match=re.escape("spin 0.01 s is outside 0 .. 5 ms")):
        RealtimeConfig(spin=0.01)
