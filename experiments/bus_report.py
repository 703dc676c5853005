"""The CAN bus in a log (can/<channel>/frames, ROS 2 can_msgs/msg/Frame): the frames as python-can messages, a
CANopen census by service and node (CiA 301's predefined connection set: function code = COB-ID >> 7), the drop
check against the driver's count, and exports through python-can's own writers (candump log, Vector ASC and BLF,
CSV) and any topic to CSV."""
from __future__ import annotations

import csv
import json
from collections import Counter
from pathlib import Path

import can

from core import msgs, topics
from core.mcaplog import LogMessage

# CiA 301 function codes (COB-ID >> 7) of the predefined connection set
FUNCTIONS = {0x0: "NMT", 0x1: "SYNC/EMCY", 0x2: "TIME", 0x3: "TPDO1", 0x4: "RPDO1", 0x5: "TPDO2", 0x6: "RPDO2",
             0x7: "TPDO3", 0x8: "RPDO3", 0x9: "TPDO4", 0xA: "RPDO4", 0xB: "SDO tx", 0xC: "SDO rx", 0xE: "NMT error control"}
CAN_SUFFIXES = (".log", ".asc", ".blf", ".csv")


def is_frames_key(key: str) -> bool:
    try:
        return topics.msgtype_for_key(key) is msgs.CanFrame
    except KeyError:
        return False


def frames(messages: list[LogMessage]) -> list[can.Message]:
    """The log's CAN frames in file order, as python-can messages stamped with their bus time (s)."""
    out = []
    for m in messages:
        if not is_frames_key(m.topic):
            continue
        f = msgs.CanFrame.decode(m.data)
        out.append(can.Message(timestamp=f.stamp_ns / 1e9, arbitration_id=f.id, is_extended_id=f.is_extended,
                               is_remote_frame=f.is_rtr, is_error_frame=f.is_error, dlc=f.dlc,
                               data=None if f.is_rtr else f.data, channel=f.frame_id))
    return out


def service(cob: int, extended: bool = False, names: dict | None = None) -> tuple[str, int | None]:
    """(CANopen service, node id) of a frame, by CiA 301's predefined connection set; an identifier in `names` (the
    F/T board's, `FtBoard.frame_names`) by its name there; others by their id."""
    if extended:
        return "extended", None
    if names and cob in names:
        return f"ATI {names[cob]} (0x{cob:03X})", None
    fn, node = cob >> 7, cob & 0x7F
    if cob == 0x000:
        return "NMT", None
    if cob == 0x080:
        return "SYNC", None
    if fn == 0x1 and node:
        return "EMCY", node
    if fn != 0x0 and fn in FUNCTIONS and node:
        return FUNCTIONS[fn], node
    return f"0x{cob:03X}", None     # outside the predefined set and not a known board's


def census(frames_: list[can.Message], names: dict | None = None) -> Counter:
    """Frames per (service, node); `names`: as `service`."""
    return Counter(service(f.arbitration_id, f.is_extended_id, names) for f in frames_)


def census_lines(messages: list[LogMessage], names: dict | None = None) -> list[str]:
    """`rig log info`'s CAN part: frames by service and node (`names`: the F/T board's identifiers, as `service`),
    and whether the log holds every frame the driver published (its last driver/status count against the frames
    logged up to that status)."""
    fr = frames(messages)
    if not fr:
        return []
    lines = [f"  CAN: {len(fr)} frames over {fr[-1].timestamp - fr[0].timestamp:.3f} s"]
    for (name, node), n in sorted(census(fr, names).items(), key=lambda kv: (-kv[1], kv[0][0])):
        lines.append(f"    {n:>8}  {name}{'' if node is None else f' node {node}'}")
    status = [(i, m) for i, m in enumerate(messages) if m.topic.endswith("/driver/status")]
    if status:
        i_last, last = status[-1]
        published = last.decode().bus_frames
        logged = sum(1 for m in messages[:i_last] if is_frames_key(m.topic))
        if published:
            lines.append(f"    frames the driver published by its last status: {published}, in the log by then: "
                         f"{logged} ({published - logged} missing)")
    return lines


def export_can(frames_: list[can.Message], path: Path) -> int:
    """The frames into `path` with python-can's writer for its suffix (.log candump, .asc, .blf, .csv)."""
    path = Path(path)
    if path.suffix not in CAN_SUFFIXES:
        raise ValueError(f"{path}: CAN exports are {', '.join(CAN_SUFFIXES)} (python-can's writers)")
    with can.Logger(str(path)) as writer:
        for f in frames_:
            writer.on_message_received(f)
    return len(frames_)


def export_topic_csv(messages: list[LogMessage], key: str, path: Path) -> int:
    """One topic's messages as CSV: log time, publish time and every field (lists as JSON)."""
    rows = [m for m in messages if m.topic == key]
    if not rows:
        known = sorted({m.topic for m in messages})
        raise ValueError(f"no messages on {key!r} (topics: {', '.join(known)})")
    mt = topics.msgtype_for_key(key)
    names = [n for n, _ in mt.fields]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["log_time_ns", "publish_time_ns"] + names)
        for m in rows:
            msg = mt.decode(m.data)
            values = []
            for n in names:
                v = getattr(msg, n)
                values.append(v.hex() if isinstance(v, bytes) else json.dumps(v) if isinstance(v, list) else v)
            w.writerow([m.log_time, m.publish_time] + values)
    return len(rows)
