"""PDOs of the emulated EPOS2 (CiA 301): four RxPDOs and four TxPDOs as their communication and mapping records
say: the COB-ID's valid bit, the transmission type (synchronous every n-th SYNC, acyclic synchronous 0, RTR-only
252/253, event driven 254/255 with the inhibit time), the RTR-allowed bit; synchronous RxPDOs are applied at the
next SYNC; a short RxPDO is a PDO length error (EMCY 0x8210)."""
from __future__ import annotations

from canopen.sdo.exceptions import SdoAbortedError


class Pdo:
    def __init__(self, dev):
        self.dev = dev
        self._tables_gen = -1
        self._tables_cache: dict = {}
        self.reset()

    def reset(self) -> None:
        self.sync_count = 0
        self._pending_rpdo: dict[int, bytes] = {}
        self._tpdo_last: dict[int, bytes] = {}
        self._tpdo_sent_ns: dict[int, int] = {}
        self._tpdo_sampled: dict[int, bytes] = {}

    def clear_pending(self) -> None:
        self._pending_rpdo.clear()

    def entering_operational(self) -> None:
        self._tpdo_last.clear()  # event-driven TxPDOs are sent once on entering operational

    def _tables(self) -> dict:
        """Mappings and RxPDO COB-IDs as the communication objects say now (rebuilt after any write to them)."""
        od = self.dev.od
        if self._tables_gen != od.comm_generation:
            self._tables_cache = {}
            self._tables_gen = od.comm_generation
        return self._tables_cache

    def mapping(self, map_index: int) -> list[tuple[int, int, int]]:
        tables = self._tables()
        hit = tables.get(map_index)
        if hit is None:
            v = self.dev.od.value
            hit = tables[map_index] = [((e := v(map_index, i)) >> 16, (e >> 8) & 0xFF, e & 0xFF)
                                       for i in range(1, v(map_index, 0) + 1)]
        return hit

    def rpdo_number(self, cob: int) -> int | None:
        """Which valid RxPDO listens on this COB-ID."""
        tables = self._tables()
        cobs = tables.get("rpdo")
        if cobs is None:
            cobs = tables["rpdo"] = {}
            for n in reversed(range(4)):   # the lowest-numbered RxPDO wins a shared COB-ID
                cob_id = self.dev.od.value(0x1400 + n, 1)
                if not cob_id & 0x80000000:
                    cobs[cob_id & 0x7FF] = n
        return cobs.get(cob)

    def on_rpdo(self, n: int, data: bytes) -> None:
        need = sum(bits for _, _, bits in self.mapping(0x1600 + n)) // 8
        if len(data) < need:
            self.dev.emcy.emergency(0x8210)  # PDO length error: the frame is not applied
            return
        if self.dev.od.value(0x1400 + n, 2) <= 240:
            self._pending_rpdo[n] = data  # synchronous: applied at the next SYNC
        else:
            self._apply_rpdo(n, data)

    def _apply_rpdo(self, n: int, data: bytes) -> None:
        off = 0
        for index, sub, bits in self.mapping(0x1600 + n):
            size = bits // 8
            try:
                self.dev.od.set_data(index, sub, data[off:off + size])
            except SdoAbortedError:
                pass  # an out-of-range value by PDO is ignored, as it would be refused by SDO
            off += size

    def _tpdo_data(self, n: int) -> bytes:
        tables = self._tables()
        key = ("pack", n)
        pack = tables.get(key, False)
        if pack is False:
            pack = tables[key] = self.dev.od.live_packer(self.mapping(0x1A00 + n))
        data = pack() if pack is not None else None
        if data is None:
            data = b"".join(self.dev.od.get_data(i, s) for i, s, _ in self.mapping(0x1A00 + n))
        return data

    def _synchronous(self) -> list[tuple[int, int, int]]:
        """(TxPDO number, COB-ID, transmission type) of the valid TxPDOs a SYNC concerns (types 0..240 and 252),
        as the communication objects say now."""
        tables = self._tables()
        hit = tables.get("sync")
        if hit is None:
            v = self.dev.od.value
            hit = tables["sync"] = [(n, v(0x1800 + n, 1) & 0x7FF, v(0x1800 + n, 2)) for n in range(4)
                                    if not v(0x1800 + n, 1) & 0x80000000 and (v(0x1800 + n, 2) <= 240
                                                                             or v(0x1800 + n, 2) == 252)]
        return hit

    def on_sync(self) -> None:
        send = self.dev.send
        self.sync_count += 1
        if self._pending_rpdo:
            for n, data in sorted(self._pending_rpdo.items()):
                self._apply_rpdo(n, data)
            self._pending_rpdo.clear()
        for n, cob, trans in self._synchronous():
            if 1 <= trans <= 240:
                if self.sync_count % trans == 0:
                    send(cob, self._tpdo_data(n))
            elif trans == 0:
                data = self._tpdo_data(n)
                if data != self._tpdo_last.get(n):
                    self._tpdo_last[n] = data
                    send(cob, data)
            else:   # 252: sampled at the SYNC, sent on its remote frame
                self._tpdo_sampled[n] = self._tpdo_data(n)

    def on_remote(self, cob: int) -> None:
        """A remote frame for a TxPDO whose RTR-allowed bit is clear: the sampled (252) or the present data."""
        v = self.dev.od.value
        for n in range(4):
            cob_id = v(0x1800 + n, 1)
            if cob == cob_id & 0x7FF and not cob_id & 0xC0000000:
                trans = v(0x1800 + n, 2)
                data = self._tpdo_sampled.get(n) if trans == 252 else None
                self.dev.send(cob, data if data is not None else self._tpdo_data(n))

    def _event_driven(self) -> list[tuple[int, int, int]]:
        """(TxPDO number, COB-ID, inhibit time in ns) of the valid event-driven TxPDOs (254/255), as the
        communication objects say now."""
        tables = self._tables()
        hit = tables.get("event")
        if hit is None:
            v = self.dev.od.value
            hit = tables["event"] = [(n, v(0x1800 + n, 1), v(0x1800 + n, 3) * 100_000) for n in range(4)
                                     if not v(0x1800 + n, 1) & 0x80000000 and v(0x1800 + n, 2) >= 254]
        return hit

    def event_tpdos(self) -> None:
        """Event-driven TxPDOs (254/255): sent on a change of their data, not sooner than the inhibit time."""
        events = self._event_driven()
        if not events:
            return
        now = self.dev.ctx.now_ns()
        for n, cob, inhibit_ns in events:
            data = self._tpdo_data(n)
            if data == self._tpdo_last.get(n):
                continue
            if now - self._tpdo_sent_ns.get(n, -inhibit_ns) < inhibit_ns:
                continue
            self._tpdo_last[n] = data
            self._tpdo_sent_ns[n] = now
            self.dev.send(cob & 0x7FF, data)
