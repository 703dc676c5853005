"""The Foxglove live view (services/viewer.py, issue 16): a WebSocket client on `rig viewer` during a real-time run
gets the joint-state and wrench channels advertised with their ros2msg schemas and receives CDR payloads that decode
as the rig's messages. Processes are stopped by PID whatever happens."""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import time

import pytest

from core import msgs
from rig.scenario import load
from tests.conftest import wait_for

websockets = pytest.importorskip("websockets.sync.client")


def _listening(endpoint: str) -> bool:
    host, port = endpoint.split("/")[1].split(":")
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((host, int(port))) == 0


def test_a_websocket_client_on_the_live_view_receives_joint_states_and_wrenches(rig_scenario, tmp_path, realtime_host):
    rig_scenario.write_text(rig_scenario.read_text().replace("duration = 7.0", "duration = 30.0"))   # time to connect
    scn = load(rig_scenario)
    procs = []
    try:
        run = subprocess.Popen([sys.executable, "-m", "rig", "run", str(rig_scenario), "--executor", "realtime",
                                "--law", "impedance", "--no-plot", "--quiet", "--out", str(tmp_path)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        procs.append(run)
        assert wait_for(lambda: _listening(scn.zenoh_endpoint) or run.poll() is not None, 30.0, 0.1)
        assert run.poll() is None, "the rig's router never came up"
        viewer = subprocess.Popen([sys.executable, "-m", "rig", "viewer", "--scenario", str(rig_scenario), "--port", "0"],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(viewer)
        line = viewer.stdout.readline()
        m = re.search(r"READY viewer (ws://127\.0\.0\.1:\d+)", line)
        assert m, line
        got = {}
        with websockets.connect(m.group(1), subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                                open_timeout=10, close_timeout=2) as ws:
            channels, subscribed, subscribed_at, frames, status = {}, {}, {}, {}, []   # the last 3: a failure's message
            retried = set()
            t0 = time.monotonic()
            wanted = {f"nancy/{scn.rig_id}/joint/wrist/state": msgs.JointState,
                      f"nancy/{scn.rig_id}/wrench/wrist_ft": msgs.Wrench}
            sub_ids, topic_of = {}, {}   # topic -> subscription id, and back

            def subscribe(ch):
                sub = sub_ids.setdefault(ch["topic"], len(sub_ids) + 1)
                topic_of[sub] = ch["topic"]
                subscribed[ch["topic"]] = ch["id"]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": ch["id"]}]}))
                subscribed_at[ch["topic"]] = round(time.monotonic() - t0, 1)

            deadline = time.monotonic() + 40
            while time.monotonic() < deadline and len(got) < 2:
                try:
                    frame = ws.recv(timeout=1)
                except TimeoutError:   # the rig's processes may still be starting: nothing to advertise yet
                    continue
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op.get("op") in ("status", "unadvertise"):   # a request refused, a channel gone
                        status.append(f"{op['op']}: {op.get('message', op.get('channelIds'))}"[:120])
                    m = re.fullmatch(r"Unknown channel ID: (\d+)", op.get("message", "")) \
                        if op.get("op") == "status" else None
                    if m and int(m.group(1)) not in retried and int(m.group(1)) in subscribed.values():
                        # foxglove-sdk sends a channel's advertise before it registers the channel for the client,
                        # so a subscribe that answers the advertise at once can be refused; the channel is known
                        # a moment later: subscribe once more, as a user would in the Foxglove app
                        retried.add(int(m.group(1)))
                        time.sleep(0.2)
                        subscribe(channels[int(m.group(1))])
                    if op.get("op") == "advertise":
                        for ch in op["channels"]:
                            channels[ch["id"]] = ch
                            if ch["topic"] in wanted and ch["id"] not in subscribed.values():
                                assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"
                                assert ch["schemaName"] == wanted[ch["topic"]].name
                                subscribe(ch)
                elif frame[0] == 0x01:   # message data: subscription id, log time, payload
                    sub, log_time = struct.unpack_from("<IQ", frame, 1)
                    topic = topic_of[sub]
                    frames[sub] = frames.get(sub, 0) + 1
                    msg = wanted[topic].decode(bytes(frame[13:]))
                    got.setdefault(topic, msg)
        assert set(got) == set(wanted), (f"advertised {sorted(c['topic'] for c in channels.values())}; subscribed "
                                         f"at s {subscribed_at}, data frames by subscription {frames}, server "
                                         f"status {status[-3:]}, resubscribed {sorted(retried)}; run exit "
                                         f"{run.poll()}, viewer exit {viewer.poll()}")
        js = got[f"nancy/{scn.rig_id}/joint/wrist/state"]
        assert js.name == "wrist" and abs(js.position) < 1.0
    finally:
        for p in procs:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)
                p.wait()
