"""The whole CAN bus in the MCAP (issue 16): every frame on the segment, the driver's own too, as ROS 2
can_msgs/msg/Frame with its bus time; checked against a second listener on the segment and an independent CDR
decoder; exports through python-can's writers read back with its readers, frame for frame."""
from __future__ import annotations

import can
import pytest
from mcap.reader import make_reader
from mcap_ros2._dynamic import generate_dynamic

from core.component import Component
from core.mcaplog import read_log
from experiments import bus_report
from rig.assembly import run_deterministic
from rig.scenario import load
from tests.conftest import SCENARIO


class Listener(Component):
    name = "listener"

    def __init__(self):
        self.frames = []

    def setup(self, ctx):
        ctx.can("can0", node="listener").on_frame(lambda m: self.frames.append((ctx.now_ns(), m)))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    scn = load(SCENARIO)
    scn.duration = 0.5
    log = tmp_path_factory.mktemp("bus") / "run.mcap"
    listener = Listener()
    run_deterministic(scn, "impedance", log, extra=(listener,))
    return log, listener


def test_every_frame_on_the_bus_is_in_the_log_at_its_bus_time(run):
    log, listener = run
    messages, _ = read_log(log)
    logged = bus_report.frames(messages)
    seen = [(t, m) for t, m in listener.frames]
    assert len(logged) > 5000                       # ~7 frames per 1 ms cycle
    # the frames of the run's last 100 us are still on their way to the recorder (the pub/sub hop) when it ends
    tail = [t for t, _ in seen[len(logged):]]
    assert len(tail) <= 2 and all(t > seen[-1][0] - 200_000 for t in tail)
    for f, (t, m) in zip(logged, seen):
        assert (f.arbitration_id, f.is_remote_frame, bytes(f.data), f.dlc) == (
            m.arbitration_id, m.is_remote_frame, bytes(m.data), m.dlc)
        assert round(f.timestamp * 1e9) == t
    kinds = bus_report.census(logged)
    assert 0 <= kinds[("SYNC", None)] - kinds[("TPDO1", 1)] <= 1 and kinds[("TPDO1", 1)] > 400 and kinds[("RPDO1", 1)] > 0
    assert any(line.endswith("(0 missing)") for line in bus_report.census_lines(messages))


def test_the_bus_channel_decodes_as_can_msgs_frame_with_the_schema_in_the_file(run):
    log, _ = run
    with open(log, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=["nancy/wrist/can/can0/frames"]):
            assert schema.name == "can_msgs/msg/Frame" and schema.encoding == "ros2msg"
            frame = generate_dynamic(schema.name, schema.data.decode())[schema.name](message.data)
            assert frame.header.frame_id == "can0"
            assert frame.header.stamp.sec * 1_000_000_000 + frame.header.stamp.nanosec == message.publish_time
            break
        else:
            pytest.fail("no CAN channel in the log")


@pytest.mark.parametrize("suffix", bus_report.CAN_SUFFIXES)
def test_exports_read_back_through_python_can_with_every_frame(run, tmp_path, suffix):
    log, _ = run
    fr = bus_report.frames(read_log(log)[0])
    out = tmp_path / f"bus{suffix}"
    assert bus_report.export_can(fr, out) == len(fr)
    back = list(can.LogReader(str(out)))
    assert len(back) == len(fr)
    for a, b in zip(fr, back):
        assert (a.arbitration_id, a.is_remote_frame, a.is_extended_id) == (b.arbitration_id, b.is_remote_frame, b.is_extended_id)
        assert a.is_remote_frame or bytes(a.data) == bytes(b.data)
        assert abs(a.timestamp - b.timestamp) < 2e-6 or suffix == ".asc"   # ASC is relative to its start
    with pytest.raises(ValueError, match="CAN exports are"):
        bus_report.export_can(fr, tmp_path / "bus.txt")


def test_rig_log_info_names_the_ft_boards_frames_from_the_logs_own_scenario(run, capsys):
    from rig.cli import main
    log, _ = run
    assert main(["log", "info", str(log)]) == 0
    out = capsys.readouterr().out
    fr = bus_report.frames(read_log(log)[0])
    first = load(SCENARIO).driver.ft.base_id << 4     # NETCANOEM: (base << 4) | opcode
    n_a = sum(f.arbitration_id == first for f in fr)
    n_b = sum(f.arbitration_id == first | 1 for f in fr)
    assert n_b > 400 and 0 <= n_a - 2 * n_b <= 2      # READ_SG and the first reply frame share an identifier
    assert f"{n_a:>8}  ATI READ_SG, SG frame 1 (0x{first:03X})\n" in out
    assert f"{n_b:>8}  ATI SG frame 2 (0x{first | 1:03X})\n" in out
    assert f"  0x{first:03X}\n" not in out


def test_a_frame_outside_canopen_and_the_boards_ids_keeps_its_number():
    from devices.ati import FtBoard
    names = FtBoard(protocol="netft").frame_names()
    assert sorted(names) == list(range(0x7F0, 0x7F7))
    assert bus_report.service(0x7F5, names=names) == ("ATI Net F/T short data 1 (0x7F5)", None)
    assert bus_report.service(0x7F5) == ("0x7F5", None)
    assert bus_report.service(0x181, names=names) == ("TPDO1", 1)
