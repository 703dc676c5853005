"""Zenoh transport of the real-time executor: loopback endpoints, scouting off (docs/reference/bus.md §1.1).

Every process is a zenoh client of one router (a Python session in router mode locally, the official
zenoh router image under Docker); publishers are `express` (not batched) at real-time priority.
"""
from __future__ import annotations

import json

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def config(mode: str, endpoint: str, lease_ms: int = 2000) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if mode == "router":
        conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    else:
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", str(lease_ms))  # a hung peer is noticed in ~0.8 lease
    return conf


class ZenohTransport:
    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, mode: str = "client", service: str | None = None,
                 rig_id: str | None = None):
        self.session = zenoh.open(config(mode, endpoint))
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._subs = []
        self._token = None
        if service and rig_id:
            self._token = self.session.liveliness().declare_token(f"nancy/{rig_id}/alive/{service}")

    def put(self, key: str, payload: bytes, msgtype) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self.session.declare_publisher(
                key, encoding=zenoh.Encoding("application/cdr").with_schema(msgtype.name),
                express=True, priority=zenoh.Priority.REAL_TIME, congestion_control=zenoh.CongestionControl.BLOCK)
            self._pubs[key] = pub
        pub.put(payload)

    def subscribe(self, pattern: str, callback) -> None:
        def on_sample(sample):
            callback(str(sample.key_expr), sample.payload.to_bytes())
        self._subs.append(self.session.declare_subscriber(pattern, on_sample))

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        if self._token is not None:
            self._token.undeclare()
        for p in self._pubs.values():
            p.undeclare()
        self.session.close()


class LocalTransport:
    """The same interface within one process (several components in one `RealtimeRunner`): a put reaches every
    subscriber whose pattern matches, on the putting thread."""

    def __init__(self):
        self._subs: list = []

    def put(self, key: str, payload: bytes, msgtype) -> None:
        from core.component import key_matches
        for pattern, callback in list(self._subs):
            if key_matches(pattern, key):
                callback(key, payload)

    def subscribe(self, pattern: str, callback) -> None:
        self._subs.append((pattern, callback))

    def close(self) -> None:
        self._subs.clear()
