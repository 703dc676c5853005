"""Placement is configuration: the processes each placement makes of a scenario's components."""
import pytest

from rig.launcher import plan
from rig.placement import services_for
from rig.placement import Process, RealtimeConfig, needs_hub, processes
from rig.scenario import DEFAULT_SCENARIO, ScenarioError, load


def test_fastloop_puts_the_1khz_loop_in_one_process_with_the_bus_and_the_side_consumers_beside_it():
    scn = load(DEFAULT_SCENARIO)
    procs = processes(services_for(scn), scn.realtime)
    assert [p.components for p in procs] == [("recorder",), ("human",), ("sim", "controller", "driver")]
    assert [p.batch_s for p in procs] == [0.0, 0.0, 0.02]
    assert procs[-1].in_process_can and not needs_hub(procs)
    assert [n for n, _ in plan(scn)] == ["router", "recorder", "human", "sim,controller,driver"]


def test_split_is_one_process_per_component_with_the_can_hub_between_sim_and_driver():
    scn = load(DEFAULT_SCENARIO)
    procs = processes(services_for(scn), scn.realtime, "split")
    assert all(len(p.components) == 1 and p.batch_s == 0 for p in procs) and needs_hub(procs)
    assert [n for n, _ in plan(scn, placement="split")] == ["router", "canbus", "recorder", "sim", "controller",
                                                            "human", "driver"]
    # a world without its driver (an outside master drives it) still needs the hub; a lone recorder does not
    assert needs_hub([Process(("sim",))]) and not needs_hub([Process(("recorder",))])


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
    with pytest.raises(ValueError, match="unknown placement"):
        processes(("sim",), RealtimeConfig(), "cluster")
