"""Every key expression of the rig, defined once (docs/architecture.md §6). All live under `nancy/<rig_id>/`."""
from __future__ import annotations

from dataclasses import dataclass

from core import msgs

ROOT = "nancy"


@dataclass(frozen=True)
class Topic:
    suffix: str
    msgtype: msgs.MsgType


JOINT_STATE = Topic("joint/{joint}/state", msgs.JointState)
WRENCH = Topic("wrench/{sensor}", msgs.Wrench)
FT_BIAS = Topic("wrench/{sensor}/bias", msgs.BiasRequest)
COMMAND = Topic("command/{joint}", msgs.JointCommand)
CONTROLLER_STATE = Topic("controller/state", msgs.ControllerState)
HUMAN_INTENT = Topic("human/intent", msgs.HumanIntent)
HUMAN_FEEL = Topic("human/feel", msgs.HumanFeel)
TRUTH = Topic("truth/{joint}", msgs.Truth)
EVENTS = Topic("events/{source}", msgs.Event)
DRIVER_STATUS = Topic("driver/status", msgs.DriverStatus)
ACKNOWLEDGE = Topic("driver/acknowledge", msgs.Acknowledge)
PEER = Topic("alive/{process}", msgs.Peer)   # the liveliness tokens' keys (core/transport.py)
CAN_STATS = Topic("can/stats", msgs.CanStats)
CAN_FRAMES = Topic("can/{channel}/frames", msgs.CanFrame)
CLOCK = Topic("clock", msgs.Clock)
STUDY = Topic("study/{study}/{case}", msgs.TrialSample)
ARM_TRUTH = Topic("truth/{arm}/state", msgs.ArmTruth)
ARM_CONTROLLER = Topic("controller/arm", msgs.ArmControllerState)
TRIAL = Topic("experiment/trial", msgs.TrialStart)
EXECUTOR = Topic("executor/{process}", msgs.ExecutorStats)

ALL = (JOINT_STATE, WRENCH, FT_BIAS, COMMAND, CONTROLLER_STATE, HUMAN_INTENT, HUMAN_FEEL, TRUTH, EVENTS, DRIVER_STATUS, ACKNOWLEDGE, PEER, CAN_STATS, CAN_FRAMES, CLOCK, STUDY,
       ARM_TRUTH, ARM_CONTROLLER, TRIAL, EXECUTOR)


def key(rig_id: str, topic: Topic, **names: str) -> str:
    """Full key expression, e.g. key('demo', JOINT_STATE, joint='wrist') -> 'nancy/demo/joint/wrist/state'."""
    return f"{ROOT}/{rig_id}/" + topic.suffix.format(**names)


def everything(rig_id: str) -> str:
    return f"{ROOT}/{rig_id}/**"


_MSGTYPE_CACHE: dict[str, msgs.MsgType] = {}


def msgtype_for_key(keyexpr: str) -> msgs.MsgType:
    """The message type carried on a concrete key (raises KeyError for a key outside the rig's tree)."""
    hit = _MSGTYPE_CACHE.get(keyexpr)
    if hit is not None:
        return hit
    t = _msgtype_for_key(keyexpr)
    if len(_MSGTYPE_CACHE) < 4096:   # keys come from the rig's own few topics; a flood of strangers' keys is not kept
        _MSGTYPE_CACHE[keyexpr] = t
    return t


def _msgtype_for_key(keyexpr: str) -> msgs.MsgType:
    parts = keyexpr.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeyError(keyexpr)
    rest = parts[2:]
    for t in ALL:
        pattern = t.suffix.split("/")
        if len(pattern) == len(rest) and all(p.startswith("{") or p == r for p, r in zip(pattern, rest)):
            return t.msgtype
    raise KeyError(keyexpr)


VIEW_S = 0.1   # s between a batching process's latest-message copies on each of its keys: plain zenoh subscribers
               # see every key at 10 Hz (executors/realtime.py; `[realtime] view`)


def batch_key(rig_id: str, process: str) -> str:
    """Where a process publishes its batched messages (core/transport.py `encode_batch`). The `@batch` chunk is
    verbatim in zenoh: `nancy/<rig_id>/**` does not match it, so per-message subscribers never see batches."""
    return f"{ROOT}/{rig_id}/@batch/{process}"


def batches(rig_id: str) -> str:
    return f"{ROOT}/{rig_id}/@batch/*"
