"""Every scenario value a safety function or a loop depends on is checked at load: type, finiteness, sign, order.
Each bad value is one ScenarioError line naming the file, the section and the key; nothing is accepted silently."""
import pytest

from rig.scenario import DEFAULT_SCENARIO, ScenarioError, load

BASE = DEFAULT_SCENARIO.read_text()
DRIVER = '[driver]\nchannel = "can0"'

R = "flush_interval = 0.25"   # the file's last line: a table after it is a new section
CASES = [
    ("duration = 7.0", "duration = nan", r"duration must be a finite number, got nan"),
    ("duration = 7.0", "duration = inf", r"duration must be a finite number, got inf"),
    ("duration = 7.0", "duration = true", r"duration must be a finite number, got True"),
    ("seed = 1", "seed = 1.9", r"seed must be a finite integer, got 1.9"),
    ("period = 0.001 ", 'period = "fast" ', r"\[control\] period must be a finite number of seconds"),
    ("period = 0.001 ", "period = [1] ", r"\[control\] period must be a finite number of seconds"),
    ("bitrate = 1000000", "bitrate = 0", r"\[bus\] bitrate 0 is outside"),
    ("flush_interval = 0.25", "flush_interval = 0", r"\[recorder\] flush_interval must be 0.01 .. 60 s"),
    ("flush_interval = 0.25", "flush_interval = nan", r"\[recorder\] flush_interval must be 0.01 .. 60 s"),
    ("flush_interval = 0.25", "flush_interval = -1", r"\[recorder\] flush_interval must be 0.01 .. 60 s"),
    (DRIVER, DRIVER + "\nheartbeat_ms = -50", r"\[driver\] heartbeat_ms must be positive, got -50"),
    (DRIVER, DRIVER + "\ncommand_timeout_s = nan", r"\[driver\] command_timeout_s must be a finite number"),
    (DRIVER, DRIVER + "\ncommand_timeout_s = 0", r"\[driver\] command_timeout_s must be positive"),
    ("max_current = 5.0", "max_current = -5", r"\[driver.axis\] max_current must be positive, got -5"),
    ("max_current = 5.0", 'max_current = "5"', r"\[driver.axis\] max_current must be a finite number, got '5'"),
    ("max_position_step = 0.005", "max_position_step = nan", r"\[driver.axis\] max_position_step must be a finite"),
    ("max_position_step = 0.005", "max_position_step = 0.005\nposition_min = 1.0\nposition_max = -1.0",
     r"\[driver.axis\] position_min 1.0 must be below position_max -1.0"),
    ("move_time = 2.0 ", "move_time = 2.0\nstiffness = -50 ", r"\[human\] stiffness must not be negative"),
    ("targets = [0.5]", "targets = [nan]", r"\[human\] targets holds nan"),
    ("gamma = 0.06", "gamma = nan", r"\[controller.params.zero_force\] gamma must be a finite number"),
    # values the driver would write at boot, checked against the node's EDS: the 70/10's 25 A peak (0x6410:2), and a
    # gear ratio whose software position limit (0x607D) does not fit INTEGER32
    ("max_current = 5.0", "max_current = 26.0",
     r"\[driver.axis\] max_current: 26000 is outside the EDS's 0\.\.25000 for 0x6410:02 \(Output Current Limit\)"),
    ("max_current = 5.0", "max_current = 1.8e305",   # 1.8e308 mA: past a float, refused as such (hypothesis found it)
     r"\[driver.axis\] max_current: inf is outside the EDS's 0\.\.25000 for 0x6410:02"),
    (R, R + "\n[plant.gear]\nratio = 1e9", r"\[driver.axis\] position_min, limit_margin, gear_ratio, counts_per_turn: "
     r"-\d+ is outside its data type's -2147483648\.\.2147483647 for 0x607D:01"),
    # physical values: each was a ZeroDivisionError, a MuJoCo compile error, a run that never ends, or a run of
    # impossible physics without a word (a negative mass, a gear that makes energy, a drive on 5 V)
    (R, R + "\n[plant.motor]\ntorque_constant = 0.0", r"\[plant.motor\] torque_constant must be positive, got 0.0"),
    (R, R + "\n[plant.motor]\nsupply_voltage = 5.0", r"\[plant.motor\] supply_voltage 5.0 V is outside the EPOS2's 11\.\.70 V"),
    (R, R + "\n[plant.gear]\nefficiency = 1.5", r"\[plant.gear\] efficiency must be in \(0, 1\], got 1.5"),
    (R, R + "\n[plant.link]\nflange_mass = -1.0", r"\[plant.link\] flange_mass must not be negative, got -1.0"),
    (R, R + "\n[plant.link]\nstop_angle = -1.0", r"\[plant.link\] stop_angle must be positive, got -1.0"),
    (R, R + "\n[plant.current_loop]\nrate_hz = 1e9", r"\[plant.current_loop\] rate_hz must be 1 kHz \.\. 100 kHz"),
    (R, R + "\n[plant]\nphysics_dt = 1e-9", r"\[plant\] physics_dt 1e-09 s is outside 10 us \.\. 1 ms"),
    ("move_time = 2.0 ", "move_time = 2.0\nperiod_s = 0.0 ", r"\[human\] cocontraction_time must be positive and "
     r"period_s 0.1 \.\. 100 ms, got 0.1 and 0.0"),
    (DRIVER, DRIVER + "\nmaster_node_id = 0", r"\[driver\] master_node_id 0 must be 1\.\.127 and not a drive's node id \[1\]"),
    (DRIVER, DRIVER + "\ncommand_timeout_s = 1e-9", r"\[driver\] command_timeout_s must be at least 2 control periods and "
     r"max_command_age_s one \(2 and 1 ms\), got 1e-09 and 0.02 s"),
    (DRIVER, DRIVER + "\nstatus_period_s = 1e-9", r"\[driver\] status_period_s must be at least 1 ms, got 1e-09"),
    # a watchdog of hours is one switched off: refused at 1 s, not taken
    (DRIVER, DRIVER + "\ncommand_timeout_s = 1e9", r"\[driver\] command_timeout_s must wait at most 1 s before the "
     r"safe state \(a longer watchdog is one switched off\), got 1e\+09 s"),
    (DRIVER, DRIVER + "\npdo_timeout_s = 1.5", r"\[driver\] pdo_timeout_s must wait at most 1 s .* got 1.5 s"),
    (DRIVER, DRIVER + "\nheartbeat_ms = 500", r"\[driver\] heartbeat_ms x heartbeat_timeout_factor must wait at most "
     r"1 s .* got 1.5 s"),
    (DRIVER, DRIVER + "\nheartbeat_timeout_factor = 1e9", r"\[driver\] heartbeat_ms x heartbeat_timeout_factor .* "
     r"got 5e\+07 s"),
    (DRIVER, DRIVER + "\ncontroller_loss_cycles = 100000", r"\[driver\] controller_loss_cycles x the period must wait "
     r"at most 1 s .* got 100 s"),
    (DRIVER, DRIVER + "\nmax_command_age_s = 0.5", r"\[driver\] max_command_age_s must be at most command_timeout_s "
     r"\(0.25 s\): an older command would keep a timed-out drive moving, got 0.5 s"),
    (DRIVER, DRIVER + "\narming_timeout_s = 1e9", r"\[driver\] arming_timeout_s must be at most 60 s"),
    ("[driver.axis]", "[driver.axis]\nposition_max = 1.95", r"\[driver.axis\] position_min/max -1.6/1.95 rad and "
     r"limit_margin 0.1 reach the wrist's mechanical stops at \+-2 rad \(\[plant.link\] stop_angle\): the drive's "
     r"software limit 0x607D would act at the stop or never"),
    ("[driver.axis]", "[driver.axis]\nmax_following_error = 200000", r"\[driver\] axis 'wrist' max_following_error 200000 qc "
     r"must be below the joint's travel, 123013 qc \(-1.6..1.6 rad and the limit margins\): a wider window never trips"),
    ('channel = "127.0.0.1:29536"', 'channel = "127.0.0.1:99999"',
     r"\[bus\] rigcan channel must be 'host:port' with a port 0 \.\. 65535, got '127.0.0.1:99999'"),
    (R, R + '\n[zenoh]\nendpoint = "tcp/127.0.0.1:70000"', r"\[zenoh\] endpoint must be <protocol>/<address>, a port 0 "
     r"\.\. 65535"),
    (R, R + "\n[driver.ft]\ncalibration_index = -1", r"\[driver.ft\] calibration_index must be 0 \.\. 15"),
    (R, R + "\n[driver.ft]\ncounts_per_torque = -1", r"\[driver.ft\] counts_per_torque must be 1 \.\. 2\^32 - 1"),
    (R, R + "\n[latency]\nmessage_median = 0.0", r"\[latency\] latency with a zero median is zero: its p99 must be 0 "
     r"too, got 0.0001 s"),
    (R, R + "\n[latency]\ncontroller_median = 1e-9\ncontroller_p99 = 1e-3", r"\[latency\] latency p99 \(0.001 s\) more "
     r"than 100 x its median \(1e-09 s\): a lognormal tail that long"),
    ("gamma = 0.06", "gamma = 300.0", r"\[controller.params.zero_force\]: the intention estimate against the limb "
     r"of zero_force, \(6.8\), has a dt = 1.5 >= 1 \(a = 1500 1/s at dt = 0.001 s\), beyond its sampled-data limit"),
]


@pytest.mark.parametrize("old, new, message", CASES, ids=[c[1].split("\n")[-1] for c in CASES])
def test_a_bad_value_is_one_line_naming_file_section_and_key(tmp_path, old, new, message):
    assert old in BASE
    path = tmp_path / "bad.toml"
    path.write_text(BASE.replace(old, new, 1))
    with pytest.raises(ScenarioError, match=message) as err:
        load(path)
    text = str(err.value)
    assert text.startswith(str(path)) and "\n" not in text


def test_the_shipped_scenarios_pass_the_same_checks():
    from rig.scenario import SCENARIOS_DIR
    names = sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml"))
    assert len(names) >= 4
    for name in names:
        load(SCENARIOS_DIR / f"{name}.toml")


def test_a_scripted_person_reads_its_file_beside_the_scenario_at_load(tmp_path):
    """[human] profile = "script": the CSV is found relative to the scenario file and read when the scenario loads;
    a missing or bad one is one line naming the file, not an error inside the running emulator."""
    (tmp_path / "q.csv").write_text("t,q\n0,0\n1,0.3\n")
    path = tmp_path / "s.toml"
    path.write_text('[human]\nprofile = "script"\nfile = "q.csv"\n')
    assert load(path).human.file == str((tmp_path / "q.csv").resolve())
    path.write_text('[human]\nprofile = "script"\nfile = "missing.csv"\n')
    with pytest.raises(ScenarioError, match=r"\[human\] .*missing.csv: cannot read the intention script") as err:
        load(path)
    assert "\n" not in str(err.value)
