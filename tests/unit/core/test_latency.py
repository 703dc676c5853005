"""Modelled latency: the lognormal's percentiles are the configured ones, the draws are the seed's, a key's
messages never overtake each other, and a controller's modelled compute time delays its command."""
import numpy as np
import pytest

from core import msgs, topics
from core.component import Component
from core.latency import Latency, LatencyConfig
from executors.deterministic import DeterministicExecutor


def test_lognormal_latency_has_the_configured_median_and_p99():
    draw = Latency(100e-6, 200e-6).sampler(np.random.default_rng(1))
    x = np.array([draw() for _ in range(100_000)]) / 1e3   # us
    assert 98 <= np.percentile(x, 50) <= 102
    assert 194 <= np.percentile(x, 99) <= 206
    assert x.min() > 20                                    # lognormal: positive, no mass near zero
    assert Latency(1e-4, 1e-4).sampler(np.random.default_rng(1))() == 100_000   # equal: a constant


def test_latency_config_is_checked():
    with pytest.raises(ValueError, match="median"):
        LatencyConfig(message_median=2e-4, message_p99=1e-4)
    with pytest.raises(ValueError, match="median"):
        LatencyConfig(controller_median=-1e-3)


class _Pub(Component):
    name = "pub"

    def setup(self, ctx):
        self.ctx = ctx
        ctx.call_every(50_000, lambda: ctx.publish(ctx.key(topics.CLOCK), msgs.Clock()))


def _deliveries(seed):
    ex = DeterministicExecutor("t", seed=seed, latency=Latency(100e-6, 300e-6))
    got = []
    ex.subscribe(ex.key(topics.CLOCK), lambda k, m: got.append((m.seq, m.stamp_ns, ex.now_ns())))
    ex.add(_Pub())
    ex.run(200_000_000)
    return got


def test_jittered_hops_are_reproducible_and_keep_each_keys_order():
    a, b = _deliveries(3), _deliveries(3)
    assert a == b and a != _deliveries(4)
    seqs = [s for s, _, _ in a]
    assert seqs == sorted(seqs) and len(seqs) > 3000                  # every message, in the order sent
    lat = np.array([t - stamp for _, stamp, t in a]) / 1e3
    assert 95 <= np.percentile(lat, 50) <= 140 and np.percentile(lat, 99) < 400   # the model, held back by order


def test_a_modelled_controller_compute_time_delays_its_commands(tmp_path):
    from rig.assembly import run_deterministic
    from rig.scenario import DEFAULT_SCENARIO, load
    from core.mcaplog import read_log
    lat = {}
    for compute in (0.0, 300e-6):
        path = tmp_path / "s.toml"
        path.write_text(DEFAULT_SCENARIO.read_text().replace("duration = 7.0", "duration = 0.5")
                        + f"\n[latency]\ncontroller_median = {compute}\ncontroller_p99 = {compute}\n")
        scn = load(path)
        run_deterministic(scn, "impedance", tmp_path / f"{compute}.mcap")
        status = [m.decode() for m in read_log(tmp_path / f"{compute}.mcap")[0] if m.topic.endswith("driver/status")][-1]
        lat[compute] = status.latency_p50_us
    assert lat[0.0] == pytest.approx(200.5, abs=1)          # two 100 us hops, state -> controller -> driver
    assert lat[300e-6] == pytest.approx(500.5, abs=1)       # plus 300 us of modelled compute
