"""shared.stats.LatencyStats: percentile accuracy, fixed memory, exact counts, bad input."""

from __future__ import annotations

import dataclasses
import math
import tracemalloc
from decimal import Decimal

import numpy as np
import pytest

from shared.stats import LatencyParams, LatencyStats

QUANTILES = (1, 10, 50, 90, 99, 99.9)


def filled(samples, **kw) -> LatencyStats:
    stats = LatencyStats(**kw)
    for v in samples:
        stats.add(v)
    return stats


@pytest.mark.parametrize("median_us", [2.0, 50.0, 1000.0, 2e5])
@pytest.mark.parametrize("sigma", [0.3, 1.0])
def test_percentiles_within_one_percent_of_numpy(median_us, sigma):
    rng = np.random.default_rng(int(median_us * 10 + sigma * 100))
    x = rng.lognormal(math.log(median_us), sigma, 100_000)
    stats = filled(x.tolist())
    for q in QUANTILES:
        exact = float(np.percentile(x, q))
        assert stats.percentile(q) == pytest.approx(exact, rel=0.01), q
    # Within the bin resolution, in fact, not just 1 %.
    assert stats.percentile(99) == pytest.approx(np.percentile(x, 99), rel=0.005)
    assert stats.percentile(0) == x.min() and stats.percentile(100) == x.max()


def test_percentiles_in_seconds():
    rng = np.random.default_rng(3)
    x = rng.lognormal(math.log(300e-6), 0.6, 50_000)
    stats = filled(x.tolist(), params=LatencyParams.seconds())
    for q in QUANTILES:
        assert stats.percentile(q) == pytest.approx(np.percentile(x, q), rel=0.01)


def test_few_samples_exact_at_the_ends():
    one = filled([123.4])
    assert one.percentile(50) == one.percentile(99) == one.max == 123.4
    two = filled([10.0, 20.0])
    assert two.percentile(0) == 10.0 and two.percentile(100) == 20.0
    assert two.percentile(50) == pytest.approx(15.0, rel=0.01)


def test_exact_count_min_max_mean():
    rng = np.random.default_rng(1)
    x = rng.lognormal(3.0, 1.5, 20_000)
    x[:5] = [0.0, 0.01, 2e7, 5e7, 1e9]  # below lo and above hi: under- and overflow bins
    stats = filled(x.tolist())
    assert stats.count == len(x)
    assert stats.min == x.min() and stats.max == x.max()
    assert stats.sum == pytest.approx(x.sum(), rel=1e-12)
    assert stats.mean == pytest.approx(x.mean(), rel=1e-12)
    assert stats.invalid == 0


def test_memory_does_not_grow():
    stats = LatencyStats(thresholds=(1500.0,))
    buffers = (stats._counts.buffer_info(), stats._above.buffer_info())
    nbytes = stats.nbytes()
    values = np.random.default_rng(2).lognormal(math.log(1000.0), 0.5, 1_000_000).tolist()
    values[::1000] = [float("nan")] * len(values[::1000])
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for v in values:
            stats.add(v)
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert stats.count + stats.invalid == 1_000_000
    assert (stats._counts.buffer_info(), stats._above.buffer_info()) == buffers
    assert stats.nbytes() == nbytes < 64 * 1024
    assert grown < 4096  # a few int/float objects at most, not 8 bytes a sample


def test_count_above_exact():
    rng = np.random.default_rng(4)
    period_us = rng.normal(1000.0, 150.0, 200_000)
    period_us[:1000] = 1500.0  # exactly at the threshold: not above it
    period_us[1000:1010] = np.nextafter(1500.0, np.inf)
    stats = filled(period_us.tolist(), thresholds=(2000.0, 1500.0, 1200.0))
    for t in (1200.0, 1500.0, 2000.0):
        assert stats.count_above(t) == int((period_us > t).sum())
    assert stats.count_above(1500) == int((period_us > 1500.0).sum())  # int is fine
    with pytest.raises(ValueError, match="estimate_above"):
        stats.count_above(1400.0)
    assert stats.estimate_above(1400.0) == pytest.approx((period_us > 1400.0).sum(), rel=0.02)
    assert stats.estimate_above(-1.0) == len(period_us)
    assert stats.estimate_above(1e9) == 0.0


def test_empty_gives_nan():
    stats = LatencyStats(thresholds=(1500.0,))
    s = stats.summary("period_us")
    assert set(s) == {"period_us_p50", "period_us_p99", "period_us_max", "period_us_count"}
    assert math.isnan(s["period_us_p50"]) and math.isnan(s["period_us_p99"])
    assert math.isnan(s["period_us_max"]) and s["period_us_count"] == 0
    assert math.isnan(stats.percentile(50)) and math.isnan(stats.mean)
    assert math.isnan(stats.min) and math.isnan(stats.max)
    assert stats.count == 0 and stats.count_above(1500.0) == 0
    assert stats.estimate_above(10.0) == 0.0


def test_bad_input_counted_not_raised():
    stats = LatencyStats(thresholds=(1.0,))
    bad = [float("nan"), -1.0, -1e-9, float("inf"), float("-inf"), None, "12", 1j,
           np.float64("nan"), np.float32(-3.0), object()]
    for v in bad:
        stats.add(v)
    assert stats.invalid == len(bad)
    assert stats.count == 0 and stats.sum == 0.0 and stats.count_above(1.0) == 0
    assert math.isnan(stats.percentile(50))
    for v in (0.0, 5, np.float32(2.5), Decimal("4.0"), True):  # all valid
        stats.add(v)
    assert stats.count == 5 and stats.invalid == len(bad)
    assert stats.min == 0.0 and stats.max == 5.0 and stats.sum == pytest.approx(12.5)
    assert type(stats.sum) is float
    assert stats.count_above(1.0) == 3


def test_summary_matches_percentiles():
    x = np.random.default_rng(5).lognormal(4.0, 0.4, 10_000)
    stats = filled(x.tolist())
    s = stats.summary("compute_us")
    assert s["compute_us_p50"] == stats.percentile(50)
    assert s["compute_us_p99"] == stats.percentile(99)
    assert s["compute_us_max"] == x.max() and s["compute_us_count"] == len(x)


def test_merge_equals_one_stream():
    rng = np.random.default_rng(6)
    a, b = rng.lognormal(3, 1, 5000), rng.lognormal(5, 0.5, 7000)
    merged = filled(a.tolist(), thresholds=(100.0,))
    merged.add(float("nan"))
    merged.merge(filled(b.tolist(), thresholds=(100.0,)))
    whole = filled(np.concatenate([a, b]).tolist(), thresholds=(100.0,))
    assert merged.count == whole.count and merged.invalid == 1
    assert merged.min == whole.min and merged.max == whole.max
    assert merged.count_above(100.0) == whole.count_above(100.0)
    assert merged.percentile(99) == whole.percentile(99)
    assert merged.merge(LatencyStats(thresholds=(100.0,))).count == whole.count  # empty
    with pytest.raises(ValueError, match="different parameters"):
        merged.merge(LatencyStats())


def test_params_frozen_and_checked():
    p = LatencyParams(thresholds=(3.0, 1.0, 3.0))
    assert p.thresholds == (1.0, 3.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.lo = 1.0
    for bad in (dict(lo=0.0), dict(lo=10.0, hi=1.0), dict(hi=math.inf),
                dict(rel_resolution=0.0), dict(rel_resolution=1.5),
                dict(rel_resolution=1e-9), dict(thresholds=(math.nan,))):
        with pytest.raises(ValueError):
            LatencyParams(**bad)
    with pytest.raises(ValueError):
        LatencyStats().percentile(101)
