"""Fixed-bin histograms that accumulate values in bounded memory (the report's streaming
statistics): counts, min, max, mean and bin-resolution quantiles of any number of values."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

_FLUSH = 1 << 15
"""Values buffered before one vectorised bin update (a Python list append per value is
cheaper than a numpy call per value)."""


class Histogram:
    """``bins`` equal bins over ``[lo, hi)``; values outside are counted in the edge bins
    (so nothing is lost) and still move ``min``/``max``/``mean`` exactly."""

    def __init__(self, lo: float, hi: float, bins: int) -> None:
        if not (hi > lo and bins >= 1):
            raise ValueError(f"need hi > lo and bins >= 1, got [{lo}, {hi}) x {bins}")
        self.lo, self.hi, self.bins = float(lo), float(hi), int(bins)
        self._counts: NDArray[np.int64] = np.zeros(self.bins, np.int64)
        self._buffer: list[float] = []
        self._n = 0
        self._sum = 0.0
        self.min = math.inf
        self.max = -math.inf

    def add(self, value: float) -> None:
        self._buffer.append(value)
        if len(self._buffer) >= _FLUSH:
            self._flush()

    def _flush(self) -> None:
        if not self._buffer:
            return
        v = np.asarray(self._buffer, np.float64)
        self._buffer.clear()
        self._n += int(v.size)
        self._sum += float(v.sum())
        self.min = min(self.min, float(v.min()))
        self.max = max(self.max, float(v.max()))
        k = np.floor((v - self.lo) / (self.hi - self.lo) * self.bins).astype(np.int64)
        np.add.at(self._counts, np.clip(k, 0, self.bins - 1), 1)

    def merge(self, other: Histogram) -> None:
        """Add ``other``'s values (same bins) to this histogram."""
        if (other.lo, other.hi, other.bins) != (self.lo, self.hi, self.bins):
            raise ValueError("histograms with different bins cannot be merged")
        other._flush()
        self._flush()
        self._counts += other._counts
        self._n += other._n
        self._sum += other._sum
        self.min = min(self.min, other.min)
        self.max = max(self.max, other.max)

    @property
    def n(self) -> int:
        """Number of values added."""
        self._flush()
        return self._n

    @property
    def counts(self) -> NDArray[np.int64]:
        """Counts per bin, ``(bins,)`` int64."""
        self._flush()
        return self._counts.copy()

    @property
    def edges(self) -> NDArray[np.float64]:
        """Bin edges, ``(bins + 1,)``."""
        return np.linspace(self.lo, self.hi, self.bins + 1)

    @property
    def mean(self) -> float:
        self._flush()
        return self._sum / self.n if self.n else math.nan

    def quantile(self, q: float) -> float:
        """The ``q`` quantile (0..1) interpolated linearly within its bin (bin resolution),
        kept within the exact ``min``/``max``; NaN when empty."""
        counts = self.counts
        if self.n == 0:
            return math.nan
        cum = np.cumsum(counts)
        target = q * self.n
        k = int(np.searchsorted(cum, target, side="left"))
        k = min(k, self.bins - 1)
        before = float(cum[k - 1]) if k > 0 else 0.0
        inside = float(counts[k])
        frac = 0.0 if inside == 0 else (target - before) / inside
        width = (self.hi - self.lo) / self.bins
        value = self.lo + (k + frac) * width
        return float(min(max(value, self.min), self.max))

    def to_json(self) -> dict[str, Any]:
        """Summary and counts, JSON-ready (NaN as null)."""

        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else round(x, 6)

        counts = self.counts
        return {
            "n": self.n,
            "mean": num(self.mean),
            "min": num(self.min),
            "max": num(self.max),
            "p05": num(self.quantile(0.05)),
            "p50": num(self.quantile(0.50)),
            "p95": num(self.quantile(0.95)),
            "range": [self.lo, self.hi],
            "counts": counts.tolist(),
        }
