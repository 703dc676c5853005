"""Scenario files (TOML): plant, devices, human, controller laws and parameters, duration (docs/architecture.md §8).

`load` validates everything up front and raises ScenarioError with one line that names the file and the key.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from canbus.rigcan import parse_channel
from control import stability
from control.laws import LAWS, check_periodic_learning, make_law
from drivers.canopen_master import value_problem
from drivers.driver import AxisConfig, DriverConfig, check_config
from drivers.ft import FtConfig
from devices import epos2 as E
from sim.person import Person
from plants import INITIAL_Q
from plants.params import ARM_DRIVE, ParamError, WristParams, arm_joint_drive, with_overrides
from core.latency import LatencyConfig
from rig.placement import RealtimeConfig
from core.conventions import ARM_CONTROL_PERIOD_S, CONTROL_PERIOD_S


SCENARIOS_DIR = Path(__file__).parent / "scenarios"   # the shipped scenarios (also ./scenarios in the repository)
DEFAULT_SCENARIO = SCENARIOS_DIR / "wrist_point_to_point.toml"


class ScenarioError(ValueError):
    pass


def resolve(path_or_name: Path | str) -> Path:
    """A scenario file by path, or a shipped scenario by its name (`wrist_point_to_point`)."""
    path = Path(path_or_name)
    if path.is_file():
        return path
    shipped = SCENARIOS_DIR / (path.name if path.suffix == ".toml" else f"{path.name}.toml")
    if path.parent in (Path("."), Path("scenarios")) and shipped.is_file():
        return shipped
    known = ", ".join(sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml")))
    raise ScenarioError(f"scenario file {path} does not exist (shipped scenarios: {known})")


@dataclass
class BusConfig:
    interface: str = "rigcan"         # any python-can interface: rigcan, socketcan, pcan, kvaser, ...
    channel: str = "127.0.0.1:29536"  # rigcan: hub host:port; socketcan: vcan0 / can0
    bitrate: int = 1_000_000             # bit/s

    def open(self):
        """The python-can bus this configuration names (every process opens its CAN port this way)."""
        import can
        try:
            return can.Bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise ScenarioError(f"[bus] cannot open {self.interface} channel {self.channel!r} at "
                                f"{self.bitrate} bit/s: {exc}") from None


# The rig's F/T board at base id 0x02 (CAN ids 0x020-0x02F, free in CANopen's predefined set, below every PDO):
# its replies win arbitration over the TxPDOs and the exchange overlaps them. At the board's factory 0x7F
# (0x7F0-0x7FF) they queue behind the PDOs: on the wrist at 1 kHz the sensor set completed 803 us after SYNC
# (median), the command reached the driver 1003 us after its SYNC, every third or so landed after the next SYNC,
# and the drive's position demand held one millisecond and jumped two: the D term turned each such step into a
# +-1.6 A burst (docs/tuning.md §1). At 0x02 the set completes at 540 us and the command at 740 us.
RIG_FT_BASE_ID = 0x02


@dataclass
class ArmConfig:
    """The [arm] table: one of the thesis's arm cases (experiments/cases.py) on the rig, one EPOS2 per joint in
    current mode and the ATI sensor at the handle (sim/arm_world.py, services/arm_controller.py)."""
    case: str                            # an arm case of experiments/cases.py, e.g. ch3-free-rig
    trials: int | None = None            # None: the case's
    trial_s: float | None = None         # T, s (None: the case's)
    joints: list = field(default_factory=lambda: ["q1", "q2"])  # joint names, one per drive
    node_ids: list = field(default_factory=lambda: [1, 2])  # CANopen node ids, one per joint
    velocity: str = "observer"           # "observer" (model-based, from the encoder angles) or "filter"
    velocity_bandwidth: float = 30.0     # observer: rad/s; filter: low-pass cut-off in Hz (0: the drives' own)
    max_current: float = 10.0            # A per drive (EPOS2 70/10: 10 A continuous)
    position_limit: float = 3.0          # rad either way, beyond it the drive's software limit 0x607D faults it;
                                         # above the start pose's largest angle
    drive: dict = field(default_factory=dict)  # overrides of plants.params.ARM_DRIVE, e.g. {gear = {ratio = 33.0}}

    def __post_init__(self):
        from experiments import cases as arm_cases
        base = arm_cases.get(self.case)
        if self.trials is not None and self.trials < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}")
        if self.trial_s is not None and self.trial_s <= 0:
            raise ValueError(f"trial_s must be positive, got {self.trial_s}")
        if self.velocity not in ("observer", "filter"):
            raise ValueError(f"velocity must be observer or filter, got {self.velocity!r}")
        if not (self.velocity_bandwidth > 0 if self.velocity == "observer" else self.velocity_bandwidth >= 0):
            raise ValueError(f"velocity_bandwidth must be {'positive' if self.velocity == 'observer' else '>= 0'} for "
                             f"the {self.velocity}, got {self.velocity_bandwidth!r}")
        if len(self.joints) != len(self.node_ids) or len(set(self.node_ids)) != len(self.node_ids):
            raise ValueError(f"joints {self.joints} and node_ids {self.node_ids} must pair one distinct node per joint")
        self.arm_case = dataclasses.replace(base, trials=self.trials or base.trials, trial_s=self.trial_s or base.trial_s)
        start = max(abs(q) for q in INITIAL_Q[base.plant])
        if not start < self.position_limit < math.inf:
            raise ValueError(f"position_limit must be finite and above the start pose's largest |q| {start:.3f} rad "
                             f"(the drive would fault at enable), got {self.position_limit!r}")


@dataclass
class Scenario:
    name: str
    path: Path
    duration: float
    seed: int
    rig_id: str
    laws: list[str]
    law_params: dict
    plant: WristParams
    human: Person
    driver: DriverConfig
    bus: BusConfig
    period: float
    flush_interval: float
    zenoh_endpoint: str
    description: str = ""
    raw: dict = field(default_factory=dict)
    arm: ArmConfig | None = None
    arm_drive: WristParams | None = None   # the arm joints' motor, gear, encoder (sim.params.ARM_DRIVE + overrides)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    latency: LatencyConfig = field(default_factory=LatencyConfig)
    security: str | None = None   # [zenoh] security: the credentials directory (rig/security.py), None: no login

    @property
    def overrun_s(self) -> float:
        """Lateness that makes a control cycle of the real-time executor missed."""
        return self.realtime.overrun if self.realtime.overrun is not None else self.period

    def make_law(self, name: str):
        return make_law(name, **self.law_params.get(name, {}))

    @property
    def known_laws(self) -> tuple[str, ...]:
        return _known_laws(self.arm)


def _known_laws(arm: ArmConfig | None) -> tuple[str, ...]:
    """The laws a scenario can run: the wrist's (control.laws) or its arm case's."""
    return tuple(LAWS) if arm is None else arm.arm_case.laws


def write_arm_scenario(path: Path, case: str, laws, trials: int | None = None, trial_s: float | None = None,
                       seed: int = 0, name: str | None = None, extra: str = "") -> "Scenario":
    """Write and load the scenario file of one arm case on the rig at ARM_CONTROL_PERIOD_S (rig studies, bench, tests);
    `extra`: more TOML appended as it is."""
    lines = [f'name = "{name or path.stem}"', 'rig_id = "arm"', f"seed = {seed}", "[arm]", f'case = "{case}"']
    lines += [f"trials = {trials}"] * (trials is not None) + [f"trial_s = {trial_s}"] * (trial_s is not None)
    lines += ["[control]", f"period = {ARM_CONTROL_PERIOD_S}", "[controller]", "laws = [" + ", ".join(f'"{law}"' for law in laws) + "]",
              extra]
    path.write_text("\n".join(lines) + "\n")
    return load(path)


def _number_ok(value, kind: str) -> bool:
    if isinstance(value, bool):
        return kind == "bool"
    if kind == "int":
        return isinstance(value, int)
    if kind == "float":
        return isinstance(value, (int, float)) and math.isfinite(value)
    return True


def _field_problem(value, annotation: str) -> str | None:
    """What is wrong with a value for a field annotated `annotation` (None: nothing): the type, a NaN or an infinity."""
    kinds = [k.strip() for k in annotation.split("|")]
    if value is None:
        return None if "None" in kinds else "must be given (not none)"
    base = next((k for k in kinds if k != "None"), "")
    scalar = base.split("[")[0]
    if scalar in ("float", "int", "bool"):
        return None if _number_ok(value, scalar) else f"must be a finite {'number' if scalar == 'float' else scalar}, got {value!r}"
    if scalar == "str":
        return None if isinstance(value, str) else f"must be a string, got {value!r}"
    if scalar in ("list", "tuple") and isinstance(value, (list, tuple)):
        inner = base[len(scalar) + 1:-1].split(",")[0].strip() if "[" in base else ""
        for item in value:
            if isinstance(item, (int, float)) and (isinstance(item, bool) or not math.isfinite(item)) \
                    or inner in ("float", "int") and not _number_ok(item, inner):
                return f"holds {item!r}: every element must be a finite number"
    return None


def check_fields(obj, where: str, path: Path) -> None:
    """Every field of a configuration dataclass (and of those nested in it) has its declared type and, if a number,
    is finite: no NaN or infinity reaches a watchdog or a limit, no `true` stands for 1 (one ScenarioError line)."""
    for f in fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            check_fields(value, f"{where}.{f.name}", path)
            continue
        if isinstance(value, list) and value and dataclasses.is_dataclass(value[0]):
            for item in value:
                check_fields(item, where, path)
            continue
        problem = _field_problem(value, str(f.type))
        if problem:
            raise ScenarioError(f"{path}: [{where}] {f.name} {problem}")


def _positive(path: Path, where: str, **values) -> None:
    """Values a safety function or a loop needs above zero (0, negative: the function is off or the loop hangs)."""
    for key, v in values.items():
        if not v > 0:
            raise ScenarioError(f"{path}: [{where}] {key} must be positive, got {v!r}")


def _axis_section(arm, axes: list, i: int) -> str:
    """Where an axis's values come from, for messages: [driver.axis], [[driver.axes]] #i, or an [arm] joint."""
    if arm is not None:
        return f"arm, joint {arm.joints[i]}"
    return "driver.axis" if len(axes) == 1 else f"driver.axes #{i + 1}"


def _fits_drive(path: Path, where: str, ax, eds: str | None) -> None:
    """Every object the driver writes at boot from this axis's configuration fits the node's EDS (its range, its
    type): a value that does not is refused here, not as a failed boot."""
    od = E.load_od(ax.node_id, ax.eds or eds or E.EDS_PATH)
    for index, sub, value, keys in ax.settings():
        obj = od[index]
        problem = value_problem(obj[sub] if hasattr(obj, "subindices") else obj, value)
        if problem:
            raise ScenarioError(f"{path}: {where} {keys}: {problem}")


def _take(table: dict, cls, where: str, path: Path):
    known = {f.name for f in fields(cls)}
    bad = set(table) - known
    if bad:
        raise ScenarioError(f"{path}: unknown key(s) {', '.join(sorted(bad))} in [{where}] (known: {', '.join(sorted(known))})")
    try:
        obj = cls(**table)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{path}: [{where}] {exc}") from None
    check_fields(obj, where, path)
    return obj


def axis_from_plant(p: WristParams, overrides: dict) -> AxisConfig:
    """The driver's device constants come from the same plant values the simulation uses (one definition)."""
    base = dict(gear_ratio=p.gear.ratio, gear_efficiency=p.gear.efficiency, torque_constant=p.motor.torque_constant,
                counts_per_turn=p.encoder.counts_per_turn, continuous_current=p.motor.nominal_current,
                current_gains=E.current_gains(p.motor.inductance, p.motor.resistance, p.current_loop.bandwidth_hz),
                position_gains=E.position_gains(p.position_loop.kp, p.position_loop.ki, p.position_loop.kd,
                                                p.gear.ratio, p.torque_per_amp, p.position_loop.velocity_ff,
                                                p.position_loop.acceleration_ff),
                velocity_gains=E.velocity_gains(p.velocity_loop.kp, p.velocity_loop.ki, p.gear.ratio, p.torque_per_amp))
    base.update(overrides)
    return AxisConfig(**base)


TOP_LEVEL = frozenset({"name", "description", "duration", "seed", "rig_id", "control", "plant", "human", "controller",
                       "driver", "bus", "recorder", "zenoh", "arm", "realtime", "latency"})


def load(path: Path | str) -> Scenario:
    """Read and check a scenario file (or a shipped scenario by name); every error is one ScenarioError line."""
    path = resolve(path)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML ({exc})") from None
    bad = set(raw) - TOP_LEVEL
    if bad:
        raise ScenarioError(f"{path}: unknown top-level key(s) {', '.join(sorted(bad))}")
    arm, arm_drive = _arm(raw, path)
    for key, kind in (("duration", "float"), ("seed", "int")):
        if key in raw and not _number_ok(raw[key], kind):
            raise ScenarioError(f"{path}: {key} must be a finite {'number' if kind == 'float' else 'integer'}, "
                                f"got {raw[key]!r}")
    duration, seed = float(raw.get("duration", 10.0)), int(raw.get("seed", 0))
    if duration <= 0:
        raise ScenarioError(f"{path}: duration must be positive, got {duration}")
    plant = _overrides(WristParams(), raw.get("plant", {}), "plant", path)
    period = raw.get("control", {}).get("period", CONTROL_PERIOD_S if arm is None else ARM_CONTROL_PERIOD_S)
    if not _number_ok(period, "float"):
        raise ScenarioError(f"{path}: [control] period must be a finite number of seconds, got {period!r}")
    if not 0.0001 <= period <= 0.1:
        raise ScenarioError(f"{path}: [control] period {period} s is outside 0.1 ms .. 100 ms")
    human_tab = dict(raw.get("human", {}))
    human_tab.setdefault("stiffness", plant.limb.stiffness)
    human_tab.setdefault("damping", plant.limb.damping)
    human = _take(human_tab, Person, "human", path)
    if human.profile in ("script", "log"):   # the person's file, relative to the scenario's, read now: one line if bad
        from sim.person import make_plan
        if not Path(human.file).is_absolute():
            human.file = str((path.parent / human.file).resolve())
        try:
            make_plan(human, 0)
        except ValueError as exc:
            raise ScenarioError(f"{path}: [human] {exc}") from None
    laws, law_params = _controller(raw.get("controller", {}), arm, path)
    if human.profile == "hold" and "impedance_learning" in laws:
        cycle = make_law("impedance_learning", **law_params.get("impedance_learning", {})).cycle
        if abs(cycle - human.period) > 1e-9:
            raise ScenarioError(f"{path}: [human] period {human.period} s is not the impedance learning's iteration + "
                                f"return_time, {cycle} s: the hand would hold the wrist at other times each iteration")
    zf = law_params.get("zero_force", {})
    if human.profile == "periodic" and zf.get("intention") == "periodic" and "zero_force" in laws \
            and abs(zf.get("period", 4.0) - human.period) > 1e-9:
        raise ScenarioError(f"{path}: [controller.params.zero_force] period {zf.get('period', 4.0)} s is not the "
                            f"person's [human] period {human.period} s: (6.14) learns one period")
    if "zero_force" in laws:
        law = make_law("zero_force", **zf)
        try:   # against the person's stiffness at rest (co-contraction raises it further)
            if law.intention == "periodic":
                check_periodic_learning(law.gamma, human.stiffness, "[controller.params.zero_force]")
            else:   # x_h_hat' = -gamma f against the limb, with the rig's sample of command delay
                stability.refuse([law.estimate_loop(human.stiffness, period, 1)], "[controller.params.zero_force]")
        except ValueError as exc:
            raise ScenarioError(f"{path}: {exc}") from None
    bus = _take(raw.get("bus", {}), BusConfig, "bus", path)
    if bus.interface == "rigcan":
        try:
            parse_channel(bus.channel)
        except ValueError as exc:
            raise ScenarioError(f"{path}: [bus] {exc}") from None
    if not 10_000 <= bus.bitrate <= 1_000_000:
        raise ScenarioError(f"{path}: [bus] bitrate {bus.bitrate} is outside classical CAN's 10 kbit/s .. 1 Mbit/s")
    drv_cfg = _driver(dict(raw.get("driver", {})), plant if arm is None else arm_drive, arm, period, bus, path)
    if arm is not None and "duration" not in raw:
        # every trial, after the F/T bias the driver takes before it is ready (counted from the first joint state)
        ft = drv_cfg.ft
        duration = arm.arm_case.trials * arm.arm_case.trial_s + (ft.bias_samples * period if ft.bias_at_start else 0) + 0.1
    rec = raw.get("recorder", {})
    flush_interval = rec.get("flush_interval", 0.25)
    if not _number_ok(flush_interval, "float") or not 0.01 <= flush_interval <= 60:
        raise ScenarioError(f"{path}: [recorder] flush_interval must be 0.01 .. 60 s, got {flush_interval!r}")
    realtime = _take(raw.get("realtime", {}), RealtimeConfig, "realtime", path)
    latency = _take(raw.get("latency", {}), LatencyConfig, "latency", path)
    zen = raw.get("zenoh", {})
    unknown = sorted(set(zen) - {"endpoint", "security"})
    if unknown or not isinstance(zen.get("endpoint", ""), str) or not isinstance(zen.get("security", ""), str):
        raise ScenarioError(f"{path}: [zenoh] takes endpoint and security, both strings"
                            + (f" (unknown: {', '.join(unknown)})" if unknown else ""))
    endpoint = zen.get("endpoint", "tcp/127.0.0.1:7447")
    protocol, _, address = endpoint.partition("/")
    port = address.rpartition(":")[2]
    if not (protocol and address) or (port.isdigit() and int(port) > 65535):
        raise ScenarioError(f"{path}: [zenoh] endpoint must be <protocol>/<address>, a port 0 .. 65535 (e.g. "
                            f"tcp/127.0.0.1:7447), got {endpoint!r}")
    security = str(path.parent / zen["security"]) if zen.get("security") else None
    return Scenario(name=str(raw.get("name", path.stem)), path=path, duration=duration, seed=seed,
                    rig_id=str(raw.get("rig_id", "wrist")), laws=laws, law_params=law_params, plant=plant,
                    human=human, driver=drv_cfg, bus=bus, period=period,
                    flush_interval=float(flush_interval),
                    zenoh_endpoint=endpoint,
                    description=str(raw.get("description", "")), raw=raw, arm=arm, arm_drive=arm_drive,
                    realtime=realtime, latency=latency, security=security)


MIN_PHYSICS_DT_S = 1e-5   # s: 100 kHz physics, 10 x the drive's current loop


def _overrides(base: WristParams, table: dict, where: str, path: Path) -> WristParams:
    try:
        params = with_overrides(base, table)
    except ParamError as exc:
        raise ScenarioError(f"{path}: [{where}.{exc.group}] {exc.text}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise ScenarioError(f"{path}: [{where}] {exc.args[0] if exc.args else exc}") from None
    check_fields(params, where, path)
    lo_dt, hi_dt = MIN_PHYSICS_DT_S, E.REGULATOR_PERIOD_S["position"]
    if not lo_dt <= params.physics_dt <= hi_dt:
        raise ScenarioError(f"{path}: [{where}] physics_dt {params.physics_dt!r} s is outside {lo_dt * 1e6:g} us .. "
                            f"{hi_dt * 1e3:g} ms (above, the EPOS2's 1 kHz regulators would skip samples; below, "
                            f"over {round(1e-3 / lo_dt)} steps per ms of model time)")
    lo, hi = E.SUPPLY_RANGE_V
    if not lo <= params.motor.supply_voltage <= hi:
        raise ScenarioError(f"{path}: [{where}.motor] supply_voltage {params.motor.supply_voltage!r} V is outside the "
                            f"EPOS2's {lo:g}..{hi:g} V")
    return params


def _arm(raw: dict, path: Path) -> tuple[ArmConfig | None, WristParams | None]:
    """The [arm] table and its drives (plants.params.ARM_DRIVE with [arm.drive]'s overrides)."""
    if "arm" not in raw:
        return None, None
    arm = _take(raw["arm"], ArmConfig, "arm", path)
    return arm, _overrides(ARM_DRIVE, arm.drive, "arm.drive", path)


def _controller(ctl: dict, arm: ArmConfig | None, path: Path) -> tuple[list[str], dict]:
    """[controller] laws (known to the wrist or to the arm case) and [controller.params.<law>] (checked by making
    the law)."""
    known_laws = _known_laws(arm)
    laws = list(ctl.get("laws", ["impedance", "zero_force"] if arm is None else arm.arm_case.laws[:1]))
    for law in laws:
        if law not in known_laws:
            where = "" if arm is None else f" for arm case {arm.case}"
            raise ScenarioError(f"{path}: [controller] unknown law {law!r}{where} (known: {', '.join(known_laws)})")
    law_params = dict(ctl.get("params", {}))
    if arm is not None and law_params:
        raise ScenarioError(f"{path}: [controller.params] do not apply to an arm case: its laws take the chapter's "
                            f"parameters (experiments/cases.py)")
    for law, params in law_params.items():
        try:
            made = make_law(law, **params)
        except (ValueError, TypeError) as exc:
            raise ScenarioError(f"{path}: [controller.params.{law}] {exc}") from None
        if dataclasses.is_dataclass(made):
            check_fields(made, f"controller.params.{law}", path)
    return laws, law_params


def _driver(drv: dict, drive: WristParams, arm: ArmConfig | None, period: float, bus: BusConfig,
            path: Path) -> DriverConfig:
    """[driver], its axes ([driver.axis], [[driver.axes]], or one per arm joint) and [driver.ft]; refused when the
    cycle does not fit the bus."""
    if "axis" in drv and "axes" in drv:
        raise ScenarioError(f"{path}: give either [driver.axis] (one node) or [[driver.axes]] (several), not both")
    if arm is not None:
        if "axes" in drv:
            raise ScenarioError(f"{path}: [arm] makes one axis per joint; give common settings in [driver.axis], "
                                f"not [[driver.axes]]")
        common = drv.pop("axis", {})
        axis_tabs = [dict(joint=j, node_id=n, mode="current", max_current=arm.max_current,
                          position_min=-arm.position_limit, position_max=arm.position_limit, **common)
                     for j, n in zip(arm.joints, arm.node_ids)]
        # per joint, the plant's tuned regulators, unless [arm.drive] sets the regulators for every joint
        tuned = not ({"position_loop", "velocity_loop"} & set(arm.drive))
        drives = [arm_joint_drive(drive, arm.arm_case.plant, k) if tuned else drive for k in range(len(axis_tabs))]
        drv.setdefault("sensor", "arm_ft")
    else:
        axis_tabs = drv.pop("axes", None) or [drv.pop("axis", {})]
        drives = [drive] * len(axis_tabs)
    axes = []
    for i, tab in enumerate(axis_tabs):
        section = _axis_section(arm, axis_tabs, i)
        where = f"[{section}]"
        try:
            ax = axis_from_plant(drives[i], tab)
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"{path}: {where} {exc}") from None
        check_fields(ax, section, path)
        _positive(path, section, max_current=ax.max_current, continuous_current=ax.continuous_current,
                  max_position_step=ax.max_position_step, max_velocity=ax.max_velocity,
                  max_following_error=ax.max_following_error, gear_ratio=ax.gear_ratio,
                  torque_constant=ax.torque_constant, counts_per_turn=ax.counts_per_turn)
        if not (math.isfinite(ax.limit_margin) and ax.limit_margin >= 0):
            raise ScenarioError(f"{path}: {where} limit_margin must be a finite number >= 0 (rad), got {ax.limit_margin!r}")
        if not ax.position_min < ax.position_max:
            raise ScenarioError(f"{path}: {where} position_min {ax.position_min} must be below position_max "
                                f"{ax.position_max}")
        stop = drives[i].link.stop_angle   # the wrist's end stops; an unhomed axis counts from the plant's zero
        if arm is None and ax.homing_method is None and \
                not -stop < ax.position_min - ax.limit_margin < ax.position_max + ax.limit_margin < stop:
            raise ScenarioError(f"{path}: {where} position_min/max {ax.position_min:g}/{ax.position_max:g} rad and "
                                f"limit_margin {ax.limit_margin:g} reach the wrist's mechanical stops at +-{stop:g} rad "
                                f"([plant.link] stop_angle): the drive's software limit 0x607D would act at the stop "
                                f"or never")
        axes.append(ax)
    ft_tab = dict(drv.pop("ft", {}))
    ft_tab.setdefault("base_id", RIG_FT_BASE_ID)
    ft = _take(ft_tab, FtConfig, "driver.ft", path)
    cfg = _take({**drv, "period_s": period, "axes": axes, "ft": ft}, DriverConfig, "driver", path)
    _positive(path, "driver", heartbeat_ms=cfg.heartbeat_ms, pdo_timeout_s=cfg.pdo_timeout_s,
              command_timeout_s=cfg.command_timeout_s, max_command_age_s=cfg.max_command_age_s,
              arming_timeout_s=cfg.arming_timeout_s, boot_timeout_s=cfg.boot_timeout_s,
              sdo_timeout_s=cfg.sdo_timeout_s, status_period_s=cfg.status_period_s, max_bus_load=cfg.max_bus_load,
              controller_loss_cycles=cfg.controller_loss_cycles)
    if cfg.heartbeat_timeout_factor < 1 or cfg.recovery_delay_s < 0 or cfg.max_bus_load > 1 or cfg.heartbeat_ms > 65535:
        raise ScenarioError(f"{path}: [driver] heartbeat_timeout_factor must be >= 1, recovery_delay_s >= 0, "
                            f"max_bus_load <= 1 and heartbeat_ms <= 65535")
    for i, ax in enumerate(cfg.axes):
        _fits_drive(path, f"[{_axis_section(arm, cfg.axes, i)}]", ax, cfg.eds)
    cfg.sensor = cfg.sensor or None  # sensor = "": no F/T board on the bus
    cfg.bitrate = bus.bitrate
    try:
        check_config(cfg)
    except ValueError as exc:
        raise ScenarioError(f"{path}: [driver] {str(exc).removeprefix('driver: ')}") from None
    return cfg
