"""Zenoh transport of the real-time executor: loopback endpoints, scouting off (docs/reference/bus.md §1.1).

Every process is a zenoh client of one router (a Python session in router mode locally, the official
zenoh router image under Docker); publishers are `express` (not batched) at real-time priority.
"""
from __future__ import annotations

import json
import struct
from collections import deque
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


class TransportError(RuntimeError):
    """No session: no router at the endpoint, or its credentials refused (one line, without zenoh's source location)."""


class ZenohTransport:
    """One zenoh session of a process. Its publications go to other processes only and its subscriptions hear other
    processes only (zenoh `Locality.REMOTE`): within a process the executor delivers itself."""

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, mode: str = "client", service: str | None = None,
                 rig_id: str | None = None, security: Security | None = None):
        try:
            self.session = zenoh.open(config(mode, endpoint, security=security))
        except zenoh.ZError as exc:
            why = str(exc).split(" at /")[0].rstrip("!. ")   # zenoh's text ends with its Rust source location
            raise TransportError(f"cannot reach the zenoh router at {endpoint}: {why}") from None
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._subs = []
        self._token = None
        if service and rig_id:
            self._token = self.session.liveliness().declare_token(f"nancy/{rig_id}/alive/{service}")
        self._live_subs = []
        self._matching = []

    def _publisher(self, key: str, msgtype=None) -> zenoh.Publisher:
        pub = self._pubs.get(key)
        if pub is None:
            encoding = zenoh.Encoding("application/cdr").with_schema(msgtype.name) if msgtype is not None \
                else zenoh.Encoding("application/octet-stream")
            pub = self.session.declare_publisher(
                key, encoding=encoding, express=True, priority=zenoh.Priority.REAL_TIME,
                congestion_control=zenoh.CongestionControl.BLOCK, allowed_destination=zenoh.Locality.REMOTE)
            self._pubs[key] = pub
        return pub

    def put(self, key: str, payload: bytes, msgtype=None, attachment: bytes | None = None) -> None:
        self._publisher(key, msgtype).put(payload, attachment=attachment)

    def matching(self, key: str) -> "Matching":
        """Whether subscribers in other processes match `key` (zenoh's matching listener on its publisher): they
        go when they leave or when this process's link to the router is lost (after the lease)."""
        pub = self._publisher(key)
        m = Matching(pub.matching_status.matching)
        self._matching.append(pub.declare_matching_listener(lambda status: m.update(status.matching)))
        return m

    def subscribe(self, pattern: str, callback, decimated: bool = False) -> None:
        """`callback(key, payload)` for samples from other processes; a process's decimated copies of its batched
        messages (attachment DECIMATED, for outside viewers) only with `decimated=True`."""
        def on_sample(sample):
            if sample.attachment is not None and not decimated and sample.attachment.to_bytes() == DECIMATED:
                return
            callback(str(sample.key_expr), sample.payload.to_bytes())
        self._subs.append(self.session.declare_subscriber(pattern, on_sample, allowed_origin=zenoh.Locality.REMOTE))

    def subscribe_keys(self, keys, batches: str, callback) -> None:
        """`callback(key, payload)` for each message on one of `keys` (exact keys), in either placement: put on its
        own by a process that does not batch, or inside a batch on `batches` (topics.batches) by one that does."""
        wanted = frozenset(keys)
        for key in wanted:
            self.subscribe(key, callback)

        def on_batch(_, payload):
            for k, _, p in decode_batch(payload).entries:
                if k in wanted:
                    callback(k, p)
        self.subscribe(batches, on_batch)

    def liveliness(self, pattern: str, callback) -> None:
        """`callback(key, alive)` when a liveliness token on `pattern` appears (True; the ones already there too) or
        goes (False: its process closed its session, died, or was silent for the lease)."""
        def on_sample(sample):
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        self._live_subs.append(self.session.liveliness().declare_subscriber(pattern, on_sample, history=True))

    def close(self) -> None:
        for s in self._subs + self._live_subs + self._matching:
            s.undeclare()
        if self._token is not None:
            self._token.undeclare()
        for p in self._pubs.values():
            p.undeclare()
        self.session.close()


# --- batches: many messages of one process in one zenoh sample (side consumers of the fast loop) --------------------
# A batch: a `<4sQQ` head (BATCH_MAGIC, the sender's epoch, the batch's sequence number from 1), then per entry a `<HqI`
# head (key length, delivery time [ns], payload length), the UTF-8 key and the payload bytes.
_HEAD = struct.Struct("<4sQQ")
_ENTRY = struct.Struct("<HqI")
BATCH_MAGIC = b"NBT1"
MAX_BATCH_BYTES = 64 << 20
KEEP_S = 5.0                 # s of batches sent that a sender keeps to send again: they may be lost in the lease (2 s)
                             # before its link is seen gone
MAX_HELD_BYTES = 128 << 20   # batches a sender holds while nobody matches (a whole rig's messages come to 1.2 MB/s
                             # for the wrist, 1.6 for the arm: 110 and 85 s); beyond, the oldest are dropped, and the
                             # receivers report them lost
RESEND_BURST = 8             # held batches sent again per batch period on top of the new one (the backlog of a 3 s
                             # outage is gone in ~1 s, without a burst that would stall the loop)


class BatchError(ValueError):
    """A batch payload that does not parse."""


@dataclass(frozen=True)
class Batch:
    epoch: int      # the sending runner's (random, per run of the process): a restarted sender starts a new sequence
    seq: int        # 1, 2, ... per sender and epoch
    entries: list   # (key, delivery time [ns], payload)


class BatchWriter:
    """A batch built as its messages come (`take` joins them), so a process's export costs it a little per message
    instead of a burst every batch."""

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

    def take(self, epoch: int = 0, seq: int = 1) -> bytes:
        """The batch of every entry added since the last `take`."""
        data, self._parts, self.n = _HEAD.pack(BATCH_MAGIC, epoch, seq) + b"".join(self._parts), [], 0
        return data


def encode_batch(entries, epoch: int = 0, seq: int = 1) -> bytes:
    """(key, t_ns, payload) triples -> one batch payload."""
    w = BatchWriter()
    for key, t_ns, payload in entries:
        w.add(key, t_ns, payload)
    return w.take(epoch, seq)


def decode_batch(data: bytes) -> Batch:
    """The inverse of `encode_batch`; raises BatchError on a truncated or malformed batch (nothing half-delivered)."""
    if len(data) > MAX_BATCH_BYTES:
        raise BatchError(f"batch of {len(data)} bytes exceeds {MAX_BATCH_BYTES}")
    if len(data) < _HEAD.size:
        raise BatchError(f"batch of {len(data)} bytes has no {_HEAD.size}-byte head")
    magic, epoch, seq = _HEAD.unpack_from(data)
    if magic != BATCH_MAGIC:
        raise BatchError(f"batch head {magic!r} is not {BATCH_MAGIC!r}")
    out, off, n = [], _HEAD.size, len(data)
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
    return Batch(epoch, seq, out)


class Matching:
    """Whether a publisher has subscribers now, and whether it lost them since `take_lost` was last asked (a loss and
    a return between two looks are not missed). Set from zenoh's thread, read on the runner's."""

    def __init__(self, matched: bool = False):
        self.matched = matched
        self._lost = False

    def update(self, matched: bool) -> None:
        if not matched:
            self._lost = True
        self.matched = matched

    def take_lost(self) -> bool:
        lost, self._lost = self._lost, False
        return lost


class BatchExport:
    """A process's batches to the others, none lost to a router outage: each batch is numbered; the last KEEP_S of
    those sent are kept, and when the subscribers go (they left, or the link to the router is lost) these and every
    new batch are held (up to MAX_HELD_BYTES, the oldest dropped beyond) and sent again, in order, once subscribers
    match again, RESEND_BURST per period on top of the new one. The receivers (`BatchReceipt`) drop what they had.
    Before the first subscriber comes, only the last `keep` batches wait for it (a process whose batches no one
    reads holds a few MB, not the bound)."""

    def __init__(self, put, matching: Matching, keep: int, epoch: int, max_held_bytes: int = MAX_HELD_BYTES,
                 burst: int = RESEND_BURST):
        self._put, self._matching = put, matching
        self._keep, self._burst, self._max_held = keep, burst, max_held_bytes
        self.epoch = epoch
        self.seq = 0
        self._sent: deque = deque(maxlen=keep)   # (seq, data) of the last batches sent
        self._queue: deque = deque()             # (seq, data) not sent yet, in order
        self._queued_bytes = 0
        self.held_since_s: float | None = None   # while batches are held: since when (the caller's clock)
        self.dropped = 0                         # batches dropped past the bound, ever
        self._outage = False                     # holding since the subscribers went (not before the first came)
        self._matched_once = False               # until a first subscriber, only the last `keep` batches are held

    @property
    def unsent(self) -> int:
        """Batches held or queued, not sent yet."""
        return len(self._queue)

    def push(self, writer: BatchWriter, now_s: float, final: bool = False) -> tuple[str, str] | None:
        """Number and send the writer's batch (if it has entries), or hold it; `final`: everything held goes now, if
        anyone matches. Returns (event code, text) when the export starts or ends holding after its subscribers
        went."""
        if writer.n:
            self.seq += 1
            data = writer.take(self.epoch, self.seq)
            self._queue.append((self.seq, data))
            self._queued_bytes += len(data)
        m = self._matching
        note = None
        if m.take_lost() and not self._outage:
            self._queue.extendleft(reversed(self._sent))   # what went out lately may not have arrived
            self._queued_bytes += sum(len(d) for _, d in self._sent)
            self._sent.clear()
            self._outage = True
            self.held_since_s = now_s
            note = ("batches_held", "no subscriber matches this process's batches (they left, or the router is "
                                    "unreachable): holding them to send again")
        while self._queued_bytes > self._max_held and len(self._queue) > 1:
            _, old = self._queue.popleft()
            self._queued_bytes -= len(old)
            self.dropped += 1
        while not self._matched_once and len(self._queue) > self._keep:   # before anyone listened: the last KEEP_S
            _, old = self._queue.popleft()
            self._queued_bytes -= len(old)
        if not m.matched:
            if self.held_since_s is None and self._queue:
                self.held_since_s = now_s
            return note
        self._matched_once = True
        n = len(self._queue) if self.held_since_s is None or final else min(len(self._queue), 1 + self._burst)
        for _ in range(n):
            seq, data = self._queue.popleft()
            self._queued_bytes -= len(data)
            self._put(data)
            self._sent.append((seq, data))
        if self.held_since_s is not None and not self._queue:
            if self._outage:   # (the first subscriber of a run is no news)
                note = ("batches_resent", f"batches held for {now_s - self.held_since_s:.1f} s sent again" +
                        (f"; {self.dropped} dropped past the {self._max_held >> 20} MiB bound" if self.dropped else ""))
            self.held_since_s, self._outage = None, False
        return note


class BatchReceipt:
    """A receiver's view of each sender's sequence: a batch it had already is dropped, a gap is counted as lost."""

    def __init__(self):
        self._last: dict[str, tuple[int, int]] = {}   # sender key -> (epoch, last seq)
        self.duplicates = 0
        self.lost = 0

    def accept(self, key: str, batch: Batch) -> tuple[bool, int]:
        """(whether to deliver the batch, how many of the sender's batches before it never came). The first batch of
        a sender (or of its new epoch) starts its sequence here: what it sent before this receiver listened is not
        counted."""
        epoch, last = self._last.get(key, (None, 0))
        if epoch != batch.epoch:
            self._last[key] = (batch.epoch, batch.seq)
            return True, 0
        if batch.seq <= last:
            self.duplicates += 1
            return False, 0
        gap = batch.seq - last - 1
        self._last[key] = (epoch, batch.seq)
        self.lost += gap
        return True, gap
