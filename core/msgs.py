"""Message schemas of the rig: one definition per message type, used for the zenoh payload and the MCAP schema.

Encoding: ROS 2 CDR (little-endian, XCDR1 plain) with `ros2msg` schema text. Why: Foxglove decodes
`ros2msg`+`cdr` from MCAP natively, so do ROS 2 tools and the `mcap-ros2-support` reader (an independent
decoder the tests use as an oracle); the payload is packed with one `struct` call for the fixed part,
a few microseconds per message from Python, where `json.dumps` costs ~10 us (docs/reference/bus.md §3.1).

Every message starts with `stamp_ns` (int64, ns of the clock it was made in) and `seq` (uint32 per
publisher), so the recorder reads the source stamp from bytes 4..12 of the payload without decoding.

Units are SI; angles in rad. Force sign convention: see core/conventions.py.
"""
from __future__ import annotations

import dataclasses
import enum
import struct
from typing import Any

import numpy as np

PACKAGE = "nancy_msgs"
CDR_LE_HEADER = b"\x00\x01\x00\x00"

_PRIM = {  # ros2msg type -> (struct code, size)
    "bool": ("?", 1), "int8": ("b", 1), "uint8": ("B", 1), "int16": ("h", 2), "uint16": ("H", 2),
    "int32": ("i", 4), "uint32": ("I", 4), "int64": ("q", 8), "uint64": ("Q", 8), "float64": ("d", 8),
}
_DEFAULTS = {"bool": False, "string": "", "float64": 0.0}


class SchemaError(ValueError):
    """A payload that does not decode as the named message type."""


class MsgType:
    """One message type: fields (name, ros2msg type), its dataclass, CDR codec and schema text."""

    def __init__(self, name: str, fields: list[tuple[str, str]], doc: str):
        self.short_name = name
        self.name = f"{PACKAGE}/msg/{name}"
        self.doc = doc
        self.fields = [("stamp_ns", "int64"), ("seq", "uint32")] + list(fields)
        fixed, tail = [], []
        for fname, ftype in self.fields:
            (tail if (ftype == "string" or ftype.endswith("[]")) else fixed).append((fname, ftype))
            if tail and ftype in _PRIM:
                raise TypeError(f"{name}: put fixed-size field {fname} before strings and arrays")
        self._fixed_names = [f for f, _ in fixed]
        self._tail = tail
        fmt, off = "<", 0
        self._fixed_at = {}   # fixed field -> its offset in the payload (after the 4-byte CDR header)
        for fname, ftype in fixed:
            code, size = _PRIM[ftype]
            pad = (-off) % size
            fmt += "x" * pad + code
            self._fixed_at[fname] = 4 + off + pad
            off += pad + size
        self._fixed = struct.Struct(fmt)
        self._fixed_len = off
        self.cls = dataclasses.make_dataclass(
            name,
            [(f, Any, dataclasses.field(default_factory=_factory(t))) for f, t in self.fields],
            namespace={"__doc__": doc, "msgtype": self},
            slots=True,
        )

    @property
    def schema_text(self) -> str:
        lines = [f"# {self.doc}"] + [f"{t} {n}" for n, t in self.fields]
        return "\n".join(lines) + "\n"

    def __call__(self, **kw):
        return self.cls(**kw)

    @staticmethod
    def stamp_of(payload: bytes) -> int:
        """Source stamp (ns), read without decoding."""
        return struct.unpack_from("<q", payload, 4)[0]

    def encode(self, msg) -> bytes:
        try:
            head = self._fixed.pack(*[getattr(msg, f) for f in self._fixed_names])
        except struct.error as exc:
            raise SchemaError(f"{self.name}: {exc}") from None
        if not self._tail:
            return CDR_LE_HEADER + head
        buf = bytearray(head)
        for fname, ftype in self._tail:
            _put(buf, ftype, getattr(msg, fname))
        return CDR_LE_HEADER + bytes(buf)

    def encode_many(self, n: int, **columns) -> list[bytes]:
        """`n` messages at once (a log written in one go), the same bytes as `encode` of each. A column is an array of
        n values for a fixed-size field, or of shape (n, k) for a sequence of k; any other value is every message's.
        With every sequence's length and every text the same in all messages, the layout is the first one's, so the
        first message's encoding is copied n times and the columns written into it."""
        types = dict(self.fields)
        first, varying = {}, {}
        for fname, value in columns.items():
            ftype = types.get(fname)
            if ftype is None:
                raise SchemaError(f"{self.name}: no field {fname!r}")
            array = ftype in _PRIM or ftype in _ARRAY_PRIM
            if array and isinstance(value, np.ndarray) and value.ndim == (1 if ftype in _PRIM else 2) and len(value) == n:
                varying[fname] = value
                value = value[0].tolist() if n else value
            first[fname] = value
        if n <= 0:
            return []
        msg = self.cls(**first)
        template = self.encode(msg)
        size = len(template)
        at = {fname: (self._fixed_at[fname], _PRIM[ftype][0]) for fname, ftype in self.fields if fname in self._fixed_at}
        tail = bytearray(self._fixed_len)   # the tail laid out again by _put itself: where each sequence's values went
        for fname, ftype in self._tail:
            off = _put(tail, ftype, getattr(msg, fname))
            if off is not None:
                at[fname] = (4 + off, _ARRAY_PRIM[ftype][0])
        out = np.empty((n, size), np.uint8)
        out[:] = np.frombuffer(template, np.uint8)
        for fname, col in varying.items():
            off, code = at[fname]
            dt = np.dtype("<" + code)
            col = col.reshape(n, -1)
            if dt.kind in "iu":
                if col.dtype.kind not in "iub" or col.size and (col.min() < np.iinfo(dt).min or col.max() > np.iinfo(dt).max):
                    raise SchemaError(f"{self.name}: {fname} needs {dt} values")
            out[:, off:off + dt.itemsize * col.shape[1]].view(dt)[:] = col
        raw = out.tobytes()
        return [raw[i:i + size] for i in range(0, n * size, size)]

    @staticmethod
    def of_schema(name: str, schema_text: str) -> "MsgType":
        """The type a log's schema text describes (`schema_text`'s own format: '# doc' lines, then 'type name' per
        field, stamp_ns and seq first)."""
        fields, doc = [], ""
        for line in schema_text.splitlines():
            line = line.strip()
            if line.startswith("#"):
                doc = doc or line[1:].strip()
            elif line:
                parts = line.split()
                if len(parts) != 2 or not (parts[0] in _PRIM or parts[0] in _ARRAY_PRIM or parts[0] in ("string", "string[]")):
                    raise SchemaError(f"{name}: schema line {line!r} is not 'type name' of a known type")
                fields.append((parts[1], parts[0]))
        if fields[:2] != [("stamp_ns", "int64"), ("seq", "uint32")]:
            raise SchemaError(f"{name}: a schema of this rig starts with 'int64 stamp_ns' and 'uint32 seq'")
        return MsgType(name.rsplit("/", 1)[-1], fields[2:], doc)

    def decode_logged(self, payload: bytes, schema_text: str | None):
        """A logged payload as this type, read by the schema its log holds: a log written by another version of
        the rig decodes too, the fields this version added taking their defaults and the ones it dropped left out."""
        if schema_text is None or schema_text == self.schema_text:
            return self.decode(payload)
        hit = _LOGGED_TYPES.get((self.name, schema_text))
        if hit is None:
            logged = MsgType.of_schema(self.name, schema_text)
            names = {f for f, _ in self.fields}
            hit = _LOGGED_TYPES[(self.name, schema_text)] = (logged, tuple(f for f, _ in logged.fields if f in names))
        logged, kept = hit
        old = logged.decode(payload)
        return self.cls(**{f: getattr(old, f) for f in kept})

    def decode(self, payload: bytes):
        if len(payload) < 4 + self._fixed_len or payload[:4] != CDR_LE_HEADER:
            raise SchemaError(f"{self.name}: payload of {len(payload)} bytes is not CDR_LE of this type")
        body = memoryview(payload)[4:]
        values = dict(zip(self._fixed_names, self._fixed.unpack_from(body, 0)))
        off = self._fixed_len
        try:
            for fname, ftype in self._tail:
                values[fname], off = _get(body, off, ftype)
        except (struct.error, UnicodeDecodeError, IndexError) as exc:
            raise SchemaError(f"{self.name}: truncated or malformed payload ({exc})") from None
        if off != len(body):
            raise SchemaError(f"{self.name}: {len(body) - off} trailing bytes")
        return self.cls(**values)


_LOGGED_TYPES: dict = {}   # (type name, a log's schema text) -> (the MsgType it describes, the fields both have)


def _factory(ftype):
    if ftype.endswith("[]"):
        return list
    default = _DEFAULTS.get(ftype, 0)
    return lambda: default


def _align(buf: bytearray, size: int) -> None:
    buf.extend(b"\x00" * ((-len(buf)) % size))


_TEXT_CACHE: dict = {}   # (type, alignment, value) -> encoded bytes: names and labels repeat every message


def _put(buf: bytearray, ftype: str, value) -> int | None:
    """Append one string or sequence field's CDR bytes; returns where a sequence's values start in `buf` (None for
    texts)."""
    if ftype == "string" or ftype == "string[]":
        pad = len(buf) & 3
        key = (ftype, pad, value if ftype == "string" else tuple(value))
        hit = _TEXT_CACHE.get(key)
        if hit is None:
            tmp = bytearray(pad)   # the same alignment as in `buf`
            _put_text(tmp, ftype, value)
            hit = bytes(tmp[pad:])
            if len(_TEXT_CACHE) < 4096:   # texts that vary (event texts) stop being cached when it is full
                _TEXT_CACHE[key] = hit
        buf.extend(hit)
        return None
    code, size = _ARRAY_PRIM[ftype]
    n = len(value)
    pad = -len(buf) & 3
    if pad:
        buf += _ZEROS[pad]
    buf += _COUNT.pack(n)
    if n:
        pad = -len(buf) & (size - 1)
        if pad:
            buf += _ZEROS[pad]
        packer = _ARRAY_STRUCTS.get((code, n))
        if packer is None:
            packer = struct.Struct(f"<{n}{code}")
            if len(_ARRAY_STRUCTS) < 1024:
                _ARRAY_STRUCTS[(code, n)] = packer
        start = len(buf)
        buf += packer.pack(*value)
        return start
    return len(buf)


_ARRAY_PRIM = {f"{t}[]": v for t, v in _PRIM.items()}   # "float64[]" -> ("d", 8)
_ZEROS = tuple(bytes(k) for k in range(8))             # CDR padding
_COUNT = struct.Struct("<I")                           # a sequence's length
_ARRAY_STRUCTS: dict = {}                              # (code, n) -> the Struct of n elements


def _put_text(buf: bytearray, ftype: str, value) -> None:
    if ftype == "string":
        raw = value.encode("utf-8") + b"\x00"
        _align(buf, 4)
        buf.extend(struct.pack("<I", len(raw)) + raw)
    else:
        _align(buf, 4)
        buf.extend(struct.pack("<I", len(value)))
        for item in value:
            _put_text(buf, "string", item)


def _get(body, off: int, ftype: str):
    off += (-off) % 4
    (n,) = struct.unpack_from("<I", body, off)
    off += 4
    if ftype == "string":
        if n == 0 or off + n > len(body):
            raise SchemaError("bad string length")
        return bytes(body[off:off + n - 1]).decode("utf-8"), off + n
    if ftype == "string[]":
        items = []
        for _ in range(n):
            item, off = _get(body, off, "string")
            items.append(item)
        return items, off
    code, size = _PRIM[ftype[:-2]]
    if n:
        off += (-off) % size
        if off + n * size > len(body):
            raise SchemaError("sequence runs past the payload")
        vals = list(struct.unpack_from(f"<{n}{code}", body, off))
        return vals, off + n * size
    return [], off


def stamp_of(payload: bytes) -> int:
    """Source stamp (ns) of any rig message, read without decoding."""
    return struct.unpack_from("<q", payload, 4)[0]


def seq_of(payload: bytes) -> int:
    """The publisher's sequence number of any rig message but a CAN frame's (which carries none), read without
    decoding."""
    return struct.unpack_from("<I", payload, 12)[0]


class CanFrameType:
    """ROS 2's `can_msgs/msg/Frame` (ros2_canopen / ros2 can_msgs), so ROS 2 tools and Foxglove read the bus channel
    as the frames they know: std_msgs/Header (stamp = the frame's time on the bus, frame_id = the CAN channel), id,
    is_rtr, is_extended, is_error, dlc, uint8[8] data. The one message type not of `PACKAGE`: its stamp sits in the
    header (`stamp_of`), and `seq` is the publisher's count, not sent."""

    name = "can_msgs/msg/Frame"
    short_name = "Frame"
    doc = "A CAN frame on the rig's bus"
    schema_text = (
        "std_msgs/Header header\nuint32 id\nbool is_rtr\nbool is_extended\nbool is_error\nuint8 dlc\nuint8[8] data\n"
        "================================================================================\n"
        "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
        "================================================================================\n"
        "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
    _TAIL = struct.Struct("<I???B8s")

    def __init__(self):
        self._layouts: dict[str, tuple[struct.Struct, bytes]] = {}
        self.fields = [("stamp_ns", "int64"), ("seq", "uint32"), ("frame_id", "string"), ("id", "uint32"),
                       ("is_rtr", "bool"), ("is_extended", "bool"), ("is_error", "bool"), ("dlc", "uint8"),
                       ("data", "uint8[]")]
        self.cls = dataclasses.make_dataclass(
            "CanFrame", [("stamp_ns", int, 0), ("seq", int, 0), ("frame_id", str, ""), ("id", int, 0),
                         ("is_rtr", bool, False), ("is_extended", bool, False), ("is_error", bool, False),
                         ("dlc", int, 0), ("data", bytes, b"")],
            namespace={"__doc__": self.doc, "msgtype": self}, slots=True)

    def __call__(self, **kw):
        return self.cls(**kw)

    def encode(self, msg) -> bytes:
        return self.pack(msg.stamp_ns, msg.frame_id, msg.id, msg.is_rtr, msg.is_extended, msg.is_error, msg.dlc, msg.data)

    def encode_can(self, stamp_ns: int, frame_id: str, frame) -> bytes:
        """The payload of a python-can `can.Message` seen on the bus at `stamp_ns` (the bus log's path: no message
        object in between); the same bytes as `encode` of the equal CanFrame."""
        return self.pack(stamp_ns, frame_id, frame.arbitration_id, frame.is_remote_frame, frame.is_extended_id,
                         frame.is_error_frame, frame.dlc,
                         b"" if frame.is_remote_frame else frame.data if len(frame.data) <= 8 else frame.data[:8])

    def pack(self, stamp_ns: int, frame_id: str, ident: int, is_rtr: bool, is_extended: bool, is_error: bool, dlc: int,
             data) -> bytes:
        if not 0 <= stamp_ns < 2 ** 31 * 1_000_000_000 or len(data) > 8 or not 0 <= dlc <= 15:
            raise SchemaError(f"{self.name}: stamp {stamp_ns}, {len(data)} data bytes, dlc {dlc}")
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        layout = self._layouts.get(frame_id)
        if layout is None:
            layout = self._layout(frame_id)
        fmt, raw_id = layout
        if not isinstance(data, (bytes, bytearray)):
            data = bytes(data)
        return fmt.pack(CDR_LE_HEADER, sec, nsec, len(raw_id), raw_id, ident, is_rtr, is_extended, is_error, dlc,
                        data)   # `8s` pads with NUL bytes

    def _layout(self, frame_id: str) -> tuple[struct.Struct, bytes]:
        """The whole payload as one struct for a channel name: CDR header, stamp, frame_id (NUL-ended, padded to 4),
        then the fixed tail; one per channel, cached."""
        raw = frame_id.encode("utf-8") + b"\x00"
        pad = (-(12 + len(raw))) % 4
        layout = (struct.Struct(f"<4siII{len(raw)}s{pad}x" + self._TAIL.format.lstrip("<")), raw)
        if len(self._layouts) < 64:
            self._layouts[frame_id] = layout
        return layout

    def decode_logged(self, payload: bytes, schema_text: str | None):
        """ROS 2's layout, fixed: the same decode whatever the log's copy of its schema."""
        return self.decode(payload)

    def decode(self, payload: bytes):
        try:
            if payload[:4] != CDR_LE_HEADER:
                raise SchemaError(f"{self.name}: not CDR_LE")
            body = memoryview(payload)[4:]
            sec, nsec, n = struct.unpack_from("<iII", body, 0)
            if n == 0 or 12 + n > len(body):
                raise SchemaError(f"{self.name}: bad frame_id length")
            frame_id = bytes(body[12:12 + n - 1]).decode("utf-8")
            off = 12 + n
            off += (-off) % 4
            ident, rtr, ext, err, dlc, data = self._TAIL.unpack_from(body, off)
            if off + self._TAIL.size != len(body):
                raise SchemaError(f"{self.name}: {len(body) - off - self._TAIL.size} trailing bytes")
        except (struct.error, UnicodeDecodeError) as exc:
            raise SchemaError(f"{self.name}: truncated or malformed payload ({exc})") from None
        return self.cls(stamp_ns=sec * 1_000_000_000 + nsec, frame_id=frame_id, id=ident, is_rtr=rtr,
                        is_extended=ext, is_error=err, dlc=dlc, data=b"" if rtr else data[:min(dlc, 8)])

    @staticmethod
    def stamp_of(payload: bytes) -> int:
        sec, nsec = struct.unpack_from("<iI", payload, 4)
        return sec * 1_000_000_000 + nsec


CanFrame = CanFrameType()


# --- the message types -------------------------------------------------------------------------

JointState = MsgType("JointState", [
    ("position", "float64"), ("velocity", "float64"), ("effort", "float64"), ("current", "float64"),
    ("statusword", "uint16"), ("mode", "int8"), ("flags", "uint32"), ("name", "string"),
], "Measured joint state in SI (rad, rad/s, N m at the joint from the motor current, A), stamped at the SYNC that sampled it")

# flags of JointState and Wrench
FLAG_STALE_SENSOR = 1      # this cycle's reading did not come: the last one, repeated
FLAG_SAFE_STATE = 2        # the driver is in its safe state
FLAG_FT_SATURATED = 4      # a gauge at the end of its ADC range: the wrench is not the load
FLAG_FT_OVERLOAD = 8       # beyond the calibration's rated range
FLAG_FT_STATUS_ERROR = 16  # the F/T board's status word reports an error (see the events)
FLAG_FT_UNBIASED = 32      # no bias taken yet

Wrench = MsgType("Wrench", [
    ("force_x", "float64"), ("force_y", "float64"), ("force_z", "float64"),
    ("torque_x", "float64"), ("torque_y", "float64"), ("torque_z", "float64"),
    ("status", "uint16"), ("flags", "uint32"), ("frame_id", "string"),
], "Wrench the tool side applies to the F/T sensor (ATI convention), N and N m, bias and tool weight removed, in frame_id (the sensor's or the control frame); flags: FLAG_*")

class CommandMode(enum.IntEnum):
    """`JointCommand.mode`: which field of the command carries the set-point, and its unit."""
    POSITION = 1   # `position`, rad
    TORQUE = 2     # `effort`, N m
    VELOCITY = 3   # `velocity`, rad/s

    @property
    def field(self) -> str:
        return _COMMAND_FIELDS[self]


_COMMAND_FIELDS = {CommandMode.POSITION: "position", CommandMode.TORQUE: "effort", CommandMode.VELOCITY: "velocity"}

JointCommand = MsgType("JointCommand", [
    ("mode", "uint8"), ("position", "float64"), ("effort", "float64"), ("velocity", "float64"),
    ("source_stamp_ns", "int64"), ("name", "string"),
], "Joint command: mode 1 = position [rad], mode 2 = torque [N m], mode 3 = velocity [rad/s]; source_stamp_ns = stamp of the state it answers")

ControllerState = MsgType("ControllerState", [
    ("x", "float64"), ("x_dot", "float64"), ("x_d", "float64"), ("x_0", "float64"), ("f", "float64"),
    ("impedance_error", "float64"), ("law", "string"), ("param_names", "string[]"), ("params", "float64[]"),
], "Controller internals: x, x_d (position demand), x_0 (rest position), f (force the robot exerts on the environment, thesis sign), learned parameters")

HumanIntent = MsgType("HumanIntent", [
    ("intention", "float64"), ("intention_rate", "float64"), ("stiffness", "float64"), ("damping", "float64"),
    ("effort_noise", "float64"), ("planned", "float64"), ("activation", "float64"), ("active", "bool"),
], "Human CNS output: intended joint angle q_h [rad] and its rate, limb stiffness K_h [N m/rad] and damping C_h [N m s/rad] (limb model (5.2)), motor noise eps (the limb torque times 1 + eps), the generator's q_h before adaptation and tremor [rad], co-contraction u, whether the hand holds the wrist")

HumanFeel = MsgType("HumanFeel", [
    ("position", "float64"), ("velocity", "float64"), ("torque", "float64"), ("holding", "bool"),
], "What the hand feels of the wrist (the person's afferent signal, from the world): angle [rad], rate [rad/s], torque the robot exerts on the hand, the thesis's f [N m], whether the hand holds it")

Truth = MsgType("Truth", [
    ("q", "float64"), ("q_dot", "float64"), ("tau_motor", "float64"), ("tau_human", "float64"),
    ("f", "float64"), ("q_h", "float64"), ("sensor_torque_z", "float64"), ("motor_current", "float64"),
    ("statusword", "uint16"),
], "Ground truth from the plant: joint angle/rate, motor torque at the joint, torque the human applies to the plate, thesis f = -tau_human, intention, true sensor Tz, the emulated drive's statusword (what it is, whoever is listening)")

TrialSample = MsgType("TrialSample", [
    ("trial", "uint32"), ("t", "float64"), ("q", "float64[]"), ("v", "float64[]"), ("x", "float64[]"),
    ("tau", "float64[]"), ("f", "float64[]"), ("f_meas", "float64[]"), ("law", "string"),
], "One control sample of a fast-path trial (experiments/studies.py): iteration k, s into the trial, joint angles [rad] and rates, task position [m], torque [N m], interaction force true and measured; stamp = (k - 1) T + t")

ArmTruth = MsgType("ArmTruth", [
    ("t_env", "float64"), ("q", "float64[]"), ("v", "float64[]"), ("x", "float64[]"), ("tau_motor", "float64[]"), ("f", "float64[]"),
    ("space", "string"),
], "Ground truth of an arm world (sim/arm_world.py): joint angles [rad] and rates, task position [m], motor torques at the joints [N m], the force the robot exerts on the environment (thesis sign; per joint for space = joint, per task axis for space = task), s into the environment's trial")

ArmControllerState = MsgType("ArmControllerState", [
    ("trial", "uint32"), ("t", "float64"), ("q", "float64[]"), ("v", "float64[]"), ("x", "float64[]"),
    ("f", "float64[]"), ("tau", "float64[]"), ("law", "string"), ("param_names", "string[]"), ("params", "float64[]"),
], "Arm controller internals at one control sample: iteration k, s into the trial, the measured q, q' (as the law saw them), task position, measured interaction force (thesis sign, the law's space), commanded joint torques, the law's logged signals flattened")

TrialStart = MsgType("TrialStart", [
    ("start_stamp_ns", "int64"), ("duration", "float64"), ("trial", "uint32"), ("trials", "uint32"),
    ("condition", "string"),
], "An iteration of an arm experiment begins: trial k of `trials`, its first sample measured at start_stamp_ns, T [s], resetting/alignment condition")

BiasRequest = MsgType("BiasRequest", [("samples", "uint32")],
                      "Take the F/T bias now from this many readings (0: the driver's configured number); the sensor must be unloaded")

Peer = MsgType("Peer", [("alive", "bool"), ("process", "string")],
               "A process of the rig joined or left (its zenoh liveliness token, nancy/<rig>/alive/<process>): made by "
               "each real-time runner for its own components, never sent")

Acknowledge = MsgType("Acknowledge", [("text", "string")],
                      "An operator acknowledges the driver's safe state: it may recover (driver recover = acknowledge)")

Event = MsgType("Event", [
    ("level", "uint8"), ("source", "string"), ("code", "string"), ("text", "string"),
], "Something a person should know: level 0 info, 1 warning, 2 error")

DriverStatus = MsgType("DriverStatus", [
    ("cycles", "uint64"), ("missed_cycles", "uint64"), ("rejected_commands", "uint64"), ("limited_commands", "uint64"),
    ("stale_commands", "uint64"), ("latency_p50_us", "float64"), ("latency_p99_us", "float64"),
    ("latency_max_us", "float64"), ("period_p50_us", "float64"), ("period_p99_us", "float64"),
    ("period_min_us", "float64"), ("period_max_us", "float64"), ("latency_samples", "uint64"), ("bus_frames", "uint64"),
    ("state", "string"), ("reason", "string"),
], "Driver counters, sensor-to-command latency (p50, p99, max) and SYNC period (p50, p99, min, max: its jitter) since "
   "start; bus_frames: the CAN frames "
   "it has published on can/<channel>/frames; state: its lifecycle state (drivers/driver.py DriverState); reason: why "
   "it took its safe state while safe, recovering or failed, empty otherwise")

CanStats = MsgType("CanStats", [
    ("frames", "uint64"), ("bits", "uint64"), ("busy_ns", "uint64"), ("load", "float64"), ("arbitrations_lost", "uint64"),
    ("dropped", "uint64"), ("bitrate", "uint32"),
], "Virtual CAN segment statistics since start; load = busy time / elapsed time")

Clock = MsgType("Clock", [], "Time of the clock that drives the rig (simulated or wall)")

ExecutorStats = MsgType("ExecutorStats", [
    ("events", "uint64"), ("late_events", "uint64"), ("cycles", "uint64"), ("missed_cycles", "uint64"),
    ("longest_burst", "uint64"), ("lateness_p50_us", "float64"), ("lateness_p99_us", "float64"), ("lateness_max_us", "float64"),
    ("lag_us", "float64"), ("cpu_s", "float64"), ("burst_in_period", "uint64"), ("lateness_max_in_period_us", "float64"),
    ("process", "string"), ("components", "string[]"),
], "A real-time process's timing since start: events run, events run later than the overrun bound after their time, "
   "control cycles and those with a late event (missed), the most missed in a row, lateness percentiles, the model clock "
   "behind the wall clock now, CPU seconds; and since the previous report: the longest run of missed cycles it reached "
   "(one still going at its length so far) and the largest lateness, so that a window of reports has its own")

ALL = {t.short_name: t for t in (JointState, Wrench, JointCommand, ControllerState, HumanIntent, HumanFeel, Truth, Event,
                                 DriverStatus, CanStats, Clock, TrialSample, BiasRequest, Acknowledge, Peer, ArmTruth, ArmControllerState,
                                 TrialStart, ExecutorStats, CanFrame)}
BY_NAME = {t.name: t for t in ALL.values()}
