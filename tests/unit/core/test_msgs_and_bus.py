"""Schemas against an independent CDR decoder, and the CAN bit timing against the reference tables."""
import math

import can
import pytest
from mcap_ros2._dynamic import generate_dynamic

from core import msgs, topics
from executors.deterministic import DeterministicExecutor
from canbus.bittiming import frame_bits, nominal_bits, worst_case_bits


@pytest.mark.parametrize("mt", [t for t in msgs.ALL.values() if t.name.startswith(msgs.PACKAGE)], ids=lambda m: m.short_name)
def test_cdr_payload_decodes_with_mcap_ros2(mt):
    values = {}
    for name, ftype in mt.fields:
        values[name] = {"string": "wrist", "float64": 1.25, "bool": True, "string[]": ["a", "bc"],
                        "float64[]": [0.5, -2.0]}.get(ftype, 7)
    msg = mt(**values)
    payload = mt.encode(msg)
    oracle = generate_dynamic(mt.name, mt.schema_text)[mt.name](payload)
    for name, _ in mt.fields:
        assert getattr(oracle, name) == values[name], name
    assert mt.decode(payload) == msg
    assert msgs.stamp_of(payload) == 7


@pytest.mark.parametrize("frame", [
    dict(id=0x181, data=b"\x37\x06\x10\x27\x00\x00", dlc=6),
    dict(id=0x1ABCDEF0, is_extended=True, data=b"", dlc=0),
    dict(id=0x701, is_rtr=True, data=b"", dlc=1),
    dict(id=0, is_error=True, data=b"\xff" * 8, dlc=8),
])
def test_a_can_frame_is_ros2s_can_msgs_frame(frame):
    """The bus channel's schema is ROS 2's can_msgs/msg/Frame: the independent decoder reads it field by field."""
    msg = msgs.CanFrame(stamp_ns=12_345_678_901, frame_id="can0", **frame)
    payload = msgs.CanFrame.encode(msg)
    oracle = generate_dynamic("can_msgs/msg/Frame", msgs.CanFrame.schema_text)["can_msgs/msg/Frame"](payload)
    assert (oracle.header.stamp.sec, oracle.header.stamp.nanosec, oracle.header.frame_id) == (12, 345_678_901, "can0")
    assert (oracle.id, oracle.is_rtr, oracle.is_extended, oracle.is_error, oracle.dlc) == (
        frame["id"], frame.get("is_rtr", False), frame.get("is_extended", False), frame.get("is_error", False), frame["dlc"])
    assert bytes(oracle.data) == frame["data"].ljust(8, b"\0")
    assert msgs.CanFrame.decode(payload) == msg and msgs.CanFrame.stamp_of(payload) == 12_345_678_901
    seen = can.Message(arbitration_id=frame["id"], data=frame["data"] or None, dlc=frame["dlc"],
                       is_extended_id=frame.get("is_extended", False), is_remote_frame=frame.get("is_rtr", False),
                       is_error_frame=frame.get("is_error", False))
    assert msgs.CanFrame.encode_can(12_345_678_901, "can0", seen) == payload   # the bus log's path: the same bytes
    with pytest.raises(msgs.SchemaError):
        msgs.CanFrame.decode(payload[:-1])


def test_malformed_payload_is_a_schema_error():
    good = msgs.JointState.encode(msgs.JointState(name="wrist"))
    for bad in (b"", good[:-3], b"\x00\x00\x00\x00" + good[4:], good + b"\x00" * 8):
        with pytest.raises(msgs.SchemaError):
            msgs.JointState.decode(bad)


def test_every_topic_maps_to_its_type():
    assert topics.msgtype_for_key("nancy/r/joint/wrist/state") is msgs.JointState
    assert topics.msgtype_for_key("nancy/r/wrench/wrist_ft") is msgs.Wrench
    with pytest.raises(KeyError):
        topics.msgtype_for_key("nancy/r/nothing/here")


def _bits_by_hand(arb_id: int, data: bytes, extended: bool = False, remote: bool = False, dlc: int | None = None) -> int:
    """Independent bit-level oracle: build the frame bit by bit (ISO 11898-1 field order), CRC-15 bitwise, count
    stuff bits."""
    dlc = len(data) if dlc is None else dlc
    if extended:
        bits = [0] + [(arb_id >> i) & 1 for i in range(28, 17, -1)] + [1, 1] + [(arb_id >> i) & 1 for i in range(17, -1, -1)]
        bits += [int(remote), 0, 0]          # RTR, r1, r0
    else:
        bits = [0] + [(arb_id >> i) & 1 for i in range(10, -1, -1)] + [int(remote), 0, 0]   # RTR, IDE, r0
    bits += [(dlc >> i) & 1 for i in range(3, -1, -1)]
    data = b"" if remote else data
    for byte in data:
        bits += [(byte >> i) & 1 for i in range(7, -1, -1)]
    crc = 0
    for b in bits:
        nxt = ((crc >> 14) & 1) ^ b
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    bits += [(crc >> i) & 1 for i in range(14, -1, -1)]
    stuffed, run, last = 0, 0, None
    for b in bits:
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            stuffed += 1
            last, run = 1 - b, 1
    return len(bits) + stuffed + 13


@pytest.mark.parametrize("arb_id,data", [(0x080, b""), (0x701, b"\x05"), (0x181, bytes(8)), (0x181, b"\xff" * 8),
                                         (0x201, b"\x0f\x00\x10\x27\x00\x00\x00\x00"), (0x7F0, b"\x00\x01\x80\x00\x7f\xff\x12\x34")])
def test_frame_bits_match_bit_level_oracle_and_bounds(arb_id, data):
    n = frame_bits(arb_id, len(data), data)
    assert n == _bits_by_hand(arb_id, data)
    assert nominal_bits(len(data)) <= n <= worst_case_bits(len(data))
    assert nominal_bits(8) == 111 and worst_case_bits(8) == 135 and worst_case_bits(0) == 55  # docs/reference/epos2.md §4


def test_frame_bits_match_the_oracle_on_random_frames_of_every_kind():
    import random
    rnd = random.Random(7)
    for _ in range(3000):
        extended, remote = rnd.random() < 0.3, rnd.random() < 0.1
        arb = rnd.randrange(1 << 29) if extended else rnd.randrange(1 << 11)
        dlc = rnd.randrange(9)
        data = bytes(rnd.choice((0, 0xFF, rnd.randrange(256))) for _ in range(dlc))   # runs of equal bits too
        assert frame_bits(arb, dlc, data, extended, remote) == _bits_by_hand(arb, data, extended, remote, dlc), \
            (hex(arb), data.hex(), extended, remote)


def test_frame_bits_stay_exact_through_the_caches_bound_and_the_cache_stays_small():
    """Sensor data and TxPDOs rarely repeat: the cache is cleared at its bound (a large one stalled the loop in the
    garbage collector) and every value after a clear is still the oracle's."""
    import random
    from canbus import bittiming
    rnd = random.Random(3)
    frames = [(0x1A0 + rnd.randrange(2), bytes(rnd.randrange(256) for _ in range(8)))
              for _ in range(3 * bittiming.BITS_CACHE_SIZE)]
    for arb, data in frames + frames[:50]:          # the last 50 again: hits or recomputed after a clear
        assert frame_bits(arb, 8, data) == _bits_by_hand(arb, data)
        assert len(bittiming._BITS_CACHE) <= bittiming.BITS_CACHE_SIZE


def test_segment_arbitration_order_timing_and_load():
    ex = DeterministicExecutor()
    a, b, listener = ex.can("can0"), ex.can("can0"), ex.can("can0")
    got = []
    listener.on_frame(lambda m: got.append((m.arbitration_id, round(m.timestamp * 1e9))))
    frames = [can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False) for i in (0x300, 0x100, 0x200)]
    ex.call_at(1000, lambda: (a.send(frames[0]), b.send(frames[1]), a.send(frames[2])))
    ex.run(10_000_000)
    # three frames queued at the same instant contend: lowest identifier first, one after the other
    assert [g[0] for g in got] == [0x100, 0x200, 0x300]
    seg = ex.segments["can0"]
    t = 1000
    for (arb, t_end), f in zip(got, [frames[1], frames[2], frames[0]]):
        t += frame_bits(f.arbitration_id, 8, bytes(8)) * 1000  # 1 us per bit at 1 Mbit/s
        assert t_end == t
    assert seg.frames == 3 and seg.arbitrations_lost == 2 + 1
    assert math.isclose(seg.busy_ns, t - 1000)
    assert 0 < seg.load() < 1


@pytest.mark.parametrize("mt", [msgs.TrialSample, msgs.ArmTruth, msgs.ArmControllerState, msgs.JointState])
def test_many_messages_at_once_are_the_bytes_of_each_encoded_alone(mt):
    import numpy as np
    rng = np.random.default_rng(7)
    for n, k in ((1, 2), (5, 0), (37, 3), (200, 6)):
        cols, fixed = {"stamp_ns": rng.integers(0, 2 ** 62, n)}, {}
        for fname, ftype in mt.fields[2:]:
            if ftype == "float64":
                cols[fname] = rng.normal(size=n) * 10.0 ** rng.integers(-9, 9, n)
            elif ftype == "float64[]":
                cols[fname] = np.where(rng.random((n, k)) < 0.05, np.nan, rng.normal(size=(n, k)))
            elif ftype in ("uint32", "int32", "uint8"):
                cols[fname] = rng.integers(0, 200, n)
            elif ftype == "string":
                fixed[fname] = "position_based_zero_force"[:n % 25]
            elif ftype == "string[]":
                fixed[fname] = ["x_d", "C_h_hat"][:k % 3]
            else:
                fixed[fname] = msgs._DEFAULTS.get(ftype, 0)
        many = mt.encode_many(n, **cols, **fixed)
        alone = [mt.encode(mt(**{f: (c[i].tolist()) for f, c in cols.items()}, **fixed)) for i in range(n)]
        assert many == alone
        assert [mt.decode(p).stamp_ns for p in many] == cols["stamp_ns"].tolist()
    assert msgs.TrialSample.encode_many(0, t=np.zeros(0)) == []
    with pytest.raises(msgs.SchemaError, match="no field 'speed'"):
        msgs.TrialSample.encode_many(2, speed=np.zeros(2))
    with pytest.raises(msgs.SchemaError, match="trial needs uint32 values"):
        msgs.TrialSample.encode_many(2, trial=np.array([1, -1]))
