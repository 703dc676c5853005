"""A log run again (docs/replay.md): the counterfactual re-run (the log's scenario, seed and person with another law or
other parameters, in the deterministic executor, compared side by side) and the controller regression (the log's
sensor stream fed open loop to a controller as the code is now, its commands against the recorded ones).

The scenario comes from the log's metadata (the scenario file's text, duration and seed: rig/assembly.py
`log_metadata`); the person is the recorded `human/intent` stream, replayed at its stamps (services/log_player.py),
or the human emulator again (`human="emulator"`).
"""
from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core import msgs, topics
from core.component import Component
from core.mcaplog import LogError, read_log, read_metadata
from rig.scenario import Scenario, ScenarioError, load
from services.log_player import Item, LogPlayer


def logged_scenario(log: Path) -> tuple[Scenario, dict]:
    """The log's scenario as it ran (its TOML with the recorded duration and seed) and the log's metadata."""
    meta = read_metadata(log)
    if not meta.get("scenario_toml"):
        raise LogError(f"{log}: no scenario in its metadata (recorded before logs carried it)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{meta.get('scenario', 'scenario')}.toml"
        path.write_text(meta["scenario_toml"])
        scn = load(path)
    scn.duration = float(meta.get("duration", scn.duration))
    scn.seed = int(meta.get("seed", scn.seed))
    return scn, meta


def scenario_of(log: Path) -> tuple[Scenario, str]:
    """The log's wrist scenario (`logged_scenario`) and its law."""
    scn, meta = logged_scenario(log)
    if scn.arm is not None:
        raise ScenarioError(f"{log}: re-runs and regressions are for the wrist's logs (an arm log's person is its case)")
    return scn, meta.get("law", scn.laws[0])


def set_params(scn: Scenario, law: str, assignments: list[str]) -> dict:
    """`name=value` assignments to the law's parameters ([controller.params.<law>]); unknown names are an error."""
    params = dict(scn.law_params.get(law, {}))
    for text in assignments:
        name, eq, value = text.partition("=")
        if not eq:
            raise ScenarioError(f"--set {text!r}: write name=value, e.g. gamma=0.1")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise ScenarioError(f"--set {text!r}: {value!r} is not a number") from None
    scn.law_params[law] = params
    try:
        scn.make_law(law)
    except TypeError as exc:
        raise ScenarioError(f"law {law}: {exc}") from None
    return params


def _intent_items(messages) -> list[Item]:
    key_suffix = "/" + topics.HUMAN_INTENT.suffix
    return [Item(m.publish_time, key=m.topic, payload=m.data) for m in messages if m.topic.endswith(key_suffix)]


def rerun(log: Path, out: Path, law: str | None = None, assignments: list[str] = (), human: str = "log",
          progress: bool = False) -> tuple[Path, Scenario, str]:
    """The log's run again with `law` (default: its own) and parameter changes; the new log's path."""
    from rig.assembly import run_deterministic
    from rig.placement import services_for
    scn, logged_law = scenario_of(log)
    law = law or logged_law
    if law not in scn.known_laws:
        raise ScenarioError(f"unknown law {law!r} (known: {', '.join(scn.known_laws)})")
    if assignments:
        set_params(scn, law, list(assignments))
    extra = ()
    if human == "log":
        messages, _ = read_log(log)
        plan = _intent_items(messages)
        if not plan:
            raise LogError(f"{log}: no human/intent messages to replay (use human='emulator')")
        extra = (LogPlayer(plan, start_ns=plan[0].t_ns),)   # the intentions at their own stamps
        scn_services = [n for n in services_for(scn) if n != "human"]
    elif human == "emulator":
        scn_services = list(services_for(scn))
    else:
        raise ValueError(f"human {human!r}: 'log' or 'emulator'")
    out.parent.mkdir(parents=True, exist_ok=True)
    run_deterministic(scn, law, out, progress=progress, extra=extra, services=scn_services)
    return out, scn, law


# -- the controller regression ----------------------------------------------------------------------------------
@dataclass
class Regression:
    law: str
    commands: int               # recorded commands compared
    answered: int               # of those, answered by the controller now
    rms: dict                   # field -> RMS difference
    max: dict                   # field -> max |difference|
    first_difference_ns: int | None   # source stamp of the first command that differs (None: none)

    def lines(self) -> list[str]:
        out = [f"controller regression, law {self.law}: {self.answered} of {self.commands} recorded commands answered"]
        for f in self.rms:
            out.append(f"  {f:<10} RMS difference {self.rms[f]:.6g}, max {self.max[f]:.6g}")
        out.append("  identical to the recording" if self.first_difference_ns is None else
                   f"  first difference at the state stamped {self.first_difference_ns / 1e9:.6f} s")
        return out


class _Commands(Component):
    name = "regression-sink"

    def __init__(self, key: str):
        self.key = key
        self.got: dict[int, msgs.JointCommand] = {}

    def setup(self, ctx):
        ctx.subscribe(self.key, lambda key, cmd: self.got.setdefault(cmd.source_stamp_ns, cmd))


def regress(log: Path, law: str | None = None, assignments: list[str] = ()) -> Regression:
    """Feed the log's joint states and wrenches (at their stamps) to a controller as the code is now; compare its
    commands with the recorded ones, answer for answer (by the state's stamp they answer)."""
    from executors.deterministic import DeterministicExecutor
    from services.controller import ControllerService
    scn, logged_law = scenario_of(log)
    law = law or logged_law
    if assignments:
        set_params(scn, law, list(assignments))
    joint, sensor = scn.driver.axis.joint, scn.driver.sensor
    k_state = topics.key(scn.rig_id, topics.JOINT_STATE, joint=joint)
    k_wrench = topics.key(scn.rig_id, topics.WRENCH, sensor=sensor)
    k_cmd = topics.key(scn.rig_id, topics.COMMAND, joint=joint)
    messages, _ = read_log(log)
    plan = [Item(m.publish_time, key=m.topic, payload=m.data) for m in messages if m.topic in (k_state, k_wrench)]
    recorded = {c.source_stamp_ns: c for c in (msgs.JointCommand.decode(m.data) for m in messages if m.topic == k_cmd)}
    if not plan or not recorded:
        raise LogError(f"{log}: no joint states, wrenches or commands of {joint!r} to compare")
    ex = DeterministicExecutor(scn.rig_id, seed=scn.seed, bitrate=scn.bus.bitrate, latency=scn.latency.message)
    sink = _Commands(k_cmd)
    ctl = ControllerService(scn.make_law(law), joint=joint, sensor=sensor, period_s=scn.period,
                            compute=scn.latency.controller)
    ex.add(sink, ctl, LogPlayer(plan, start_ns=plan[0].t_ns))
    ex.run(plan[-1].t_ns + int(0.01 * 1e9))
    fields = ("position", "velocity", "effort")
    diffs = {f: [] for f in fields}
    first = None
    for stamp in sorted(recorded):
        new = sink.got.get(stamp)
        if new is None:
            continue
        for f in fields:
            d = getattr(new, f) - getattr(recorded[stamp], f)
            diffs[f].append(d)
            if d != 0 and first is None:
                first = stamp
    n = len(diffs["position"])
    return Regression(law=law, commands=len(recorded), answered=n,
                      rms={f: float(math.sqrt(np.mean(np.square(v)))) if v else math.nan for f, v in diffs.items()},
                      max={f: float(np.max(np.abs(v))) if v else math.nan for f, v in diffs.items()},
                      first_difference_ns=first if n == len(recorded) or first is not None else min(
                          s for s in recorded if s not in sink.got))
