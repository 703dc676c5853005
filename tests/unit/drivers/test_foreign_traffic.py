"""Another master on the bus (CAN has no sender address): every NMT, SYNC, SDO or RxPDO frame to the driver's nodes
from someone else, a TxPDO more often than the SYNCs that trigger it, a boot-up nobody asked for and the driver's own
heartbeat id from another node are events, and by default the safe state with the drive's power stage off in the
end; nothing re-arms the drive without an operator's acknowledgement (docs/safety.md)."""
from __future__ import annotations

import struct

import can
import pytest

from core import msgs, topics
from core.component import Component
from devices import epos2 as E
from tests.unit.drivers.test_driver_nodes import _first, axis, run, sine

T_SPOOF = int(1.0e9)

# name -> (COB-ID, data, the driver's event)
STRANGERS = {
    "nmt_stop": (0x000, bytes([E.NMT_STOP, 1]), "foreign_nmt"),
    "nmt_preop_all": (0x000, bytes([E.NMT_PREOP, 0]), "foreign_nmt"),
    "nmt_reset": (0x000, bytes([E.NMT_RESET_NODE, 1]), "foreign_nmt"),
    "sync": (0x080, b"", "foreign_sync"),
    "sdo_write_following_error": (0x601, bytes([0x23, 0x65, 0x60, 0, 1, 0, 0, 0]), "foreign_sdo"),
    "rxpdo_controlword_0": (0x201, bytes(6), "foreign_pdo"),
    "txpdo1_at_1_rad": (0x181, struct.pack("<Hih", 0x0637, round(1.0 * axis(1).qc_per_rad), 0), "foreign_tpdo"),
    "boot_up": (0x701, bytes([0]), "node_rebooted"),
    "driver_heartbeat_id": (0x77F, bytes([E.NMT_STATE_OPERATIONAL]), "foreign_master"),
}


def _stranger(frame_id, data, at_ns=T_SPOOF):
    def hook(ex, bench, drv, cmd):
        port = ex.can("can0", node="stranger")
        ex.call_at(at_ns, lambda: port.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)))
        trace = []
        ex.call_every(1_000_000, lambda: trace.append((ex.now_ns(), bench.drives[1].state, bench.drives[1].current)))
        hook.trace = trace
    return hook


@pytest.mark.parametrize("name", STRANGERS)
def test_a_frame_only_the_master_may_send_from_someone_else_ends_in_the_safe_state(name):
    frame_id, data, code = STRANGERS[name]
    hook = _stranger(frame_id, data)
    ex, bench, drv, cmd = run([axis(1)], sine(0.1, 0.5, 0.3), 2.0, hook=hook)
    t_detect = _first(cmd, code, T_SPOOF)
    assert 0 <= t_detect - T_SPOOF <= 2_000_000           # the frame itself (a TxPDO surplus: the next real one)
    assert drv.state == "safe" and drv.recoveries == 0    # the default policy waits for an acknowledgement
    # the power stage is off by the end, within the quick-stop ramp plus the SDO path for a node stopped by NMT
    t_off = next(t for t, s, _ in hook.trace if t >= t_detect and s in (E.SW_SWITCH_ON_DISABLED, E.SW_FAULT))
    assert (t_off - t_detect) / 1e6 <= 260
    assert all(s != E.SW_OPERATION_ENABLED and c == 0.0 for t, s, c in hook.trace if t >= t_off)
    assert not bench.drives[1].power_stage_on
    if code.startswith("foreign"):
        assert drv.foreign_frames >= 1 and "foreign traffic" in drv.safe_reason


def test_a_spoofed_txpdo_reaches_at_most_one_published_state():
    """The driver cannot tell which of two TxPDO1s in a cycle is the drive's: at most one published joint state carries
    the spoofed 1 rad, and it and every later one are flagged safe."""
    frame_id, data, _ = STRANGERS["txpdo1_at_1_rad"]
    ex, bench, drv, cmd = run([axis(1)], sine(0.1, 0.5, 0.3), 1.5, hook=_stranger(frame_id, data))
    states = [m for t, m in cmd.states["j1"] if t >= T_SPOOF]
    spoofed = [m for m in states if abs(m.position - 1.0) < 1e-3]
    assert len(spoofed) <= 1 and all(m.flags & msgs.FLAG_SAFE_STATE for m in spoofed)
    assert all(m.flags & msgs.FLAG_SAFE_STATE for m in states[2:])


def test_reported_only_foreign_traffic_is_said_at_start_and_the_run_goes_on():
    frame_id, data, _ = STRANGERS["sync"]
    ex, bench, drv, cmd = run([axis(1)], sine(0.1, 0.5, 0.3), 1.5, hook=_stranger(frame_id, data),
                              foreign_traffic="report")
    assert "foreign_traffic_reported" in cmd.codes() and "foreign_sync" in cmd.codes()
    # the second SYNC made the drive send a second TxPDO pair: a TxPDO surplus as well
    assert drv.state == "running" and cmd.codes().count("foreign_sync") == 1 and 2 <= drv.foreign_frames <= 3
    with pytest.raises(ValueError, match="foreign_traffic 'ignore' is not one of safe, report"):
        run([axis(1)], sine(), 0.1, foreign_traffic="ignore")


class Operator(Component):
    """Acknowledges the driver's safe state at `t_s`."""
    name = "operator"

    def __init__(self, t_s):
        self.t_ns = int(t_s * 1e9)

    def setup(self, ctx):
        ctx.call_at(self.t_ns, lambda: ctx.publish(ctx.key(topics.ACKNOWLEDGE), msgs.Acknowledge(text="checked")))


@pytest.mark.parametrize("policy", ["acknowledge", "never"])
def test_after_a_drive_fault_only_an_acknowledgement_re_arms_the_drive(policy):
    """A drive fault: safe state; with the default policy the driver waits (a second and a half: still safe, the drive
    in fault) until an operator acknowledges, then fault-resets, re-enables and takes commands again; with "never" the
    acknowledgement is refused."""
    t_fault, t_ack = int(1.0e9), 2.5
    trace = []

    def hook(ex, bench, drv, cmd):
        ex.call_at(t_fault, bench.drives[1].overcurrent)
        ex.add(Operator(t_ack))
        ex.call_every(10_000_000, lambda: trace.append((ex.now_ns(), drv.state, bench.drives[1].state)))
    ex, bench, drv, cmd = run([axis(1)], sine(0.1, 0.5, 0.3), 4.0, hook=hook, recover=policy)
    waiting = [(s, d) for t, s, d in trace if t_fault + 0.1e9 <= t < t_ack * 1e9]
    assert len(waiting) >= 140 and set(waiting) == {("safe", E.SW_FAULT)}
    if policy == "acknowledge":
        assert "acknowledge_needed" in cmd.codes() and "acknowledged" in cmd.codes()
        assert _first(cmd, "ready", int(t_ack * 1e9)) - t_ack * 1e9 < 1.0e9
        assert drv.state == "running" and drv.recoveries == 1 and bench.drives[1].state == E.SW_OPERATION_ENABLED
    else:
        assert "acknowledge_ignored" in cmd.codes() and drv.state == "safe" and drv.recoveries == 0


def test_a_foreign_nmt_stop_during_an_automatic_recovery_stops_it():
    """recover = "auto" brings a faulted drive back by itself, but not when another master speaks meanwhile."""
    t_fault = int(1.0e9)

    def hook(ex, bench, drv, cmd):
        ex.call_at(t_fault, bench.drives[1].overcurrent)
        _stranger(0x000, bytes([E.NMT_STOP, 1]), at_ns=t_fault + 100_000_000)(ex, bench, drv, cmd)
    ex, bench, drv, cmd = run([axis(1)], sine(0.1, 0.5, 0.3), 2.5, hook=hook, recover="auto")
    assert "foreign_nmt" in cmd.codes() and drv.recoveries == 0 and drv.state == "safe"
    assert not bench.drives[1].power_stage_on


class PeerGone(Component):
    """The rig's runner saying that a process left (its zenoh liveliness token went) at `t_s`."""
    name = "peers"

    def __init__(self, process, t_s):
        self.process, self.t_ns = process, int(t_s * 1e9)

    def setup(self, ctx):
        ctx.call_at(self.t_ns, lambda: ctx.publish(ctx.key(topics.PEER, process=self.process),
                                                   msgs.Peer(process=self.process, alive=False)))


@pytest.mark.parametrize("process, code", [("controller", "controller_lost"),
                                           ("sim+controller+human+driver", "controller_lost"),
                                           ("rig", "router_lost"),   # the driver's own process: its router link
                                           ("human", None)])
def test_the_controllers_process_leaving_or_the_router_link_stops_the_drive_at_once(process, code):
    """Across processes the commands' absence shows only after command_timeout_s; the controller's zenoh session
    closing shows at once (tests/system/test_fault_campaign.py measures it through zenoh). The driver's own process's
    token going is its router link lost, named so (tests/system/test_rig.py: the router stopped)."""
    t_gone = int(1.0e9)
    ex, bench, drv, cmd = run([axis(1)], sine(0.1, 0.5, 0.3), 1.5,
                              hook=lambda ex, bench, drv, cmd: ex.add(PeerGone(process, 1.0)))
    codes = cmd.codes()
    if code:
        assert _first(cmd, code, t_gone) - t_gone <= 1_000_000   # within the cycle (the message hop)
        assert drv.state == "safe" and drv.safe_reason == code.replace("_", " ") and not bench.drives[1].power_stage_on
        other = "router_lost" if code == "controller_lost" else "controller_lost"
        assert other not in codes
    else:
        assert "controller_lost" not in codes and "router_lost" not in codes and drv.state == "running"


@pytest.mark.parametrize("phase_ms", [0, 1, 2])
def test_txpdos_still_on_their_way_at_a_recovery_are_not_taken_for_another_sender(phase_ms):
    """The drive's TxPDOs reach the driver in bursts, every third cycle (an emulator behind on a loaded host, a slow
    adapter): at any moment one to three SYNCs are unanswered. The controller stops, the driver is safe (controller
    lost), an operator acknowledges: the recovery's NMT start must keep those SYNCs in hand, or their TxPDOs count
    as a second sender's and the recovery ends in a foreign-traffic safe state (which it did in the split placement,
    `rig acknowledge` on a slow host). The node's TxPDO1 may be one or two cycles away when the recovery starts."""
    t_lag, t_quiet, t_ack = int(0.6e9), 1.0, 1.6 + phase_ms * 1e-3   # the recovery at each phase of the bursts
    burst_ns = 3_000_000
    law = sine(0.1, 0.5, 0.3)

    def commands(joint, t, m):   # none from t_quiet until the acknowledgement
        return None if t_quiet <= t < t_ack else law(joint, t, m)

    def hook(ex, bench, drv, cmd):
        def lag():
            drive = bench.drives[1]
            send = drive.port.send

            def late(msg):
                if msg.arbitration_id in (E.COB_TPDO1 + 1, E.COB_TPDO2 + 1):   # out at the next burst
                    ex.call_at((ex.now_ns() // burst_ns + 1) * burst_ns + 500_000, lambda: send(msg))
                else:
                    send(msg)
            drive.port.send = late
        ex.call_at(t_lag, lag)
        ex.add(Operator(t_ack))
    ex, bench, drv, cmd = run([axis(1)], commands, 3.0, hook=hook)
    codes = cmd.codes()
    assert ("command_timeout" in codes or "controller_lost" in codes) and "acknowledged" in codes, codes
    assert not [c for c in codes if c.startswith("foreign")], codes
    assert _first(cmd, "ready", int(t_ack * 1e9)) - t_ack * 1e9 < 1.0e9
    assert drv.state == "running" and drv.recoveries == 1 and bench.drives[1].state == E.SW_OPERATION_ENABLED


RECOVERY_CAUSES = ["drive_fault", "silent_controller", *STRANGERS]


@pytest.mark.parametrize("cause", RECOVERY_CAUSES)
def test_after_any_safe_state_and_an_acknowledgement_the_drive_follows_the_commands_again(cause):
    """Each way into the safe state (a drive fault, a silent controller, every frame only the master may send), then
    an operator's acknowledgement: the driver recovers once, and over the last second the axis follows the commanded
    sine as before the fault (within 5 mrad of the driver's set-point). A stranger's NMT reset used to leave the
    recovery waiting for ever for a node the reset had made silent (its heartbeat off); a stranger's SDO write (a
    1 qc following-error limit) outlived the recovery, and the drive faulted again at once: a node another SDO client
    spoke to is now reset and configured afresh."""
    t_fault, t_ack, t_end = 1.0, 2.5, 4.5
    law = sine(0.1, 0.5, 0.3)

    def commands(joint, t, m):
        return None if cause == "silent_controller" and t_fault <= t < t_fault + 0.5 else law(joint, t, m)
    trace = []

    def hook(ex, bench, drv, cmd):
        if cause == "drive_fault":
            ex.call_at(int(t_fault * 1e9), bench.drives[1].overcurrent)
        elif cause in STRANGERS:
            _stranger(*STRANGERS[cause][:2], at_ns=int(t_fault * 1e9))(ex, bench, drv, cmd)
        ex.add(Operator(t_ack))
        ax = drv.axes[0]
        ex.call_every(1_000_000, lambda: trace.append((ex.now_ns(), bench.plants[1].q, ax.target_qc / ax.cfg.qc_per_rad)))
    ex, bench, drv, cmd = run([axis(1)], commands, t_end, hook=hook)
    assert "acknowledged" in cmd.codes() and drv.recoveries == 1, cmd.codes()
    assert drv.state == "running" and bench.drives[1].state == E.SW_OPERATION_ENABLED
    late = [(q, target) for t, q, target in trace if t > (t_end - 1.0) * 1e9]
    assert len(late) >= 990 and max(abs(q - target) for q, target in late) < 5e-3
    assert max(abs(target) for _, target in late) > 0.05   # and it does move: the sine's 0.1 rad
