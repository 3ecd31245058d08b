"""Signed edge offsets of a contour against a true outline (``lipcap footage evaluate``'s diagnostic)."""
import numpy as np
import pytest

from lipcap.errors import InputArrayError
from lipcap.hil_sim.footage_cli import edge_bias


def _ellipse(cx=100.0, cy=50.0, ax=40.0, ay=15.0, n=400, phase=0.0):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False) + phase
    return np.stack([cx + ax * np.cos(t), cy + ay * np.sin(t)], axis=1)


def test_shift_reads_the_same_on_both_edges():
    truth = _ellipse()
    up, low = edge_bias(_ellipse(cy=50.7, phase=0.3), truth)
    assert up == pytest.approx(0.7, abs=0.02)
    assert low == pytest.approx(0.7, abs=0.02)


def test_taller_contour_is_high_above_and_low_below():
    truth = _ellipse()
    up, low = edge_bias(_ellipse(ay=16.0, n=257), truth)
    # At the middle 70 % of the width the half-height grows by (16 - 15) * sqrt(1 - u^2), u <= 0.7.
    assert -1.0 < up < -0.7 and 0.7 < low < 1.0
    assert up == pytest.approx(-low, abs=0.02)


def test_only_the_middle_columns_count():
    truth = _ellipse()
    bent = _ellipse()
    bent[bent[:, 0] < 70, 1] += 5.0  # left end moved down: outside the middle (x < 72 there)
    up, low = edge_bias(bent, truth)
    assert abs(up) < 0.05 and abs(low) < 0.05
    up_all, _ = edge_bias(bent, truth, inner=(0.0, 1.0))
    assert up_all > 0.3


def test_bad_outlines_are_refused():
    truth = _ellipse()
    bad = _ellipse()
    bad[3] = np.nan
    with pytest.raises(InputArrayError, match="finite"):
        edge_bias(bad, truth)
    with pytest.raises(InputArrayError, match="shape"):
        edge_bias(truth[:, :1], truth)
    with pytest.raises(InputArrayError, match="share no column"):
        edge_bias(_ellipse(cx=500.0), truth)
