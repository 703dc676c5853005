"""Logs of another version of the rig (core/mcaplog.py, core/msgs.py `decode_logged`): a message is read by the schema
its log holds, so a DriverStatus written before this version added three fields still decodes, whole or salvaged,
and `recover` keeps that schema."""
from __future__ import annotations

import pytest

from core import msgs, topics
from core.mcaplog import LogWriter, other_schema_types, read_log, read_log_report, recover

KEY = topics.key("r", topics.DRIVER_STATUS)
NEW = ("latency_max_us", "period_min_us", "period_max_us")   # the fields DriverStatus gained on 2026-12-24
OLD = msgs.MsgType("DriverStatus", [(f, t) for f, t in msgs.DriverStatus.fields[2:] if f not in NEW], "Driver counters")


def _old_log(path, n=2_000):
    w = LogWriter(path, {"scenario": "demo"}, chunk_size=16 * 1024)
    cid = w.channel_for(KEY, OLD.schema_text)
    for k in range(n):
        payload = OLD.encode(OLD(stamp_ns=k + 1, seq=k + 1, cycles=k, missed_cycles=k // 100, latency_p50_us=200.0,
                                 latency_p99_us=250.0 + k, period_p50_us=1000.0, state="ready", reason=""))
        w._writer.add_message(cid, k + 10, payload, k + 1, k + 1)
    w.close()


def test_an_older_logs_status_decodes_by_its_own_schema_with_the_new_fields_at_their_defaults(tmp_path, capsys):
    from rig.cli import main
    path = tmp_path / "old.mcap"
    _old_log(path)
    assert main(["log", "info", str(path)]) == 0
    assert "schemas: DriverStatus written by another version of the rig" in capsys.readouterr().out
    messages, truncated = read_log(path)
    assert not truncated and len(messages) == 2_000
    assert messages[0].schema == OLD.schema_text != msgs.DriverStatus.schema_text
    with pytest.raises(msgs.SchemaError):   # today's layout alone cannot read it
        msgs.DriverStatus.decode(messages[0].data)
    st = messages[1234].decode()
    assert type(st) is msgs.DriverStatus.cls
    assert (st.cycles, st.missed_cycles, st.latency_p99_us, st.state) == (1234, 12, 1484.0, "ready")
    assert (st.latency_max_us, st.period_min_us, st.period_max_us) == (0.0, 0.0, 0.0)


def test_a_truncated_older_log_decodes_too_and_recover_keeps_its_schema(tmp_path):
    path = tmp_path / "old.mcap"
    _old_log(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    messages, report = read_log_report(cut)
    assert report.truncated and 200 < len(messages) < 1_800
    assert messages[-1].decode().cycles == len(messages) - 1
    out = tmp_path / "recovered.mcap"
    assert recover(cut, out) == len(messages)
    again, truncated = read_log(out)
    assert not truncated and again[0].schema == OLD.schema_text
    assert [m.decode().latency_p99_us for m in again[:3]] == [250.0, 251.0, 252.0]


def test_this_versions_log_decodes_by_its_own_layout_and_a_foreign_schema_line_is_refused(tmp_path):
    path = tmp_path / "new.mcap"
    w = LogWriter(path)
    w.write(KEY, msgs.DriverStatus.encode(msgs.DriverStatus(stamp_ns=5, seq=1, latency_max_us=321.0, state="ready")), 5)
    w.close()
    (m,), _ = read_log(path)
    assert m.schema == msgs.DriverStatus.schema_text and m.decode().latency_max_us == 321.0
    assert other_schema_types([m]) == set()
    with pytest.raises(msgs.SchemaError, match="not 'type name' of a known type"):
        msgs.MsgType.of_schema("x/msg/Bad", "int64 stamp_ns\nuint32 seq\ncomplex128 z\n")
