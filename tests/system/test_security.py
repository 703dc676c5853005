"""Zenoh logins and access control (rig/security.py, docs/safety.md): a peer without the rig's credentials cannot
join; a logged-in peer puts only its role's topics (a human emulator, a viewer or a recorder cannot command the
drive, only the controller's process can); the rig runs and records every topic with security on."""
from __future__ import annotations

import json
import stat
import threading
import time

import pytest
import zenoh

from core import msgs, topics
from core.mcaplog import read_log
from core.transport import ZenohTransport, config
from rig import security
from tests.conftest import free_port, wait_for

RIG = "wrist"


@pytest.fixture()
def creds(tmp_path):
    d = tmp_path / "security"
    security.generate(d, RIG)
    return d


def test_generated_credentials_are_private_and_refuse_to_be_overwritten(creds):
    assert stat.S_IMODE(creds.stat().st_mode) == 0o700
    for name in (security.CREDENTIALS, security.USERS_FILE, security.ROUTER_CONFIG):
        assert stat.S_IMODE((creds / name).stat().st_mode) == 0o600
    users = json.loads((creds / security.CREDENTIALS).read_text())["users"]
    assert set(users) == {"router", *security.roles()} and len(set(users.values())) == len(users)
    router_conf = json.loads((creds / security.ROUTER_CONFIG).read_text())
    assert router_conf["access_control"]["default_permission"] == "deny"
    with pytest.raises(security.SecurityError, match="exists"):
        security.generate(creds, RIG)
    with pytest.raises(security.SecurityError, match="for rig 'wrist', not 'other'"):
        security.session(creds, "driver", "other")
    with pytest.raises(security.SecurityError, match="no user 'intruder'"):
        security.session(creds, "intruder", RIG)


def _open(endpoint, login):
    return zenoh.open(config("client", endpoint, security=login))


def test_only_a_peer_in_its_role_gets_a_command_or_a_state_through(creds):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(config("router", endpoint, security=security.router(creds, RIG)))
    sessions = []
    try:
        # no login, a wrong password: the router refuses the session itself
        for login in (None, security.Security(user="controller", password="guessed")):
            with pytest.raises(zenoh.ZError):
                sessions.append(_open(endpoint, login))
        got: dict[str, list[bytes]] = {}
        lock = threading.Lock()
        listener = _open(endpoint, security.session(creds, "monitor", RIG))
        sessions.append(listener)

        def on(sample):
            with lock:
                got.setdefault(str(sample.key_expr).split("/", 2)[2], []).append(sample.payload.to_bytes())
        listener.declare_subscriber(topics.everything(RIG), on)
        cmd = topics.key(RIG, topics.COMMAND, joint="wrist")
        state = topics.key(RIG, topics.JOINT_STATE, joint="wrist")
        ack = topics.key(RIG, topics.ACKNOWLEDGE)
        attempts = [(user, key) for user in security.roles() for key in (cmd, state, ack)]
        for user, key in attempts:   # publishers declared before and after the listener: both must be filtered
            t = ZenohTransport(endpoint, security=security.session(creds, user, RIG))
            sessions.append(t)
            time.sleep(0.05)
            t.put(key, f"{user}".encode())
        allowed = {
            cmd: {"controller", "sim+controller+human+driver", "sim+controller+driver", "controller+driver"},
            state: {"driver", "sim+controller+human+driver", "sim+controller+driver", "controller+driver"},
            ack: {"operator"},
        }
        assert wait_for(lambda: sum(len(v) for v in got.values()) >= sum(len(v) for v in allowed.values()), 10.0)
        time.sleep(0.3)   # anything denied would have come by now as well
        for key, users in allowed.items():
            suffix = key.split("/", 2)[2]
            assert sorted(p.decode() for p in got.get(suffix, [])) == sorted(users), suffix
    finally:
        for s in sessions:
            s.close()
        router.close()


@pytest.mark.slow
def test_the_rig_runs_and_records_every_topic_with_security_on(rig_scenario, creds, tmp_path):
    """The fast-loop placement (router, recorder, sim+controller+human+driver) with logins and access control: every
    topic of a run without security reaches the log (the run's timing on this host is not what is checked)."""
    from rig.launcher import RigProcesses
    from rig.scenario import load
    scn = load(rig_scenario)
    scn.security = str(creds)
    log = tmp_path / "secure.mcap"
    with RigProcesses(scn, "zero_force", log) as rig:
        out = rig.outputs["router"]
        assert any("logins and access control on" in line for line in out)
        watcher = ZenohTransport(scn.zenoh_endpoint, security=security.session(creds, "monitor", RIG))
        states = []
        try:
            watcher.subscribe(topics.key(RIG, topics.EXECUTOR, process="sim+controller+human+driver"),
                              lambda k, p: states.append(p), decimated=True)   # a batching process's copies
            assert wait_for(lambda: len(states) >= 30, 60.0)   # 3 s of the loop's 10 Hz stats
        finally:
            watcher.close()
    messages, _ = read_log(log)
    seen = {m.topic.split("/", 2)[2] for m in messages}
    want = {"joint/wrist/state", "wrench/wrist_ft", "command/wrist", "controller/state", "truth/wrist", "clock",
            "human/intent", "human/feel", "driver/status", "can/can0/frames", "executor/recorder",
            "executor/sim+controller+human+driver"}
    assert want <= seen, sorted(want - seen)
    states = [msgs.JointState.decode(m.data) for m in messages if m.topic.endswith("joint/wrist/state")]
    assert len(states) >= 1000   # the loop ran for seconds and its states reached the recorder
