"""What ZenohTransport gives a real-time runner, without zenoh: subscriptions whose callbacks a test calls (as
zenoh's thread would), and every put recorded; and a component that publishes joint states every 1 ms."""
from __future__ import annotations

from core import msgs, topics
from core.component import Component
from core.transport import Matching


class JointSource(Component):
    """Every 1 ms, the n-th tick publishes position n on each of its joints' states."""
    name = "sim"

    def __init__(self, joints=("a",)):
        self.joints = joints

    def setup(self, ctx):
        self.ctx, self.n = ctx, 0
        ctx.call_every(1_000_000, self.tick)

    def tick(self):
        self.n += 1
        for joint in self.joints:
            self.ctx.publish(self.ctx.key(topics.JOINT_STATE, joint=joint), msgs.JointState(name=joint, position=self.n))


class FakeTransport:
    def __init__(self):
        self.subs = []
        self.tokens = []
        self.puts = []   # (key, payload, attachment)
        self.matchings = {}   # key -> Matching: subscribers match from the start; a test sets them as zenoh would

    def subscribe(self, pattern, callback, **_):
        self.subs.append((pattern, callback))

    def put(self, key, payload, msgtype=None, attachment=None):
        self.puts.append((key, payload, attachment))

    def liveliness(self, pattern, callback):
        self.tokens.append((pattern, callback))

    def token(self, key, alive):
        """A liveliness token on `key` appears (alive) or goes, as zenoh's thread would report it."""
        for pattern, cb in self.tokens:
            if pattern.endswith("*") and key.startswith(pattern[:-1]):
                cb(key, alive)

    def matching(self, key):
        return self.matchings.setdefault(key, Matching(True))

    def deliver(self, key, payload):
        for pattern, cb in self.subs:
            if pattern == key or (pattern.endswith("/*") and key.rsplit("/", 1)[0] == pattern[:-2]):
                cb(key, payload)
