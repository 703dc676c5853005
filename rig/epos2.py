"""maxon EPOS2 70/10 on CANopen: protocol constants and the object dictionary, defined once.

Sources: ../shared/reference/epos2.md (§1.1-1.9: objects, units, CiA 402 patterns, EMCY codes),
cross-checked against the maxon EPOS2 50/5 EDS beside it (index, type, access, default).
The emulator (sim/epos2.py) and the driver (drivers/epos2.py) both use this module; the shipped EDS
(`write_eds`) is generated from `OBJECTS`.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

VENDOR_ID = 0x000000FB  # maxon motor ag (EDS DeviceInfo)
# Product/revision of the 70/10 are not public (epos2.md "Not confirmed"); assumed: the 50/5 scheme with
# hardware version 0x6320 and the same firmware 0x2126. The driver checks these; configure them for a real unit.
PRODUCT_CODE = 0x63200000
REVISION = 0x21260000
DEVICE_TYPE = 0x00020192  # CiA 402 servo drive (0x0192) [assumed; the EDS gives no default]

# NMT (CiA 301)
NMT_START, NMT_STOP, NMT_PREOP, NMT_RESET_NODE, NMT_RESET_COMM = 0x01, 0x02, 0x80, 0x81, 0x82
NMT_STATE_BOOTUP, NMT_STATE_STOPPED, NMT_STATE_OPERATIONAL, NMT_STATE_PREOP = 0x00, 0x04, 0x05, 0x7F
COB_NMT, COB_SYNC = 0x000, 0x080
COB_EMCY, COB_TPDO1, COB_RPDO1, COB_TPDO2, COB_RPDO2 = 0x080, 0x180, 0x200, 0x280, 0x300
COB_SDO_TX, COB_SDO_RX, COB_HEARTBEAT = 0x580, 0x600, 0x700
BOOT_TIME_S = 0.262  # boot-up frame after power-on / reset node (issue 4, measured figure)

# CiA 402 as the EPOS implements it (epos2.md §1.8): statusword values with bit 8 (offset current measured)
SW_NOT_READY = 0x0100
SW_SWITCH_ON_DISABLED = 0x0140
SW_READY_TO_SWITCH_ON = 0x0121
SW_SWITCHED_ON = 0x0123
SW_REFRESH = 0x4123
SW_MEASURE_INIT = 0x4133
SW_OPERATION_ENABLED = 0x0137
SW_QUICK_STOP_ACTIVE = 0x0117
SW_FAULT_REACTION_DISABLED = 0x010F
SW_FAULT_REACTION_ENABLED = 0x011F
SW_FAULT = 0x0108
SW_STATE_MASK = 0x417F  # bits that identify the state (EPOS keeps bit 8 and bit 14 meaningful)
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_FOLLOWING_ERROR = 1 << 13

CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_FAULT_RESET = 0x0080

MODE_CURRENT, MODE_VELOCITY, MODE_POSITION = -3, -2, -1
MODE_PROFILE_POSITION, MODE_PROFILE_VELOCITY, MODE_HOMING, MODE_INTERPOLATED = 1, 3, 6, 7

EMCY = {  # error code -> (name, error register bit mask) (epos2.md §1.9)
    0x0000: ("no error", 0x00), 0x1000: ("generic error", 0x01), 0x2310: ("over current", 0x02),
    0x3210: ("over voltage", 0x04), 0x3220: ("under voltage", 0x04), 0x4210: ("over temperature", 0x08),
    0x7320: ("position sensor", 0x20), 0x8110: ("CAN overrun (objects lost)", 0x10),
    0x8120: ("CAN passive mode", 0x10), 0x8130: ("CAN life guard / heartbeat", 0x10),
    0x81FD: ("CAN bus off", 0x10), 0x8210: ("CAN PDO length", 0x10), 0x8611: ("following error", 0x20),
    0xFF09: ("software position limit", 0x80), 0xFF0B: ("system overloaded", 0x20),
}

SDO_ABORT = {
    0x05040001: "command specifier not valid", 0x06010001: "read of a write-only object",
    0x06010002: "write to a read-only object", 0x06020000: "object does not exist",
    0x06040041: "object cannot be mapped to a PDO", 0x06070010: "data type / length mismatch",
    0x06090011: "sub-index does not exist", 0x06090030: "value range exceeded",
    0x08000020: "data cannot be stored (local control)", 0x08000022: "data cannot be stored (device state)",
    0x0F00FFC0: "wrong NMT state (maxon)",
}

# EDS data types
INT8, INT16, INT32, UINT8, UINT16, UINT32, VSTRING, UINT64 = 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x9, 0x1B
_SIZE = {INT8: 8, INT16: 16, INT32: 32, UINT8: 8, UINT16: 16, UINT32: 32, UINT64: 64}


@dataclass(frozen=True)
class Obj:
    index: int
    sub: int | None  # None: a plain variable (ObjectType 0x7 at sub-index 0)
    name: str
    dtype: int
    access: str  # ro, rw, rww, wo, const
    default: int | str | None = None
    low: int | None = None
    high: int | None = None
    pdo: bool = False
    unit: str = ""


def _rec(index, name, subs):
    return [(index, name, subs)]


def _pdo_comm(index, kind, n, cob_default):
    subs = [Obj(index, 0, "Highest sub-index supported", UINT8, "ro", 2 if kind == "Rx" else 3),
            Obj(index, 1, f"COB-ID used by {kind}PDO {n}", UINT32, "rw", cob_default),
            Obj(index, 2, "Transmission Type", UINT8, "rw", 0xFF)]
    if kind == "Tx":
        subs.append(Obj(index, 3, "Inhibit Time", UINT16, "rw", 10, unit="100 us"))
    return (index, f"{'Receive' if kind == 'Rx' else 'Transmit'} PDO {n} Parameter", subs)


def _pdo_map(index, kind, n, mapped):
    subs = [Obj(index, 0, f"Number of Mapped Application Objects in {kind}PDO {n}", UINT8, "rw", len(mapped), 0, 8)]
    for i in range(8):
        subs.append(Obj(index, i + 1, f"Mapped Object {i + 1} in {kind}PDO {n}", UINT32, "rw",
                        mapped[i] if i < len(mapped) else 0))
    return (index, f"{'Receive' if kind == 'Rx' else 'Transmit'} PDO {n} Mapping", subs)


VARIABLES = [
    Obj(0x1000, None, "Device Type", UINT32, "ro", DEVICE_TYPE),
    Obj(0x1001, None, "Error Register", UINT8, "ro", 0),
    Obj(0x1005, None, "COB-ID SYNC", UINT32, "rw", 0x80, 0x80, 0x80),
    Obj(0x1008, None, "Manufacturer Device Name", VSTRING, "const", "EPOS2 70/10"),
    Obj(0x100C, None, "Guard Time", UINT16, "rw", 0, unit="ms"),
    Obj(0x100D, None, "Life Time Factor", UINT8, "rw", 0),
    Obj(0x1014, None, "COB-ID EMCY", UINT32, "rw", "$NODEID+0x80"),
    Obj(0x1017, None, "Producer Heartbeat Time", UINT16, "rw", 0, unit="ms"),
    Obj(0x2030, None, "Current Mode Setting Value", INT16, "rww", 0, pdo=True, unit="mA"),
    Obj(0x2031, None, "Current Demand Value", INT16, "ro", 0, pdo=True, unit="mA"),
    Obj(0x2027, None, "Current Actual Value Averaged", INT16, "ro", 0, pdo=True, unit="mA"),
    Obj(0x2028, None, "Velocity Actual Value Averaged", INT32, "ro", 0, pdo=True, unit="rpm"),
    Obj(0x2062, None, "Position Mode Setting Value", INT32, "rww", 0, pdo=True, unit="qc"),
    Obj(0x20F4, None, "Following Error Actual Value", INT16, "ro", 0, pdo=True, unit="qc"),
    Obj(0x6040, None, "Controlword", UINT16, "rww", 0, pdo=True),
    Obj(0x6041, None, "Statusword", UINT16, "ro", 0, pdo=True),
    Obj(0x605E, None, "Fault Reaction Option Code", INT16, "rw", 2),
    Obj(0x6060, None, "Modes of Operation", INT8, "rww", 1, pdo=True),
    Obj(0x6061, None, "Modes of Operation Display", INT8, "ro", 0, pdo=True),
    Obj(0x6062, None, "Position Demand Value", INT32, "ro", 0, pdo=True, unit="qc"),
    Obj(0x6064, None, "Position Actual Value", INT32, "ro", 0, pdo=True, unit="qc"),
    Obj(0x6065, None, "Max Following Error", UINT32, "rww", 2000, pdo=True, unit="qc"),
    Obj(0x606C, None, "Velocity Actual Value", INT32, "ro", 0, pdo=True, unit="rpm"),
    Obj(0x6078, None, "Current Actual Value", INT16, "ro", 0, pdo=True, unit="mA"),
    Obj(0x607A, None, "Target Position", INT32, "rww", 0, pdo=True, unit="qc"),
    Obj(0x60FF, None, "Target Velocity", INT32, "rww", 0, pdo=True, unit="rpm"),
    Obj(0x6502, None, "Supported Drive Modes", UINT32, "ro", 0x0000006D),
]

RECORDS = [
    (0x1003, "Pre-defined Error Field", [Obj(0x1003, 0, "Number of Errors", UINT8, "rw", 0)] +
     [Obj(0x1003, i, f"Standard Error Field {i}", UINT32, "ro", 0) for i in range(1, 6)]),
    (0x1016, "Consumer Heartbeat Time", [Obj(0x1016, 0, "Number of Entries", UINT8, "ro", 2),
                                          Obj(0x1016, 1, "Consumer 1 Heartbeat Time", UINT32, "rw", 0),
                                          Obj(0x1016, 2, "Consumer 2 Heartbeat Time", UINT32, "rw", 0)]),
    (0x1018, "Identity Object", [Obj(0x1018, 0, "Number of Entries", UINT8, "ro", 4),
                                  Obj(0x1018, 1, "Vendor ID", UINT32, "ro", VENDOR_ID),
                                  Obj(0x1018, 2, "Product Code", UINT32, "ro", PRODUCT_CODE),
                                  Obj(0x1018, 3, "Revision Number", UINT32, "ro", REVISION),
                                  Obj(0x1018, 4, "Serial Number", UINT32, "ro", 0)]),
    _pdo_comm(0x1400, "Rx", 1, "$NODEID+0x200"), _pdo_comm(0x1401, "Rx", 2, "$NODEID+0x300"),
    _pdo_comm(0x1402, "Rx", 3, "$NODEID+0x400"), _pdo_comm(0x1403, "Rx", 4, "$NODEID+0x500"),
    _pdo_map(0x1600, "Rx", 1, [0x60400010]), _pdo_map(0x1601, "Rx", 2, [0x60400010, 0x60600008]),
    _pdo_map(0x1602, "Rx", 3, [0x60400010, 0x607A0020]), _pdo_map(0x1603, "Rx", 4, [0x60400010, 0x60FF0020]),
    _pdo_comm(0x1800, "Tx", 1, "$NODEID+0x40000180"), _pdo_comm(0x1801, "Tx", 2, "$NODEID+0xC0000280"),
    _pdo_comm(0x1802, "Tx", 3, "$NODEID+0xC0000380"), _pdo_comm(0x1803, "Tx", 4, "$NODEID+0xC0000480"),
    _pdo_map(0x1A00, "Tx", 1, [0x60410010]), _pdo_map(0x1A01, "Tx", 2, [0x60410010, 0x60610008]),
    _pdo_map(0x1A02, "Tx", 3, [0x60410010, 0x60640020]), _pdo_map(0x1A03, "Tx", 4, [0x60410010, 0x606C0020]),
    (0x2210, "Sensor Configuration", [Obj(0x2210, 0, "Number of Entries", UINT8, "ro", 4),
                                       Obj(0x2210, 1, "Pulse Number Incremental Encoder 1", UINT32, "rw", 500, 16, 2500000),
                                       Obj(0x2210, 2, "Position Sensor Type", UINT16, "rw", 1),
                                       Obj(0x2210, 3, "Reserved", UINT16, "rw", 0),
                                       Obj(0x2210, 4, "Position Sensor Polarity", UINT16, "rw", 0)]),
    (0x60F6, "Current Control Parameter Set", [Obj(0x60F6, 0, "Number of Entries", UINT8, "ro", 2),
                                                Obj(0x60F6, 1, "Current Regulator P-Gain", INT16, "rww", 300, pdo=True),
                                                Obj(0x60F6, 2, "Current Regulator I-Gain", INT16, "rww", 100, pdo=True)]),
    (0x60FB, "Position Control Parameter Set", [Obj(0x60FB, 0, "Number of Entries", UINT8, "ro", 5),
                                                 Obj(0x60FB, 1, "Position Regulator P-Gain", INT16, "rww", 150, pdo=True),
                                                 Obj(0x60FB, 2, "Position Regulator I-Gain", INT16, "rww", 10, pdo=True),
                                                 Obj(0x60FB, 3, "Position Regulator D-Gain", INT16, "rww", 200, pdo=True),
                                                 Obj(0x60FB, 4, "Velocity Feed Forward Factor", UINT16, "rww", 0, pdo=True),
                                                 Obj(0x60FB, 5, "Acceleration Feed Forward Factor", UINT16, "rww", 0, pdo=True)]),
    # 70/10 rating (epos2.md §1.6 gives the 50/5 limits 5000/10000 mA): 10 A continuous, 25 A peak [probable, not verified]
    (0x6410, "Motor Data", [Obj(0x6410, 0, "Number of Entries", UINT8, "ro", 5),
                            Obj(0x6410, 1, "Continuous Current Limit", UINT16, "rww", 10000, 0, 10000, pdo=True, unit="mA"),
                            Obj(0x6410, 2, "Output Current Limit", UINT16, "rww", 25000, 0, 25000, pdo=True, unit="mA"),
                            Obj(0x6410, 3, "Pole Pair Number", UINT8, "rw", 1, 1, 255),
                            Obj(0x6410, 4, "Maximal Motor Speed", UINT32, "rw", 25000, 1, 100000, unit="rpm"),
                            Obj(0x6410, 5, "Thermal Time Constant Winding", UINT16, "rw", 40, 1, 5400, unit="0.1 s")]),
]


def all_objects() -> list[Obj]:
    out = list(VARIABLES)
    for _, _, subs in RECORDS:
        out.extend(subs)
    return out


def pdo_entry(index: int, sub: int, bits: int) -> int:
    return (index << 16) | (sub << 8) | bits


def dtype_bits(dtype: int) -> int:
    return _SIZE[dtype]


def _fmt(v):
    if isinstance(v, str):
        return v
    return f"0x{v:X}" if v > 9 else str(v)


def eds_text() -> str:
    """The project's EDS for the emulated EPOS2 70/10, generated from OBJECTS (CiA 306 layout)."""
    lines = ["[FileInfo]", "FileName=epos2_70_10.eds", "FileVersion=1", "FileRevision=0",
             "Description=EDS of the emulated maxon EPOS2 70/10 (nancy-rig), generated from rig/epos2.py",
             "EDSVersion=4.0", "CreatedBy=nancy-rig", "",
             "[DeviceInfo]", "VendorName=maxon motor ag", f"VendorNumber=0x{VENDOR_ID:08X}", "ProductName=EPOS2 70/10",
             f"ProductNumber=0x{PRODUCT_CODE:08X}", f"RevisionNumber=0x{REVISION:08X}", "OrderCode=375711",
             "BaudRate_1000=1", "BaudRate_800=1", "BaudRate_500=1", "BaudRate_250=1", "BaudRate_125=1",
             "BaudRate_50=1", "BaudRate_20=1", "BaudRate_10=0", "SimpleBootUpSlave=1", "Granularity=8",
             "NrOfRXPDO=4", "NrOfTXPDO=4", "LSS_Supported=1", ""]
    mandatory = [0x1000, 0x1001, 0x1018]
    records = {r[0] for r in RECORDS}
    indexes = sorted({o.index for o in VARIABLES} | records)
    optional = [i for i in indexes if i < 0x2000 and i not in mandatory]
    manufacturer = [i for i in indexes if 0x2000 <= i < 0x6000]
    device = [i for i in indexes if i >= 0x6000]
    for title, group in (("MandatoryObjects", mandatory), ("OptionalObjects", optional + device),
                         ("ManufacturerObjects", manufacturer)):
        lines += [f"[{title}]", f"SupportedObjects={len(group)}"]
        lines += [f"{i + 1}=0x{idx:04X}" for i, idx in enumerate(group)] + [""]
    by_index = {o.index: o for o in VARIABLES}
    rec_by_index = {r[0]: r for r in RECORDS}
    for idx in indexes:
        if idx in by_index:
            lines += [f"[{idx:04X}]"] + _var_lines(by_index[idx]) + [""]
        else:
            _, name, subs = rec_by_index[idx]
            lines += [f"[{idx:04X}]", f"SubNumber={len(subs)}", f"ParameterName={name}", "ObjectType=0x9", ""]
            for o in subs:
                lines += [f"[{idx:04X}sub{o.sub:X}]"] + _var_lines(o) + [""]
    return "\n".join(lines)


def _var_lines(o: Obj) -> list[str]:
    out = [f"ParameterName={o.name}", "ObjectType=0x7", f"DataType=0x{o.dtype:X}", f"AccessType={o.access}"]
    if o.default is not None:
        out.append(f"DefaultValue={_fmt(o.default)}")
    if o.low is not None:
        out.append(f"LowLimit={_fmt(o.low)}")
    if o.high is not None:
        out.append(f"HighLimit={_fmt(o.high)}")
    out.append(f"PDOMapping={int(o.pdo)}")
    return out


EDS_PATH = Path(__file__).with_name("epos2_70_10.eds")


def write_eds(path: Path = EDS_PATH) -> Path:
    path.write_text(eds_text())
    return path


def load_od(node_id: int, path: Path | str = EDS_PATH):
    """The object dictionary as the `canopen` library parses it (import_od of the EDS)."""
    import canopen
    return canopen.import_od(str(path), node_id)


def sw_state(statusword: int) -> int:
    """The statusword reduced to its state pattern (compare with the SW_* values)."""
    return statusword & SW_STATE_MASK
