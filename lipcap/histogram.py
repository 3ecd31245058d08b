"""Percentiles of durations over runs of any length in constant memory.

A live run lasts hours: keeping every frame's stage times to report p50/p99 would grow
without bound (about 1 MB per 10 000 frames across the stages). :class:`DurationHistogram`
counts values in logarithmic bins instead (1 µs to 100 s, 2 % wide), so its percentiles
are within 1 % of the exact ones and its size never changes.
"""
from __future__ import annotations

import math

import numpy as np

LOW_MS, HIGH_MS = 1e-3, 1e5
BINS_PER_DECADE = 115  # bin width 10**(1/115) ≈ 2.0 %


class DurationHistogram:
    """Durations in milliseconds; ``percentile`` returns a bin's geometric centre."""

    def __init__(self) -> None:
        self._n_bins = int(round(math.log10(HIGH_MS / LOW_MS) * BINS_PER_DECADE))
        self.counts = np.zeros(self._n_bins + 2, dtype=np.int64)  # + underflow and overflow
        self.count = 0
        self.max = -math.inf
        self.min = math.inf

    def add(self, ms: float) -> None:
        if not math.isfinite(ms):
            return
        if ms < LOW_MS:
            b = 0
        elif ms >= HIGH_MS:
            b = self._n_bins + 1
        else:
            b = 1 + int(math.log10(ms / LOW_MS) * BINS_PER_DECADE)
        self.counts[b] += 1
        self.count += 1
        self.max = max(self.max, ms)
        self.min = min(self.min, ms)

    def percentile(self, q: float) -> float | None:
        """The ``q``-th percentile (0..100), None when empty; exact at 0 and 100."""
        if self.count == 0:
            return None
        if q <= 0:
            return self.min
        if q >= 100:
            return self.max
        rank = q / 100 * self.count
        b = int(np.searchsorted(np.cumsum(self.counts), rank, side="left"))
        if b == 0:
            return self.min
        if b > self._n_bins:
            return self.max
        centre = LOW_MS * 10 ** ((b - 1 + 0.5) / BINS_PER_DECADE)
        return float(min(max(centre, self.min), self.max))

    def __len__(self) -> int:
        return self.count
