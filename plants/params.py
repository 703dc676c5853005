"""Physical values of the simulated Nancy wrist: the one place where they are stated, each with its source
or the reason for the assumption. The thesis gives none of them (ch. 4.4, 5.5, 6.5 name only the EPOS2
70/10 and the ATI Mini40); where a catalogue value is used it is quoted from the maxon catalogue from memory
and marked [assumed]: replace with the real motor's data sheet before trusting absolute torques.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields


def _require(group, positive=(), nonnegative=()) -> None:
    """A group's values where physics needs them: `positive` above zero (a division, a loop, a drive that cannot run
    at zero), `nonnegative` at or above it (masses, inertias, frictions, gains); ValueError naming the first that is
    not."""
    for name in positive:
        if not getattr(group, name) > 0:
            raise ValueError(f"{name} must be positive, got {getattr(group, name)!r}")
    for name in nonnegative:
        if not getattr(group, name) >= 0:
            raise ValueError(f"{name} must not be negative, got {getattr(group, name)!r}")


@dataclass(frozen=True)
class Motor:
    """maxon RE 30 (310007, 24 V) [assumed: a motor size that an EPOS2 70/10 drives for a humanoid wrist]."""
    torque_constant: float = 0.0259      # N m/A  (catalogue 25.9 mNm/A)
    resistance: float = 0.611            # ohm, terminal
    inductance: float = 0.119e-3         # H, terminal
    rotor_inertia: float = 33.5e-7       # kg m^2 (33.5 g cm^2)
    nominal_current: float = 3.44        # A, max continuous
    supply_voltage: float = 24.0         # V at the EPOS2 power stage
    thermal_time_constant: float = 16.3  # s, winding [catalogue value; EPOS2 0x6410:5 holds it in 0.1 s]

    def __post_init__(self):
        _require(self, positive=("torque_constant", "resistance", "inductance", "nominal_current", "supply_voltage",
                                 "thermal_time_constant"), nonnegative=("rotor_inertia",))


@dataclass(frozen=True)
class Gear:
    """maxon GP 32 C planetary, 111:1, 3 stages [assumed]."""
    ratio: float = 111.0                 # motor turns per joint turn
    efficiency: float = 0.75             # torque efficiency of the train

    def __post_init__(self):
        _require(self, positive=("ratio",))
        if not 0 < self.efficiency <= 1:
            raise ValueError(f"efficiency must be in (0, 1], got {self.efficiency!r}")


@dataclass(frozen=True)
class Encoder:
    """maxon MR encoder, 512 counts per turn -> 2048 quadcounts per motor turn [assumed]."""
    counts_per_turn: int = 512           # encoder counts per motor turn (x4 quadcounts)

    def __post_init__(self):
        _require(self, positive=("counts_per_turn",))

    @property
    def quadcounts_per_rad_motor(self) -> float:
        return 4 * self.counts_per_turn / (2 * math.pi)


@dataclass(frozen=True)
class Link:
    """Wrist flange and the plate the human holds (Fig. 5.16), sizes [assumed]."""
    flange_mass: float = 0.15            # kg, between the gear output and the sensor
    flange_inertia_z: float = 2.0e-5     # kg m^2 about the wrist axis
    sensor_mass: float = 0.05            # kg, Mini40 body (40 mm x 12.2 mm; docs/reference/ati.md §2) [mass assumed]
    plate_mass: float = 0.20             # kg, 10 cm x 10 cm plate
    plate_com: float = 0.05              # m from the axis along the plate
    plate_inertia_z: float = 3.3e-4      # kg m^2 about its own centre (m (a^2+b^2)/12)
    grip_radius: float = 0.08            # m from the axis where the hand pushes
    viscous_friction: float = 0.05       # N m s/rad at the joint (gear losses) [assumed]
    coulomb_friction: float = 0.08       # N m at the joint (gear breakaway) [assumed]
    stop_angle: float = 2.0              # rad: mechanical end stops at +-stop_angle (homing target) [assumed]

    def __post_init__(self):
        _require(self, positive=("grip_radius", "stop_angle"),
                 nonnegative=("flange_mass", "flange_inertia_z", "sensor_mass", "plate_mass", "plate_inertia_z",
                              "viscous_friction", "coulomb_friction"))
        if not self.flange_inertia_z + self.plate_inertia_z + self.plate_mass * self.plate_com ** 2 > 0:
            raise ValueError("the link needs an inertia about the wrist axis: flange_inertia_z, plate_inertia_z and "
                             "plate_mass plate_com^2 are all zero")


@dataclass(frozen=True)
class Limb:
    """Human limb model (5.1)/(5.2) for the wrist: f = C_h q' + K_h (q - q_h) + delta, the hand's mass in the plant.

    The thesis's planar study (ch. 6.4) uses C_h = 1 N s/m, K_h = 50 N/m and
    delta = -(0.4 x - 0.1 x')/(1 + x^2 + x'^2 + t^2). For a wrist held by a hand we keep the ratio C_h/K_h = 0.02 s
    with K_h = 5 N m/rad (human wrist stiffness is of the order 1-10 N m/rad in relaxed holding [assumed]) and
    scale delta by K_h/50.
    """
    hand_mass: float = 0.4               # kg, M_h: the part of the hand that moves with the plate [assumed]
    stiffness: float = 5.0               # N m/rad, K_h
    damping: float = 0.1                 # N m s/rad, C_h
    delta_q: float = -0.04               # N m/rad, numerator gain on q of delta
    delta_q_dot: float = 0.01            # N m s/rad, numerator gain on q' of delta

    def __post_init__(self):
        _require(self, nonnegative=("hand_mass", "stiffness", "damping"))


@dataclass(frozen=True)
class PositionLoop:
    """EPOS2 position regulator (modes -1, 1, 6, 7) in SI at the joint: PID at 1 kHz with feed-forward, as `rig tune`
    designs it on the emulated wrist for 8 Hz and damping 0.7 (docs/tuning.md §3; it identified J = 0.04502 kg m^2
    against the plant's 0.04479, b = 0.04989 N m s/rad against 0.05: kp = J w^2, kd = 2 zeta J w - b, ki = kp w / 10,
    feed-forward b and J). The earlier 450 / 2000 / 8 (~15 Hz) put 0.22 N m into the wrist per quadcount of velocity
    noise (docs/tuning.md §1)."""
    kp: float = 113.8                    # N m/rad
    ki: float = 571.8                    # N m/(rad s)
    kd: float = 3.118                    # N m s/rad
    velocity_ff: float = 0.04989         # N m s/rad: the viscous friction (0x60FB:4; acts on the profile modes' demand)
    acceleration_ff: float = 0.04502     # kg m^2: the inertia (0x60FB:5)

    def __post_init__(self):
        _require(self, nonnegative=("kp", "ki", "kd", "velocity_ff", "acceleration_ff"))


@dataclass(frozen=True)
class VelocityLoop:
    """EPOS2 velocity regulator (modes -2, 3) in SI at the joint: PI at 1 kHz, `rig tune`'s design for 20 Hz on the
    emulated wrist (kp = J w, ki = kp w / 5; docs/tuning.md §3)."""
    kp: float = 5.658                    # N m s/rad
    ki: float = 142.2                    # N m/rad

    def __post_init__(self):
        _require(self, nonnegative=("kp", "ki"))


@dataclass(frozen=True)
class CurrentLoop:
    """EPOS2 current regulator: PI at 10 kHz, tuned for ~1 kHz bandwidth on the winding's R-L (pole cancellation)."""
    rate_hz: float = 10_000.0            # Hz, the PI regulator's sample rate
    bandwidth_hz: float = 1000.0         # Hz, closed-loop bandwidth the gains are set for

    def __post_init__(self):
        if not 1e3 <= self.rate_hz <= 1e5:
            raise ValueError(f"rate_hz must be 1 kHz .. 100 kHz (the EPOS2's is 10 kHz), got {self.rate_hz!r}")
        if not 0 < self.bandwidth_hz <= self.rate_hz / 2:
            raise ValueError(f"bandwidth_hz must be above 0 and at most half the rate ({self.rate_hz / 2:g} Hz), "
                             f"got {self.bandwidth_hz!r}")


@dataclass(frozen=True)
class WristParams:
    motor: Motor = field(default_factory=Motor)
    gear: Gear = field(default_factory=Gear)
    encoder: Encoder = field(default_factory=Encoder)
    link: Link = field(default_factory=Link)
    limb: Limb = field(default_factory=Limb)
    position_loop: PositionLoop = field(default_factory=PositionLoop)
    velocity_loop: VelocityLoop = field(default_factory=VelocityLoop)
    current_loop: CurrentLoop = field(default_factory=CurrentLoop)
    physics_dt: float = 0.001            # s (docs/architecture.md §2: physics at >= 1 kHz)

    @property
    def armature(self) -> float:
        """Reflected rotor inertia at the joint, G^2 J_m."""
        return self.gear.ratio ** 2 * self.motor.rotor_inertia

    @property
    def torque_per_amp(self) -> float:
        """Joint torque per motor ampere through the gear."""
        return self.motor.torque_constant * self.gear.ratio * self.gear.efficiency

    @property
    def quadcounts_per_rad(self) -> float:
        """Encoder quadcounts per joint radian (the encoder sits on the motor shaft)."""
        return self.encoder.quadcounts_per_rad_motor * self.gear.ratio


class ParamError(ValueError):
    """A plant value out of its range: `group` (motor, gear, ...) and what is wrong with it."""

    def __init__(self, group: str, text: str):
        super().__init__(f"{group}.{text}")
        self.group, self.text = group, text


def with_overrides(params: WristParams, overrides: dict) -> WristParams:
    """A copy with values from a scenario table, e.g. {'limb': {'stiffness': 8.0}}; unknown keys are an error."""
    kwargs = {}
    names = {f.name for f in fields(params)}
    for key, value in overrides.items():
        if key not in names:
            raise KeyError(f"unknown plant parameter group {key!r} (known: {', '.join(sorted(names))})")
        current = getattr(params, key)
        if isinstance(value, dict):
            sub_names = {f.name for f in fields(current)}
            bad = set(value) - sub_names
            if bad:
                raise KeyError(f"unknown parameter(s) {', '.join(sorted(bad))} in [{key}] (known: {', '.join(sorted(sub_names))})")
            try:
                kwargs[key] = dataclasses.replace(current, **value)
            except ValueError as exc:
                raise ParamError(key, str(exc)) from None
        else:
            kwargs[key] = value
    return dataclasses.replace(params, **kwargs)


# The drives of the thesis's simulated arms when they run on the rig (sim/arm_world.py): the same RE 30 and
# current loop as the wrist, a 14:1 two-stage GP 32 C and a 6400-count optical encoder [assumed]. The thesis's
# arms are ideal torque sources; a 111:1 train would add G^2 J_m = 0.041 kg m^2 per joint to links of
# 0.003-0.027 kg m^2, 14:1 adds 6.6e-4 and still resolves 1.8e-5 rad per quadcount at the joint (a velocity
# quantum of 0.018 rad/s per 1 ms sample, hence the controller's velocity estimate from position). Physics at
# 4 kHz: it divides the arm's 1.25 ms control period (two drives and the F/T board do not fit 1 ms of the bus).
# Its position regulator (used by the quick stop and the fault reaction while the arm runs in current mode) is
# tuned for the arm's joints, 0.003-0.1 kg m^2: ~10 Hz on the lightest; the wrist's gains (kd = 8 N m s/rad)
# ring on them and end in a following-error fault (EMCY 0x8611) [assumed].
ARM_DRIVE = WristParams(gear=Gear(ratio=14.0, efficiency=0.8), encoder=Encoder(counts_per_turn=6400),
                        position_loop=PositionLoop(kp=20.0, ki=50.0, kd=0.5, velocity_ff=0.0, acceleration_ff=0.0), velocity_loop=VelocityLoop(kp=1.0, ki=25.0),
                        physics_dt=0.00025)


# The arm joints' velocity and position regulators, per plant and joint (proximal first), as `rig tune` designs them
# on the emulated arm at its case's start (docs/tuning.md §3, "On an arm"): position 8 Hz, damping 0.7, feed-forward
# b and J; velocity 20 Hz where the EPOS2's gain range (0x60F9:1 <= 32767) allows, else the highest whole Hz below it. J is
# the joint's inertia with its neighbour soft-held (rig tune holds it on the EDS defaults, ~2 Hz): within 1-5 % of
# M_kk - M_ko M_oo^-1 M_ok. They act in the quick stop and the fault reaction (the arm runs in current mode). On
# planar2_ch2 and planar2_ch5 the neighbour's mass makes the proximal joint's inertia depend on how the held
# neighbour moves with it (M_kk is 3.0 and 1.1 x the free value): the pulses measure a value between the two
# (docs/tuning.md, "On an arm").
ARM_REGULATORS = {
    "planar2_ch2": ((PositionLoop(kp=169.9, ki=854.2, kd=4.733, velocity_ff=0.0, acceleration_ff=0.06726),
                     VelocityLoop(kp=1.690, ki=8.496)),          # J 0.06726 (free 0.03398, locked 0.1013); 4 Hz
                    (PositionLoop(kp=11.73, ki=58.94, kd=0.3265, velocity_ff=0.0, acceleration_ff=0.004641),
                     VelocityLoop(kp=0.5832, ki=14.66))),        # J 0.004641 (free 0.004581); 20 Hz
    "planar2_ch5": ((PositionLoop(kp=292.6, ki=1471.0, kd=8.15, velocity_ff=0.0, acceleration_ff=0.1158),
                     VelocityLoop(kp=2.183, ki=8.23)),           # J 0.1158 (free 0.1108, locked 0.1207); 3 Hz
                    (PositionLoop(kp=94.3, ki=474.0, kd=2.626, velocity_ff=0.0, acceleration_ff=0.03732),
                     VelocityLoop(kp=2.579, ki=35.66))),         # J 0.03732 (free 0.03734); 11 Hz (11.3 fits)
    "planar2_ch3": ((PositionLoop(kp=138.67, ki=697.04, kd=3.862, velocity_ff=0.0, acceleration_ff=0.05488),
                     VelocityLoop(kp=2.414, ki=21.23)),          # J 0.05488 kg m^2; velocity 7 Hz (7.5 fits)
                    (PositionLoop(kp=48.10, ki=241.76, kd=1.340, velocity_ff=0.0, acceleration_ff=0.01904),
                     VelocityLoop(kp=2.392, ki=60.12))),         # J 0.01904; 20 Hz
    "planar2_ch6": ((PositionLoop(kp=314.96, ki=1583.17, kd=8.772, velocity_ff=0.0, acceleration_ff=0.12466),
                     VelocityLoop(kp=2.350, ki=8.858)),          # J 0.12466; 3 Hz (3.4 fits)
                    (PositionLoop(kp=107.04, ki=538.05, kd=2.981, velocity_ff=0.0, acceleration_ff=0.04237),
                     VelocityLoop(kp=2.396, ki=27.09))),         # J 0.04237; 9 Hz (9.9 fits)
}


def arm_joint_drive(drive: WristParams, plant: str, joint: int) -> WristParams:
    """The drive of joint `joint` (0: proximal) of arm `plant`: `drive` with the plant's tuned regulators, if any."""
    table = ARM_REGULATORS.get(plant)
    if table is None:
        return drive
    position, velocity = table[joint]
    return dataclasses.replace(drive, position_loop=position, velocity_loop=velocity)

