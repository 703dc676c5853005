"""`rig tune`'s refusals before anything moves: each a one-line error that says no drive was enabled."""
from rig.cli import main


def test_rig_tune_on_a_bus_that_does_not_open_says_it_did_not_start(tmp_path, capsys):
    scn = tmp_path / "nobus.toml"
    scn.write_text('[bus]\ninterface = "socketcan"\nchannel = "rig-no-such-can0"\n')
    assert main(["tune", str(scn), "--hardware", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: tuning did not start, no drive was enabled: [bus] cannot open socketcan "
                             "channel 'rig-no-such-can0'"), err
    assert not list(tmp_path.glob("*.dcf"))


def test_rig_tune_on_an_unknown_node_says_it_did_not_start(tmp_path, capsys):
    assert main(["tune", "wrist_point_to_point", "--node", "9", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: tuning did not start, no drive was enabled: no axis with node id 9") and \
        "(nodes: 1)" in err, err
