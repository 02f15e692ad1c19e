"""Fixed-memory timing statistics for the 1 kHz loops.

`LatencyStats` replaces "append every sample to an array and take numpy percentiles at
the end", which grows by 8 bytes a sample (about 0.7 MB an hour, per statistic, at 1 kHz)
for as long as a service runs. It keeps, in memory that does not depend on the number of
samples:

* a histogram with log-spaced bins between `lo` and `hi` (each bin `rel_resolution`
  wider than the one below it), plus an underflow bin [0, lo) and an overflow bin
  [hi, inf);
* the exact count, min, max and sum (so the mean) of the valid samples;
* an exact count of the samples strictly above each of a few thresholds fixed at
  construction (e.g. "ticks whose period exceeded 1.5 ms");
* a count of invalid samples (NaN, negative, infinite, not a number), which are counted
  and otherwise ignored: `add` never raises.

Units: the statistic does not convert anything; values, `lo`, `hi` and thresholds are in
one unit of the caller's choosing. The defaults are for microseconds (0.1 us .. 10 s),
the unit of the services' `*_us` statistics; for seconds use `LatencyParams.seconds()`.

A percentile estimate lies in the same bin as the exact order statistics it stands for,
so within `rel_resolution` (default 0.5 %) relative of numpy's exact (linear) percentile
for samples in [lo, hi]; it is also clamped to the exact [min, max]. Below `lo` or above
`hi` the estimate only lies between the range edge and the exact min or max.
"""

from __future__ import annotations

import math
from array import array
from bisect import bisect_right
from dataclasses import dataclass, field
from itertools import accumulate

_INF = math.inf
_NAN = math.nan
MAX_BINS = 100_000  # guards against a resolution that would make the histogram huge


@dataclass(frozen=True)
class LatencyParams:
    """Histogram range and resolution, and the thresholds counted exactly.

    lo, hi          range of the log-spaced bins, in the unit of the samples (default
                    microseconds: 0.1 us .. 10 s); must satisfy 0 < lo < hi
    rel_resolution  relative width of a bin: each bin's upper edge is (1 + rel_resolution)
                    times its lower edge; the bound on a percentile's relative error
    thresholds      values (same unit) for which `count_above` is exact: the number of
                    samples strictly greater than each is counted as they come
    """

    lo: float = 0.1
    hi: float = 1e7
    rel_resolution: float = 0.005
    thresholds: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and 0 < self.lo < self.hi):
            raise ValueError(f"need 0 < lo < hi, both finite: lo={self.lo}, hi={self.hi}")
        if not 0 < self.rel_resolution < 1:
            raise ValueError(f"rel_resolution {self.rel_resolution}: need 0 < r < 1")
        thresholds = tuple(sorted({float(t) for t in self.thresholds}))
        if any(not math.isfinite(t) for t in thresholds):
            raise ValueError(f"thresholds must be finite: {self.thresholds}")
        object.__setattr__(self, "thresholds", thresholds)
        if self.bins > MAX_BINS:
            raise ValueError(f"{self.bins} bins (more than {MAX_BINS}): widen "
                             "rel_resolution or narrow lo..hi")

    @property
    def bins(self) -> int:
        """Number of log-spaced bins between lo and hi (without under- and overflow)."""
        return math.ceil(math.log(self.hi / self.lo) / math.log1p(self.rel_resolution))

    @classmethod
    def seconds(cls, thresholds: tuple[float, ...] = (), rel_resolution: float = 0.005
                ) -> LatencyParams:
        """Parameters for samples in seconds: 0.1 us .. 10 s."""
        return cls(lo=1e-7, hi=10.0, rel_resolution=rel_resolution, thresholds=thresholds)


class LatencyStats:
    """Count, min, max, mean, percentiles and threshold counts of a stream of durations,
    in fixed memory (see the module docstring). Not thread-safe: one writer thread.

    `LatencyStats()` uses the default `LatencyParams` (microseconds); `thresholds=(...)`
    overrides the parameters' thresholds, e.g. `LatencyStats(thresholds=(1500.0,))` to
    count ticks whose period exceeded 1.5 ms exactly.
    """

    __slots__ = ("params", "_counts", "_lo", "_hi", "_log_lo", "_scale", "_offset", "_nbins",
                 "_overflow", "_thresholds", "_t0", "_above", "_invalid", "_min", "_max",
                 "_sum")

    def __init__(self, params: LatencyParams | None = None, *,
                 thresholds: tuple[float, ...] | None = None) -> None:
        params = params or LatencyParams()
        if thresholds is not None:
            params = LatencyParams(params.lo, params.hi, params.rel_resolution,
                                   tuple(thresholds))
        self.params = params
        n = params.bins
        self._nbins = n
        # Bin 0 is [0, lo), bins 1..n the log-spaced ones, bin n + 1 is [hi, inf).
        self._counts = array("q", bytes(8 * (n + 2)))
        self._lo, self._hi = params.lo, params.hi
        self._log_lo = math.log(params.lo)
        self._scale = 1.0 / math.log1p(params.rel_resolution)
        self._offset = self._log_lo * self._scale - 1.0  # bin = int(log(v) * scale - offset)
        self._overflow = n + 1
        self._thresholds = params.thresholds
        self._t0 = params.thresholds[0] if params.thresholds else _INF
        self._above = array("q", bytes(8 * len(params.thresholds)))
        self._invalid = 0
        self._min = _INF
        self._max = -_INF
        self._sum = 0.0

    # --- writing ---------------------------------------------------------------------------

    def add(self, value: float, _log=math.log) -> None:
        """Take one sample (unit of the parameters). NaN, negative, infinite or non-numeric
        values are counted in `invalid` and otherwise ignored; never raises. About 0.3 us
        from Python (a method call, a log, an int and a few slot reads/writes).
        Values that are not Python floats are converted with their __float__ (numpy
        scalars, int, Decimal; so that the sum is kept in double precision)."""
        try:
            if value.__class__ is not float:
                value = value.__float__()  # str, None: AttributeError, counted invalid
            if value >= self._lo:  # False for NaN
                if value < self._hi:
                    # Rounding just below hi may give the overflow bin: harmless.
                    i = int(_log(value) * self._scale - self._offset)
                elif value == _INF:
                    self._invalid += 1
                    return
                else:
                    i = self._overflow
            elif value >= 0.0:
                i = 0
            else:  # negative, NaN or -inf
                self._invalid += 1
                return
            self._sum += value
        except (AttributeError, TypeError, ValueError, OverflowError):
            self._invalid += 1
            return
        self._counts[i] += 1
        if value < self._min:
            self._min = value
        if value > self._max:
            self._max = value
        if value > self._t0:
            above = self._above
            for k, t in enumerate(self._thresholds):
                if value > t:
                    above[k] += 1
                else:
                    break

    def merge(self, other: LatencyStats) -> LatencyStats:
        """Add another statistic's samples to this one (same parameters); returns self."""
        if other.params != self.params:
            raise ValueError(f"cannot merge statistics with different parameters: "
                             f"{self.params} and {other.params}")
        counts = self._counts
        for i, c in enumerate(other._counts):
            if c:
                counts[i] += c
        for k, c in enumerate(other._above):
            self._above[k] += c
        self._invalid += other._invalid
        self._sum += other._sum
        self._min = min(self._min, other._min)
        self._max = max(self._max, other._max)
        return self

    # --- reading ---------------------------------------------------------------------------

    @property
    def count(self) -> int:
        """Number of valid samples taken (exact: the histogram's total; a pass over the
        bins, about 20 us)."""
        return sum(self._counts)

    @property
    def invalid(self) -> int:
        """Number of samples refused: NaN, negative, infinite or not a number."""
        return self._invalid

    @property
    def min(self) -> float:
        """Smallest valid sample (NaN if none)."""
        return float(self._min) if self._min != _INF else _NAN  # inf: no sample yet

    @property
    def max(self) -> float:
        """Largest valid sample (NaN if none)."""
        return float(self._max) if self._max != -_INF else _NAN

    @property
    def sum(self) -> float:
        """Sum of the valid samples (0 if none)."""
        return float(self._sum)

    @property
    def mean(self) -> float:
        """Mean of the valid samples (NaN if none)."""
        n = self.count
        return float(self._sum) / n if n else _NAN

    def count_above(self, threshold: float) -> int:
        """Exact number of valid samples strictly greater than `threshold`, which must be
        one of the thresholds given at construction (see `estimate_above` otherwise)."""
        try:
            k = self._thresholds.index(float(threshold))
        except ValueError:
            raise ValueError(f"count_above({threshold}): not one of the thresholds counted "
                             f"exactly {self._thresholds}; use estimate_above") from None
        return self._above[k]

    def estimate_above(self, threshold: float) -> float:
        """Histogram estimate of the number of valid samples greater than `threshold`
        (any value; the bin holding it is split assuming log-uniform samples in it)."""
        if math.isnan(threshold):
            raise ValueError("estimate_above(nan)")
        n = self.count
        if n == 0 or threshold >= self._max:
            return 0.0
        if threshold < self._min:
            return float(n)
        i, lo_edge, hi_edge = self._bin_of(threshold)
        counts = self._counts
        above = float(sum(counts[i + 1:]))
        c = counts[i]
        if c:
            if i == 0 or i == self._nbins + 1:  # linear split of the open-ended bins
                lo_edge, hi_edge = max(lo_edge, self._min), min(hi_edge, self._max)
                share = (hi_edge - threshold) / (hi_edge - lo_edge) if hi_edge > lo_edge \
                    else 0.0
            else:
                share = math.log(hi_edge / threshold) / math.log(hi_edge / lo_edge)
            above += c * min(max(share, 0.0), 1.0)
        return above

    def percentile(self, q: float) -> float:
        """Estimate of numpy.percentile(samples, q) (linear method), q in [0, 100]; NaN if
        there are no valid samples. Within rel_resolution relative for samples in
        [lo, hi]; costs a pass over the bins (about 0.2 ms with the defaults)."""
        if not 0 <= q <= 100:
            raise ValueError(f"percentile {q}: need 0 <= q <= 100")
        cumulative = list(accumulate(self._counts))
        n = cumulative[-1]
        if n == 0:
            return _NAN
        h = (n - 1) * q / 100.0
        k = int(h)
        frac = h - k
        v = self._order_statistic(k, cumulative)
        if frac > 0.0:
            v += frac * (self._order_statistic(k + 1, cumulative) - v)
        return min(max(v, self._min), self._max)

    def summary(self, prefix: str) -> dict:
        """{prefix_p50, prefix_p99, prefix_max, prefix_count}; NaN values when empty."""
        return {f"{prefix}_p50": self.percentile(50), f"{prefix}_p99": self.percentile(99),
                f"{prefix}_max": self.max, f"{prefix}_count": self.count}

    def nbytes(self) -> int:
        """Bytes held by the histogram and threshold counters (fixed at construction)."""
        return (self._counts.buffer_info()[1] * self._counts.itemsize
                + self._above.buffer_info()[1] * self._above.itemsize)

    def __repr__(self) -> str:
        return (f"LatencyStats(count={self.count}, invalid={self._invalid}, "
                f"min={self.min:g}, max={self.max:g}, mean={self.mean:g})")

    # --- internals -------------------------------------------------------------------------

    def _edges(self, i: int) -> tuple[float, float]:
        """Lower and upper edge of bin i (bin 0 is [0, lo), bin n + 1 is [hi, inf))."""
        if i == 0:
            return 0.0, self._lo
        if i == self._nbins + 1:
            return self._hi, _INF
        r = self.params.rel_resolution
        lo_edge = self._lo * (1.0 + r) ** (i - 1)
        return lo_edge, min(lo_edge * (1.0 + r), self._hi)

    def _bin_of(self, value: float) -> tuple[int, float, float]:
        if value < self._lo:
            i = 0
        elif value >= self._hi:
            i = self._nbins + 1
        else:  # as in add
            i = min(int(math.log(value) * self._scale - self._offset), self._overflow)
        return (i, *self._edges(i))

    def _order_statistic(self, k: int, cumulative: list[int]) -> float:
        """Estimate of the k-th smallest valid sample (0-based): exact for the smallest and
        the largest; otherwise the samples of its bin are taken as spread evenly (in log
        for the log-spaced bins) across the bin, narrowed to [min, max]."""
        if k == 0:
            return self._min
        if k >= cumulative[-1] - 1:
            return self._max
        i = bisect_right(cumulative, k)
        c = self._counts[i]
        j = k - (cumulative[i] - c)  # rank of the sample within its bin, 0..c-1
        pos = (j + 0.5) / c
        lo_edge, hi_edge = self._edges(i)
        lo_edge, hi_edge = max(lo_edge, self._min), min(hi_edge, self._max)
        if i == 0 or i == self._overflow or lo_edge <= 0.0:  # open-ended bins: linear
            return lo_edge + pos * (hi_edge - lo_edge)
        return lo_edge * (hi_edge / lo_edge) ** pos
