"""Emulated maxon EPOS2 70/10: a CANopen slave on the rig's CAN bus, driving the simulated motor.

Built on the `canopen` package where it is sound (the object dictionary parsed from the project's EDS, its SDO
server with expedited and segmented transfers) plus everything its LocalNode lacks (docs/reference/epos2.md §2.1),
each a part of the node (sim/epos2/device.py):

- NMT (CiA 301): boot-up `boot_time_s` after power-on / reset node, reset communication, the NMT state gating
  SDO (pre-op, operational) and PDO (operational); heartbeat producer 0x1017 and consumer 0x1016; node
  guarding with the toggle bit when the heartbeat is off, life guarding 0x100C x 0x100D. Consumer and life
  guarding timeouts raise EMCY 0x8130 and the fault reaction.
- PDOs: four RxPDOs and TxPDOs configured by SDO: COB-ID valid bit, transmission type (synchronous every n-th
  SYNC, acyclic synchronous 0, RTR 252/253, event driven 254/255 with inhibit time), RTR-allowed bit; mapping
  changes only in pre-operational with the PDO's sub 0 at 0; PDO length error EMCY 0x8210.
- SDO: the CiA 301 aborts (canopen's server) plus limits (value too high / too low), read-only, wrong NMT
  state (maxon 0x0F00FFC0) and device state (0x08000022); a configurable response delay.
- EMCY with the error register 0x1001 and the history 0x1003 (cleared by writing 0), fault reset on the
  controlword bit-7 rising edge.
- CiA 402 with the EPOS2's statusword values, refresh and measure-init on enabling, quick stop with 0x6085,
  the fault reaction 0x605E, and all EPOS2 modes: current (-3), velocity (-2), position (-1), profile
  position (1), profile velocity (3), homing (6: current-threshold and index methods, actual position),
  interpolated position (7, PVT buffer 0x20C1).
- The drive: PI current loop at 10 kHz (0x60F6) on the winding's R-L with back-EMF and supply limit, PI
  velocity and PID position loops at 1 kHz (0x60F9, 0x60FB) in firmware units (devices.epos2.GAIN_UNITS),
  continuous and peak current limits with the winding's thermal time constant (0x6410), following error
  (0x6065, EMCY 0x8611), software position limits (0x607D, EMCY 0xFF09), the encoder in quadcounts, the
  velocity estimated from quadcount differences per 1 ms, the averaged values 0x2027/0x2028.
- Fault injection for tests: drop or delay its frames, stop answering, bus-off, boot into CAN-passive
  fault 0x8120, over-current, encoder failure.
"""
from sim.epos2.device import Epos2Emulator

__all__ = ["Epos2Emulator"]
