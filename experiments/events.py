"""A log's events (core/msgs.py `Event`: level 0 info, 1 warning, 2 error), as `rig log info` and `rig run` read
them."""
from __future__ import annotations

from pathlib import Path

from core import topics
from core.mcaplog import read_log

LEVELS = ("info", "warning", "error")
_EVENTS = "/" + topics.EVENTS.suffix.split("{")[0]   # "/events/": a log's event keys hold it, whatever the rig id


def events(messages) -> list:
    """The decoded events of a log's messages, in log order."""
    return [m.decode() for m in messages if _EVENTS in m.topic]


def event_lines(messages, t0_ns: int | None = None) -> list[str]:
    """One line per (source, code): how many, the level, and the first one's time (s from `t0_ns`, default the
    first message's) and text; errors first, then warnings, then information."""
    evs = events(messages)
    if not evs:
        return ["events: none"]
    t0 = t0_ns if t0_ns is not None else min(m.log_time for m in messages)
    groups: dict[tuple, list] = {}
    for e in evs:
        groups.setdefault((e.source, e.code), []).append(e)
    order = sorted(groups.items(), key=lambda kv: (-max(e.level for e in kv[1]), kv[0]))
    serious = sum(1 for e in evs if e.level >= 1)
    out = [f"events: {len(evs)}, {serious} of them {'a warning or an error' if serious == 1 else 'warnings or errors'}"]
    for (source, code), es in order:
        first = es[0]
        level = LEVELS[min(max(e.level for e in es), len(LEVELS) - 1)]
        text = first.text if len(first.text) <= 110 else first.text[:107] + "..."
        at = f"{'first at' if len(es) > 1 else 'at'} {(first.stamp_ns - t0) / 1e9:.3f} s"
        out.append(f"  {len(es):>8}  {source} {code} ({level}), {at}: {text}")
    return out


def plant_instability(log: Path) -> str | None:
    """The simulated world's first `plant_unstable` event of a run (sim/plant.py `InstabilityWatch`: the plant
    diverged, and the world held it still), or None: past it the log's physics is not the plant's."""
    return first_instability(read_log(log)[0])


def first_instability(messages) -> str | None:
    """`plant_instability` of a log's messages already read."""
    return next((e.text for e in events(messages) if e.code == "plant_unstable"), None)
