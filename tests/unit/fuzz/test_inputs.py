"""Property-based fuzzing of what comes from outside: no CAN frame crashes the emulated devices or the driver, no
payload crashes a message decoder, the batch decoder or the recorder, no scenario value crashes the loader. Each
bad input is rejected with a counter or a one-line error."""
import math

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core import msgs, topics
from core.mcaplog import LogWriter, read_log
from core.transport import BatchError, decode_batch
from executors.deterministic import DeterministicExecutor
from rig.assembly import build
from rig.scenario import DEFAULT_SCENARIO, ScenarioError, load

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

frames = st.builds(
    lambda arb, data, rtr, ext: can.Message(arbitration_id=arb if ext else arb & 0x7FF, data=b"" if rtr else data,
                                            dlc=len(data), is_remote_frame=rtr, is_extended_id=ext),
    st.one_of(st.integers(0, 0x7FF), st.sampled_from([0x000, 0x080, 0x181, 0x201, 0x281, 0x581, 0x601, 0x701, 0x77F,
                                                       0x7F0, 0x7F1, 0x020, 0x081]), st.integers(0, (1 << 29) - 1)),
    st.binary(max_size=8), st.booleans(), st.booleans())


@pytest.fixture(scope="module")
def rig():
    """The wrist's world, driver, controller and human running in simulated time, and a stranger's CAN port."""
    scn = load(DEFAULT_SCENARIO)
    ex = DeterministicExecutor(scn.rig_id, seed=scn.seed)
    comps = {n: build(scn, n, "impedance") for n in ("sim", "driver", "controller", "human")}
    ex.add(*comps.values())
    ex.run(1_500_000_000)   # booted, enabled, cycling
    assert comps["driver"].state == "running"
    return ex, comps, ex.can("can0", node="stranger")


@FUZZ
@given(batch=st.lists(frames, min_size=1, max_size=6))
def test_no_can_frame_crashes_the_emulators_or_the_driver(rig, batch):
    ex, comps, port = rig
    steps = comps["sim"].steps
    for f in batch:
        port.send(f)
    ex.run(ex.now_ns() + 3_000_000)      # any exception in a handler would propagate out of run
    assert comps["sim"].steps == steps + 3 or comps["sim"].steps > steps   # the world goes on stepping
    assert comps["driver"].state in ("running", "ready", "safe", "recovering", "booting", "enabling", "failed")


@FUZZ
@given(payload=st.binary(max_size=300), name=st.sampled_from(sorted(msgs.ALL)))
def test_every_decoder_returns_or_raises_schema_error(payload, name):
    t = msgs.ALL[name]
    try:
        t.decode(payload)
    except msgs.SchemaError:
        pass


@FUZZ
@given(payload=st.binary(max_size=200))
def test_the_batch_decoder_returns_or_raises_batch_error(payload):
    try:
        for key, t_ns, data in decode_batch(payload).entries:
            assert isinstance(key, str) and isinstance(data, bytes)
    except BatchError:
        pass


@FUZZ
@given(payload=st.binary(max_size=64), t=st.integers(-(1 << 62), 1 << 62))
def test_the_recorder_keeps_any_payload(tmp_path, payload, t):
    path = tmp_path / "fuzz.mcap"
    w = LogWriter(path, {})
    w.write(topics.key("w", topics.JOINT_STATE, joint="wrist"), payload, t)
    w.close()
    got, _ = read_log(path)
    assert [m.data for m in got] == [payload]     # kept, byte for byte
    assert w.malformed == (len(payload) < 12 or msgs.stamp_of(payload) < 0)


KEYS = [("", "duration"), ("", "seed"), ("control", "period"), ("bus", "bitrate"), ("recorder", "flush_interval"),
        ("driver", "heartbeat_ms"), ("driver", "command_timeout_s"), ("driver.axis", "max_current"),
        ("driver.axis", "max_position_step"), ("driver.axis", "position_min"), ("human", "stiffness"),
        ("human", "targets"), ("controller.params.zero_force", "gamma"), ("realtime", "batch"), ("latency", "message_p99"),
        ("plant", "physics_dt"), ("driver.ft", "bias_samples"), ("driver", "recover"), ("driver", "foreign_traffic"),
        ("zenoh", "security"), ("zenoh", "endpoint")]
values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6), st.booleans(),
                   st.text(max_size=5), st.lists(st.floats(allow_nan=True), max_size=3))


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, str):
        return '"' + v.replace("\\\\", "").replace('"', "") + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return str(v)


def _dump(table: dict, prefix: str = "") -> str:
    """A minimal TOML writer for the scenario's shape (scalars, lists, nested tables)."""
    plain = [f"{k} = {_toml(v)}" for k, v in table.items() if not isinstance(v, dict)]
    out = "\n".join(plain) + "\n"
    for k, v in table.items():
        if isinstance(v, dict):
            name = f"{prefix}.{k}" if prefix else k
            out += f"\n[{name}]\n" + _dump(v, name)
    return out


@FUZZ
@given(key=st.sampled_from(KEYS), value=values)
def test_no_scenario_value_crashes_the_loader(tmp_path, key, value):
    import tomllib
    section, name = key
    raw = tomllib.loads(DEFAULT_SCENARIO.read_text())
    table = raw
    for part in filter(None, section.split(".")):
        table = table.setdefault(part, {})
    table[name] = value                      # replaces the file's own value where it has one
    path = tmp_path / "fuzz.toml"
    path.write_text(_dump(raw))
    try:
        scn = load(path)
    except ScenarioError as exc:
        assert "\n" not in str(exc)
        return
    for f in (scn.duration, scn.period, scn.flush_interval):
        assert math.isfinite(f) and f > 0
    assert scn.driver.recover in ("acknowledge", "auto", "never")       # no value switches a safety function off
    assert scn.driver.foreign_traffic in ("safe", "report")


def _numeric_keys():
    """(section, key, whether a float) of every number a wrist scenario sets in the plant, the person, the driver and its axis, from the
    configuration classes themselves (a field added there is swept here)."""
    import dataclasses
    from drivers.driver import AxisConfig, DriverConfig
    from drivers.ft import FtConfig
    from plants.params import WristParams
    from sim.person import Person

    def numeric(cls):
        return [(f.name, f.type == "float") for f in dataclasses.fields(cls) if f.type in ("float", "int")]
    plant = WristParams()
    keys = {"plant": [("plant", "physics_dt", True)] + [
        (f"plant.{g.name}", k, real) for g in dataclasses.fields(plant) if dataclasses.is_dataclass(getattr(plant, g.name))
        for k, real in numeric(type(getattr(plant, g.name)))]}
    keys["human"] = [("human", k, real) for k, real in numeric(Person)]
    keys["driver"] = [("driver", k, real) for k, real in numeric(DriverConfig)
                      if k not in ("period_s", "bitrate")]   # [control] period, [bus] bitrate
    keys["driver.axis"] = [("driver.axis", k, real) for k, real in numeric(AxisConfig)]
    keys["driver.ft"] = [("driver.ft", k, real) for k, real in numeric(FtConfig)]
    return keys


@pytest.mark.parametrize("group", ["plant", "human", "driver", "driver.axis", "driver.ft"])
def test_every_number_at_an_edge_is_refused_in_one_line_or_builds_the_rig(tmp_path, group):
    """0, -1, 10^9 (and 10^-9 for a float) for every numeric key of the group: the loader refuses the value in one
    ScenarioError line naming the file and a section, or the world, the driver, the controller and the person build
    from it. Before, such values passed the loader and failed in the run as a traceback: a division by zero (torque
    constant, resistance, inductance, gear ratio or efficiency, the person's tick at 0), a value the driver's SDO
    download could not encode (currents, gear ratio, encoder counts at 10^9), MuJoCo refusing the plant's model
    (stop angle -1), a master node id outside 1..127, an F/T calibration index or counts per unit the board's
    frames cannot carry; or the run never ended (physics, the person's tick or the
    driver's status every 10^-9 s, a current loop at 10^9 Hz)."""
    import tomllib
    keys = _numeric_keys()[group]
    assert len(keys) >= 5
    built = refused = 0
    for section, name, real in keys:
        for value in (0, -1, 10 ** 9) + ((1e-9,) if real else ()):
            raw = tomllib.loads(DEFAULT_SCENARIO.read_text())
            table = raw
            for part in section.split("."):
                table = table.setdefault(part, {})
            table[name] = value
            path = tmp_path / "edge.toml"
            path.write_text(_dump(raw))
            try:
                scn = load(path)
            except ScenarioError as exc:
                text = str(exc)
                # one line, naming the file and a section: the value's own, or the one a value derived from it
                # fails in (a winding's resistance as the current loop's gain, a limb's stiffness in a law's loop)
                assert "\n" not in text and text.startswith(f"{path}: ["), (section, name, value, text)
                refused += 1
                continue
            for component in ("sim", "driver", "controller", "human"):
                build(scn, component, "zero_force", None)
            built += 1
    assert refused and built, (refused, built)   # both sides met: the sweep reaches the checks and past them


def test_the_toml_writer_round_trips_the_default_scenario():
    import tomllib
    raw = tomllib.loads(DEFAULT_SCENARIO.read_text())
    assert tomllib.loads(_dump(raw)) == raw


@FUZZ
@given(junk=st.binary(max_size=64))
def test_an_empty_or_garbage_log_is_an_error_not_zero_messages(tmp_path, junk):
    from core.mcaplog import MCAP_MAGIC, LogError
    path = tmp_path / "junk.mcap"
    path.write_bytes(junk)
    if junk.startswith(MCAP_MAGIC):
        return
    with pytest.raises(LogError, match="not an MCAP log"):
        read_log(path)


def test_rig_log_info_on_garbage_says_so_in_one_line(tmp_path, capsys):
    from rig.cli import main
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"")
    assert main(["log", "info", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"error: {path}: not an MCAP log (empty)"


@pytest.mark.parametrize("command", [["report"], ["log", "info"], ["rerun"], ["regress"]])
def test_a_log_that_is_not_there_is_one_line_naming_it(tmp_path, capsys, command):
    from rig.cli import main
    missing = tmp_path / "nosuch.mcap"
    assert main([*command, str(missing)]) == 2
    assert capsys.readouterr().err == f"error: {missing}: no such file\n"


@pytest.mark.parametrize("argv", [["devices", "--can-port", "99999"], ["devices", "--can-port", "-1"],
                                  ["run", "wrist_point_to_point", "--zenoh-port", "70000"], ["viewer", "--port", "x"]])
def test_a_port_outside_0_to_65535_is_a_usage_error(capsys, argv):
    """A port on the command line is 0 (a free one) .. 65535: argparse's one line and exit 2 (the CAN hub raised
    OverflowError from bind() with a traceback)."""
    from rig import cli
    with pytest.raises(SystemExit) as stop:
        cli.main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "is not a port" in err and "Traceback" not in err, err
