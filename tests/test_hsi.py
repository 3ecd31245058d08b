import colorsys
import itertools

import numpy as np
import pytest

from lipcap.errors import InputArrayError
from lipcap.host.hsi import bgr_to_hsi, hsi_pixel_reference


def test_vectorised_matches_per_pixel_formula():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    # Special pixels: grey, black, white, primaries, B > G and B == G cases.
    special = [(0, 0, 0), (255, 255, 255), (7, 7, 7), (0, 0, 255), (0, 255, 0), (255, 0, 0),
               (10, 20, 30), (30, 20, 10), (100, 50, 50), (50, 100, 100), (0, 1, 0), (1, 0, 0)]
    for i, (b, g, r) in enumerate(special):
        img[0, i] = (b, g, r)
    hsi = bgr_to_hsi(img)
    for y, x in itertools.product(range(img.shape[0]), range(img.shape[1])):
        b, g, r = (int(v) for v in img[y, x])
        np.testing.assert_allclose(hsi[y, x], hsi_pixel_reference(r, g, b), rtol=0, atol=1e-9)


def test_reference_against_known_values():
    # Pure red, green, blue sit at 0, 120, 240 degrees with S = 1.
    for (r, g, b), hue in (((255, 0, 0), 0.0), ((0, 255, 0), 120.0), ((0, 0, 255), 240.0)):
        h, s, i = hsi_pixel_reference(r, g, b)
        assert h == pytest.approx(hue, abs=1e-9)
        assert s == pytest.approx(1.0)
        assert i == pytest.approx(85.0)
    # Grey and black: defined as H = 0 and (black) S = 0.
    assert hsi_pixel_reference(90, 90, 90) == (0.0, 0.0, 90.0)
    assert hsi_pixel_reference(0, 0, 0) == (0.0, 0.0, 0.0)


def test_hsi_is_not_hsv_but_hue_ordering_agrees_roughly():
    # HSI hue differs from HSV hue except on the primaries; both increase R→G→B.
    h_hsi = hsi_pixel_reference(200, 150, 40)[0]
    h_hsv = colorsys.rgb_to_hsv(200 / 255, 150 / 255, 40 / 255)[0] * 360
    assert 0 < h_hsi < 60 and 0 < h_hsv < 60
    assert abs(h_hsi - h_hsv) > 0.5  # a different formula, as the paper uses


def test_hue_wraps_below_360_when_blue_exceeds_green():
    h, _, _ = hsi_pixel_reference(200, 10, 60)
    assert 300 < h < 360


@pytest.mark.parametrize("bad", [
    np.zeros((4, 4), np.uint8), np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4, 3), np.float32),
    np.zeros((0, 4, 3), np.uint8), [[1, 2, 3]],
])
def test_bad_input_is_refused(bad):
    with pytest.raises(InputArrayError):
        bgr_to_hsi(bad)
