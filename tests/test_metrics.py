import numpy as np
import pytest

from lipcap.errors import InputArrayError
from lipcap.host.metrics import contour_error, point_to_polyline_distance, resample_closed


def _circle(r, n, cx=0.0, cy=0.0):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], 1)


def test_concentric_circles_error_is_radius_difference():
    e = contour_error(_circle(10.5, 400), _circle(10.0, 4000))
    assert e == pytest.approx(0.5, abs=0.01)


def test_identical_is_zero_and_shift_counts():
    c = _circle(20, 300)
    assert contour_error(c, c) == pytest.approx(0.0, abs=1e-9)
    assert contour_error(c + [0.0, 1.0], c) > 0.5


def test_point_to_segment_distance():
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    d = point_to_polyline_distance(np.array([[5, -2], [5, 5], [12, 12]], float), square)
    np.testing.assert_allclose(d, [2.0, 5.0, np.hypot(2, 2)])


def test_resample_is_even():
    sq = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    r = resample_closed(sq, 40)
    steps = np.hypot(*np.diff(np.vstack([r, r[:1]]), axis=0).T)
    np.testing.assert_allclose(steps, 1.0, atol=1e-9)


def test_bad_contours():
    with pytest.raises(InputArrayError):
        contour_error(np.zeros((2, 2)), _circle(1, 10))
    with pytest.raises(InputArrayError, match="NaN"):
        contour_error(np.full((5, 2), np.nan), _circle(1, 10))
