"""Placement: which components share an OS process in the real-time executor (docs/architecture.md §3).

The component code is the same in every placement; a process hosts any set of them in one `RealtimeRunner`
(in-process messages and CAN frames, no sockets, no copies) and talks to the other processes over zenoh.

* `fastloop` (default): sim, controller and driver, the 1 kHz loop, in one process with the CAN segment model
  in-process, and the human emulator with them (its messages at 1 kHz cost the loop more over zenoh than its
  work does in the process, and there it runs on model time: docs/benchmarks.md); the recorder runs beside it
  and gets its messages in batches every `batch` s (one zenoh sample instead of ~10 per millisecond). On
  hardware: controller and driver in one process on the real bus.
* `split`: one process per component and the CAN hub between sim and driver: the design card's picture, the one
  for components across hosts or containers, and the one whose every message and frame crosses a socket
  (on 2 cores it does not keep 1 kHz: `./run bench`).
* any grouping, written as groups of components separated by "/", the components of a group by ",":
  `sim,driver/controller` hosts the world and the driver together (the CAN segment in their process) and the
  controller, the recorder and the human emulator each alone. A component the spec does not name runs alone; one
  the run does not have (the sim of a hardware run, the human of an arm case) is left out.

A process a group made exports its messages in batches (every `[realtime] batch` s) when it holds every
fast-loop component of the run: nobody outside it then needs them within the cycle. A component left alone (every
one of `split`) sends each message at once.
"""
from __future__ import annotations

from dataclasses import dataclass

from core.topics import VIEW_S

COMPONENTS = ("recorder", "sim", "controller", "human", "driver")   # start order; the driver last
HARDWARE_COMPONENTS = ("recorder", "controller", "driver")
PLACEMENTS = ("fastloop", "split")
FAST_LOOP = ("sim", "controller", "driver")
FASTLOOP = FAST_LOOP + ("human",)   # the fastloop placement's process: the loop and the person who pushes it
GROUP_SEP = "/"     # between the processes of a placement spec; "," between the components of one


def groups(placement: str) -> tuple[tuple[str, ...], ...]:
    """The component groups a placement names: () for split, FASTLOOP for fastloop, else the spec's groups
    ("sim,driver/controller" -> (("sim", "driver"), ("controller",))). Raises ValueError on a bad spec."""
    if placement == "split":
        return ()
    if placement == "fastloop":
        return (FASTLOOP,)
    known = f"{', '.join(PLACEMENTS)} nor groups of the components {', '.join(COMPONENTS)} (sim,driver{GROUP_SEP}controller)"
    if not isinstance(placement, str) or not placement.strip():
        raise ValueError(f"placement {placement!r} is not one of {known}")
    out, seen = [], set()
    for part in placement.split(GROUP_SEP):
        group = tuple(n.strip() for n in part.split(","))
        bad = [n for n in group if n not in COMPONENTS]
        if bad and GROUP_SEP not in placement and "," not in placement:
            raise ValueError(f"placement {placement!r} is not one of {known}")
        if bad:
            raise ValueError(f"placement {placement!r}: {', '.join(repr(n) for n in bad)} is not a component "
                             f"({', '.join(COMPONENTS)})")
        twice = sorted(seen.intersection(group)) or sorted({n for n in group if group.count(n) > 1})
        if twice:
            raise ValueError(f"placement {placement!r}: {', '.join(twice)} in more than one place")
        seen.update(group)
        out.append(group)
    return tuple(out)


@dataclass
class RealtimeConfig:
    """`[realtime]` of a scenario: the placement and the bounds that make a real-time run valid."""
    placement: str = "fastloop"      # fastloop, split, or processes like "sim,driver/controller" (docs/architecture.md §3)
    batch: float = 0.02              # s: side consumers get the fast loop's messages this often
    view: float = VIEW_S             # s: a plain zenoh subscriber gets each batched key's latest message this often
    lead: float = 0.01               # s the whole fast loop's process may run ahead of the wall clock, 0 .. batch
    spin: float = 0.0                # s: the loop's process polls, not sleeps, for waits up to this (0: off; pinned, not SCHED_FIFO)
    overrun: float | None = None     # s of lateness that makes a control cycle missed (default: one control period)
    max_missed: float = 0.01         # fraction of missed control cycles above which the run is invalid

    def __post_init__(self):
        groups(self.placement)
        if not 0 <= self.batch <= 1.0:
            raise ValueError(f"batch {self.batch} s is outside 0 .. 1 s")
        if not 0.001 <= self.view <= 10.0:
            raise ValueError(f"view {self.view} s is outside 0.001 .. 10 s")
        if not 0 <= self.spin <= 0.005:
            raise ValueError(f"spin {self.spin} s is outside 0 .. 5 ms")
        if not 0 <= self.lead <= self.batch:
            raise ValueError(f"lead {self.lead} s is outside 0 .. batch ({self.batch:g} s): the loop may run ahead of "
                             f"the wall clock only by what its side consumers cannot see")
        if self.overrun is not None and not 0 < self.overrun <= 1.0:
            raise ValueError(f"overrun {self.overrun} s is outside 0 .. 1 s")
        if not 0 <= self.max_missed < 1:
            raise ValueError(f"max_missed {self.max_missed} is a fraction in 0 .. 1")


def spin_refusal(cfg: RealtimeConfig, where, fifo: bool) -> str | None:
    """Why a run may not start with this spin and priority (None: it may): a loop that polls never sleeps, and the
    kernel's RT throttling stops a SCHED_FIFO task that never sleeps for 50 ms every second."""
    if cfg.spin and fifo:
        return (f"{where}: [realtime] spin {cfg.spin:g} s under SCHED_FIFO: a loop that polls never sleeps, and the "
                f"kernel's RT throttling stops it 50 ms every second; pin it at normal priority (--pin without "
                f"--rt-priority), or set spin = 0")
    return None


@dataclass(frozen=True)
class Process:
    """One OS process of a placement: its components (in start order) and how it exports messages."""
    components: tuple[str, ...]
    batch_s: float = 0.0

    @property
    def name(self) -> str:
        return "+".join(self.components)

    @property
    def in_process_can(self) -> bool:
        """The world and the driver share the process: the CAN segment is modelled in it (no hub)."""
        return "sim" in self.components and "driver" in self.components

    @property
    def runs_ahead(self) -> bool:
        """Its events may run up to `[realtime] lead` before their time: it models the CAN segment and exports in
        batches (it holds the whole fast loop), so nothing outside it sees the loop finer than a batch. A process
        whose messages another one answers within the cycle (a partial group) keeps to the wall clock."""
        return self.in_process_can and self.batch_s > 0


def processes(components: tuple[str, ...], cfg: RealtimeConfig, placement: str | None = None) -> list[Process]:
    """The processes of a run, in start order (the recorder first, the driver's last), for the scenario's set of
    components (rig/launcher.py `services_for` or `hardware_services`), grouped as the placement says."""
    spec = groups(placement or cfg.placement)
    members: list[tuple[str, ...]] = []
    grouped: set[tuple[str, ...]] = set()     # the processes a group of the spec made (not a component left alone)
    for c in components:
        group = next((g for g in spec if c in g), None)
        m = tuple(n for n in components if n in (group or (c,)))   # a process's components in start order
        if m not in members:
            members.append(m)
            if group is not None:
                grouped.add(m)
    members.sort(key=lambda m: "driver" in m)   # the driver's process last: it starts the cycle
    fast = {c for c in components if c in FAST_LOOP}
    return [Process(m, batch_s=cfg.batch if m in grouped and fast and fast <= set(m) else 0.0) for m in members]


def needs_hub(procs: list[Process]) -> bool:
    """A CAN hub process is needed when a process on the virtual bus does not hold the whole bus."""
    on_bus = [p for p in procs if {"sim", "driver"} & set(p.components)]
    return bool(on_bus) and not any(p.in_process_can for p in on_bus)


def services_for(scn) -> tuple[str, ...]:
    """The components of a scenario on the simulated bus, in start order; an arm case has no human emulator (its
    limb and intention are the case's environment, inside sim). The deterministic executor runs the same set."""
    return tuple(n for n in COMPONENTS if not (scn.arm is not None and n == "human"))


def hardware_services(scn) -> tuple[str, ...]:
    """The components for a real bus: no simulated world, no human emulator (the human is real)."""
    if scn.bus.interface == "rigcan":
        raise ValueError(f"{scn.path}: a run on hardware needs a real CAN interface in [bus] (socketcan, pcan, "
                         f"kvaser, ...), not the rig's virtual 'rigcan'")
    return HARDWARE_COMPONENTS
