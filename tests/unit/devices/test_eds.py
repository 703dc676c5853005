"""The shipped EDS against maxon's: every object the emulated EPOS2 70/10 has, with its object type (VAR, ARRAY,
RECORD), data type, access, default, limits and PDO mapping, equals maxon's EPOS2 50/5 EDS (order 347717,
docs/reference/epos2.md §1.0) but for the 70/10's current rating.

maxon's file is not redistributed; tests/data/epos2_50_5_objects.csv holds its entries for the objects we
implement, taken from it with `python -m tests.unit.devices.test_eds MAXON.eds > tests/data/epos2_50_5_objects.csv`.
"""
from __future__ import annotations

import csv
import io
import sys
from pathlib import Path

from devices import epos2 as E

TABLE = Path(__file__).resolve().parents[2] / "data" / "epos2_50_5_objects.csv"
FIELDS = ("ObjectType", "DataType", "AccessType", "DefaultValue", "LowLimit", "HighLimit", "PDOMapping")


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, tuple):   # ("$NODEID", offset)
        return f"$NODEID+0x{v[1]:X}"
    return str(v)


def _value(s: str, fld: str):
    if s == "":
        return None
    if s.startswith("$NODEID+"):
        return ("$NODEID", int(s[len("$NODEID+"):], 0))
    if fld == "AccessType":
        return s
    try:
        return int(s, 0)
    except ValueError:
        return s


def table_text(maxon_eds: Path) -> str:
    """maxon's entries for the objects of our EDS, as CSV."""
    ours, theirs = E.eds_entries(E.EDS_PATH), E.eds_entries(maxon_eds)
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(("index", "sub") + FIELDS)
    for key in sorted(k for k in ours if k in theirs):
        w.writerow((f"0x{key[0]:04X}", key[1]) + tuple(_cell(theirs[key].get(f)) for f in FIELDS))
    return out.getvalue()


def read_table(path: Path = TABLE) -> dict:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {(int(r["index"], 16), int(r["sub"])): {fld: _value(r[fld], fld) for fld in FIELDS
                                                    if not (int(r["sub"]) == -1 and fld != "ObjectType")}
            for r in rows}


def test_shipped_eds_equals_maxons_but_the_70_10_rating():
    reference = read_table()
    ours = E.eds_entries(E.EDS_PATH)
    diffs = E.eds_differences(ours, reference)
    unexplained = [d for d in diffs if (d[0], d[1], d[2]) not in E.RATING_70_10]
    assert not unexplained, unexplained
    assert {(d[0], d[1], d[2]) for d in diffs} == set(E.RATING_70_10)
    assert len(reference) > 150 and sum(1 for k in reference if k[1] == -1) >= 30   # the table covers our objects
    assert E.EDS_PATH.read_text() == E.eds_text(), "devices/epos2_70_10.eds is stale: run rig eds"


def test_the_comparison_sees_object_types_and_access():
    """Two-sided: an ARRAY written as a RECORD, and a changed access right, are both reported."""
    reference = read_table()
    ours = E.eds_entries(E.EDS_PATH)
    assert ours[(0x1003, -1)] == {"ObjectType": E.OBJECT_ARRAY} and ours[(0x1018, -1)] == {"ObjectType": E.OBJECT_RECORD}
    wrong = {**ours, (0x1003, -1): {"ObjectType": E.OBJECT_RECORD},
             (0x6040, 0): {**ours[(0x6040, 0)], "AccessType": "rw"}}
    found = {(d[0], d[1], d[2]) for d in E.eds_differences(wrong, reference)} - set(E.RATING_70_10)
    assert found == {(0x1003, -1, "ObjectType"), (0x6040, 0, "AccessType")}


def test_canopen_reads_the_arrays_as_arrays():
    import canopen
    od = E.load_od(1)
    assert isinstance(od[0x1003], canopen.objectdictionary.ODArray)
    assert isinstance(od[0x1018], canopen.objectdictionary.ODRecord)
    assert od[0x607D][2].default == 2**31 - 1


if __name__ == "__main__":
    sys.stdout.write(table_text(Path(sys.argv[1])))
