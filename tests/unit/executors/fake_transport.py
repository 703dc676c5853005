"""What ZenohTransport gives a real-time runner, without zenoh: subscriptions whose callbacks a test calls (as
zenoh's thread would), and every put recorded."""
from __future__ import annotations

from core.transport import Matching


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
