"""Constant-memory percentiles: within a bin width of the exact ones."""
import numpy as np
import pytest

from lipcap.histogram import DurationHistogram


@pytest.mark.parametrize("seed", [0, 1])
def test_percentiles_match_numpy_within_two_percent(seed):
    rng = np.random.default_rng(seed)
    values = np.concatenate([rng.lognormal(1.0, 0.5, 20000), rng.uniform(0.01, 50, 5000)])
    h = DurationHistogram()
    for v in values:
        h.add(float(v))
    assert len(h) == values.size
    for q in (1, 50, 90, 99, 99.9):
        assert h.percentile(q) == pytest.approx(np.percentile(values, q), rel=0.02), q
    assert h.percentile(0) == values.min() and h.percentile(100) == values.max()


def test_memory_does_not_grow_and_bad_values_are_ignored():
    h = DurationHistogram()
    size = h.counts.nbytes
    for v in (0.0, 1e-9, 5.0, 1e9, float("nan"), float("inf")):
        h.add(v)
    assert h.counts.nbytes == size and len(h) == 4
    assert h.percentile(100) == 1e9 and h.percentile(0) == 0.0
    assert DurationHistogram().percentile(50) is None
