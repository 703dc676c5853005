"""Recorder: every message of the rig to one MCAP file, payload bytes unchanged (docs/architecture.md §6)."""
from __future__ import annotations

from pathlib import Path

from core import topics
from core.mcaplog import LogWriter
from core.component import Component


class Recorder(Component):
    name = "recorder"
    sink = True

    def __init__(self, path: Path | str, flush_interval_s: float = 0.25, metadata: dict | None = None):
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self.metadata = metadata or {}
        self.writer = None
        self.bad_keys = 0

    def setup(self, ctx):
        self.ctx = ctx
        self.writer = LogWriter(self.path, self.metadata)
        ctx.subscribe(topics.everything(ctx.rig_id), self.on_message, raw=True)
        ctx.call_every(int(self.flush_interval_s * 1e9), self.writer.flush)

    def on_message(self, key, payload, t_ns):
        try:
            self.writer.write(key, payload, t_ns)
        except KeyError:
            self.bad_keys += 1  # a key outside the rig's schema: counted, not recorded

    def finish(self):
        if self.writer is not None:
            self.writer.close()
            self.writer = None
