"""What ZenohTransport gives a real-time runner, without zenoh: subscriptions whose callbacks a test calls (as
zenoh's thread would), and every put recorded."""
from __future__ import annotations


class FakeTransport:
    def __init__(self):
        self.subs = []
        self.puts = []   # (key, payload, attachment)

    def subscribe(self, pattern, callback, **_):
        self.subs.append((pattern, callback))

    def put(self, key, payload, msgtype=None, attachment=None):
        self.puts.append((key, payload, attachment))

    def deliver(self, key, payload):
        for pattern, cb in self.subs:
            if pattern == key:
                cb(key, payload)
