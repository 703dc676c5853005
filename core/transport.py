"""Zenoh transport of the real-time executor: loopback endpoints, scouting off (docs/reference/bus.md §1.1).

Every process is a zenoh client of one router (a Python session in router mode locally, the official
zenoh router image under Docker); publishers are `express` (not batched) at real-time priority.
"""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DECIMATED = b"decimated"   # attachment of the latest-value copy a batching process publishes per key


@dataclass(frozen=True)
class Security:
    """Zenoh user/password authentication of one session (transport/auth/usrpwd); a router also holds the users'
    file and the access-control rules (access_control) it enforces on every session (docs/safety.md)."""
    user: str
    password: str = field(repr=False)
    users_file: str | None = None    # router: "user:password" per line
    acl: dict | None = None          # router: the access_control section


def config(mode: str, endpoint: str, lease_ms: int = 2000, security: Security | None = None) -> zenoh.Config:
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
    if security is not None:
        auth = {"user": security.user, "password": security.password}
        if security.users_file:
            auth["dictionary_file"] = security.users_file
        conf.insert_json5("transport/auth/usrpwd", json.dumps(auth))
        if security.acl is not None:
            conf.insert_json5("access_control", json.dumps(security.acl))
    return conf


class ZenohTransport:
    """One zenoh session of a process. Its publications go to other processes only and its subscriptions hear other
    processes only (zenoh `Locality.REMOTE`): within a process the executor delivers itself."""

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, mode: str = "client", service: str | None = None,
                 rig_id: str | None = None, security: Security | None = None):
        self.session = zenoh.open(config(mode, endpoint, security=security))
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._subs = []
        self._token = None
        if service and rig_id:
            self._token = self.session.liveliness().declare_token(f"nancy/{rig_id}/alive/{service}")
        self._live_subs = []

    def put(self, key: str, payload: bytes, msgtype=None, attachment: bytes | None = None) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            encoding = zenoh.Encoding("application/cdr").with_schema(msgtype.name) if msgtype is not None \
                else zenoh.Encoding("application/octet-stream")
            pub = self.session.declare_publisher(
                key, encoding=encoding, express=True, priority=zenoh.Priority.REAL_TIME,
                congestion_control=zenoh.CongestionControl.BLOCK, allowed_destination=zenoh.Locality.REMOTE)
            self._pubs[key] = pub
        pub.put(payload, attachment=attachment)

    def subscribe(self, pattern: str, callback, decimated: bool = False) -> None:
        """`callback(key, payload)` for samples from other processes; a process's decimated copies of its batched
        messages (attachment DECIMATED, for outside viewers) only with `decimated=True`."""
        def on_sample(sample):
            if sample.attachment is not None and not decimated and sample.attachment.to_bytes() == DECIMATED:
                return
            callback(str(sample.key_expr), sample.payload.to_bytes())
        self._subs.append(self.session.declare_subscriber(pattern, on_sample, allowed_origin=zenoh.Locality.REMOTE))

    def liveliness(self, pattern: str, callback) -> None:
        """`callback(key, alive)` when a liveliness token on `pattern` appears (True; the ones already there too) or
        goes (False: its process closed its session, died, or was silent for the lease)."""
        def on_sample(sample):
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        self._live_subs.append(self.session.liveliness().declare_subscriber(pattern, on_sample, history=True))

    def close(self) -> None:
        for s in self._subs + self._live_subs:
            s.undeclare()
        if self._token is not None:
            self._token.undeclare()
        for p in self._pubs.values():
            p.undeclare()
        self.session.close()


# --- batches: many messages of one process in one zenoh sample (side consumers of the fast loop) --------------------
_ENTRY = struct.Struct("<HqI")   # key length, delivery time [ns], payload length
MAX_BATCH_BYTES = 64 << 20


class BatchError(ValueError):
    """A batch payload that does not parse."""


class BatchWriter:
    """A batch built as its messages come: per entry a `<HqI` head, the UTF-8 key, the payload bytes (`take` joins
    them), so a process's export costs it a little per message instead of a burst every batch."""

    __slots__ = ("_parts", "_keys", "n")

    def __init__(self):
        self._parts: list = []
        self._keys: dict[str, bytes] = {}
        self.n = 0

    def add(self, key: str, t_ns: int, payload: bytes) -> None:
        k = self._keys.get(key)
        if k is None:
            k = key.encode()
            if len(self._keys) < 4096:
                self._keys[key] = k
        self._parts += (_ENTRY.pack(len(k), t_ns, len(payload)), k, payload)
        self.n += 1

    def take(self) -> bytes:
        """The batch of every entry added since the last `take`."""
        data, self._parts, self.n = b"".join(self._parts), [], 0
        return data


def encode_batch(entries) -> bytes:
    """(key, t_ns, payload) triples -> one batch payload."""
    w = BatchWriter()
    for key, t_ns, payload in entries:
        w.add(key, t_ns, payload)
    return w.take()


def decode_batch(data: bytes) -> list[tuple[str, int, bytes]]:
    """The inverse of `encode_batch`; raises BatchError on a truncated or malformed batch (nothing half-delivered)."""
    if len(data) > MAX_BATCH_BYTES:
        raise BatchError(f"batch of {len(data)} bytes exceeds {MAX_BATCH_BYTES}")
    out, off, n = [], 0, len(data)
    mv = memoryview(data)
    while off < n:
        if off + _ENTRY.size > n:
            raise BatchError(f"truncated entry head at byte {off}")
        klen, t_ns, plen = _ENTRY.unpack_from(data, off)
        off += _ENTRY.size
        if off + klen + plen > n:
            raise BatchError(f"entry at byte {off} runs past the end ({klen} + {plen} bytes)")
        try:
            key = bytes(mv[off:off + klen]).decode()
        except UnicodeDecodeError:
            raise BatchError(f"entry key at byte {off} is not UTF-8") from None
        off += klen
        out.append((key, t_ns, bytes(mv[off:off + plen])))
        off += plen
    return out
