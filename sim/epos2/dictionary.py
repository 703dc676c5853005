"""The object dictionary of the emulated EPOS2 as canopen's SDO server sees it: `get_data` / `set_data` over the
EDS's objects (devices/epos2.py), the stored values, the drive's live values, and the checks a write passes."""
from __future__ import annotations

import struct

from canopen.objectdictionary import NUMBER_TYPES, ODVariable
from canopen.sdo.exceptions import SdoAbortedError

from devices import epos2 as E

PDO_COMM = frozenset(range(0x1400, 0x1404)) | frozenset(range(0x1800, 0x1804))
PDO_MAP = frozenset(range(0x1600, 0x1604)) | frozenset(range(0x1A00, 0x1A04))
_PACK_CODES = {0x02: "b", 0x03: "h", 0x04: "l", 0x05: "B", 0x06: "H", 0x07: "L"}   # CiA 301 INTEGER8 .. UNSIGNED32
_REGISTERS = {t: (struct.calcsize("<" + c) * 8, c.islower()) for t, c in _PACK_CODES.items()}   # type -> bits, signed


class Dictionary:
    """Constant model (the EDS's `object_dictionary`) apart from the node's data (`data_store`, bytes by index and
    sub-index). `live` answers the objects whose value the drive computes; `on_write(index, sub, value)` gets every
    accepted write after it is stored."""

    def __init__(self, node_id: int, live, check_write, on_write, watched: frozenset = frozenset(),
                 on_comm_change=lambda: None):
        self.object_dictionary = E.load_od(node_id)
        self.data_store: dict[int, dict[int, bytes]] = {}
        self._cache: dict = {}
        self._vars: dict = {}
        self.comm_generation = 0   # changes with every write to a communication object (< 0x2000): PDO tables
        self.generation = 0        # changes with every write to a `watched` object: values the drive derives once
        self._watched = watched
        self._on_comm_change = on_comm_change   # called after every change of a communication object
        self._live = live
        self._check_write = check_write
        self._on_write = on_write

    def var(self, index: int, sub: int = 0) -> ODVariable:
        obj = self.object_dictionary[index]
        return obj if isinstance(obj, ODVariable) else obj[sub]

    def value(self, index: int, sub: int = 0) -> int:
        """The stored value of an object (its EDS default, or 0 for none). Cached: invalidated on writes."""
        key = (index, sub)
        v = self._cache.get(key)
        if v is None:
            obj = self.var(index, sub)
            raw = self.data_store.get(index, {}).get(sub)
            if raw is not None:
                v = obj.decode_raw(raw)
            else:
                v = obj.default if isinstance(obj.default, int) else 0
            self._cache[key] = v
        return v

    def store(self, index: int, sub: int, value) -> None:
        """The drive sets an object itself (no checks, no side effects)."""
        self.data_store.setdefault(index, {})[sub] = self.var(index, sub).encode_raw(value)
        self._cache.pop((index, sub), None)
        if index in self._watched:
            self.generation += 1
        if index < 0x2000:
            self.comm_generation += 1
            self._on_comm_change()

    def clear(self, below: int | None = None) -> None:
        """Forget the stored values: all of them (power-on), or the communication objects below `below`."""
        for index in list(self.data_store):
            if below is None or index < below:
                del self.data_store[index]
        self._cache.clear()
        self.generation += 1
        self.comm_generation += 1
        self._on_comm_change()

    def _find(self, index: int, sub: int) -> ODVariable:
        obj = self._vars.get((index, sub))
        if obj is None:
            obj = self._vars[(index, sub)] = self._lookup(index, sub)   # the model is constant: found once
        return obj

    def _lookup(self, index: int, sub: int) -> ODVariable:
        if index not in self.object_dictionary:
            raise SdoAbortedError(0x06020000)
        obj = self.object_dictionary[index]
        if not isinstance(obj, ODVariable):
            if sub not in obj:
                raise SdoAbortedError(0x06090011)
            obj = obj[sub]
        return obj

    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        obj = self._find(index, subindex)
        if check_readable and not obj.readable:
            raise SdoAbortedError(0x06010001)
        value = self._live(index, subindex)
        if value is not None:
            register = _REGISTERS.get(obj.data_type)
            if register is not None:   # an integer register keeps its low bits: a counter past its range wraps, as
                bits, signed = register   # the firmware's does, instead of failing the frame that reads it
                value = int(value) & ((1 << bits) - 1)
                if signed and value >> (bits - 1):
                    value -= 1 << bits
            return obj.encode_raw(value)
        stored = self.data_store.get(index, {}).get(subindex)
        if stored is not None:
            return stored
        for v in (obj.value, obj.default):
            if v is not None:
                return obj.encode_raw(v)
        return obj.encode_raw("" if obj.data_type == E.VSTRING else 0)  # no EDS default: the power-on value is 0

    def live_packer(self, entries):
        """`b"".join(get_data(i, s) for i, s, _ in entries)` as one struct.pack, for a PDO mapping of live integer
        objects: a function returning the bytes, or None where `get_data` would do otherwise (a value that is not
        live now, or outside the object's range or type: the caller then takes `get_data`). None for a mapping with
        another kind of object."""
        objs = [self._find(i, s) for i, s, _ in entries]
        if not objs or any(o.data_type not in _PACK_CODES for o in objs):
            return None
        packer = struct.Struct("<" + "".join(_PACK_CODES[o.data_type] for o in objs))
        keys = [(i, s, -(1 << 64) if o.min is None else o.min, 1 << 64 if o.max is None else o.max)
                for (i, s, _), o in zip(entries, objs)]
        live = self._live

        def pack():
            values = []
            for i, s, lo, hi in keys:
                v = live(i, s)
                if v is None:
                    return None
                v = int(v)
                if not lo <= v <= hi:
                    return None
                values.append(v)
            try:
                return packer.pack(*values)
            except struct.error:
                return None
        return pack

    def set_data(self, index: int, subindex: int, data: bytes, check_writable: bool = False) -> None:
        obj = self._find(index, subindex)
        if check_writable and not obj.writable:
            raise SdoAbortedError(0x06010002)
        if obj.data_type in NUMBER_TYPES and 8 * len(data) != len(obj):
            raise SdoAbortedError(0x06070010)
        value = obj.decode_raw(data)
        if isinstance(value, int):
            if obj.max is not None and value > obj.max:
                raise SdoAbortedError(0x06090031)
            if obj.min is not None and value < obj.min:
                raise SdoAbortedError(0x06090032)
        self._check_write(index, subindex, value)
        self._cache.pop((index, subindex), None)
        self.data_store.setdefault(index, {})[subindex] = bytes(data)
        if index in self._watched:
            self.generation += 1
        if index < 0x2000:
            self.comm_generation += 1
            self._on_comm_change()
        self._on_write(index, subindex, value)
