import numpy as np
import pytest

from lipcap.errors import InputArrayError
from lipcap.host.contour import outer_contour, scan_columns
from lipcap.host.metrics import contour_error


def _ellipse_image(cx=80.3, cy=60.7, a=50.0, b=20.0, ss=8, size=(160, 120)):
    """Dark ellipse on bright skin, anti-aliased by supersampling; returns image, mask, outline."""
    w, h = size
    ys = (np.arange(h * ss) + 0.5) / ss - 0.5
    xs = (np.arange(w * ss) + 0.5) / ss - 0.5
    inside = ((xs[None, :] - cx) / a) ** 2 + ((ys[:, None] - cy) / b) ** 2 <= 1.0
    cover = inside.reshape(h, ss, w, ss).mean(axis=(1, 3))
    skin, lip = np.array([120, 150, 205.0]), np.array([90, 85, 170.0])
    img = skin * (1 - cover[..., None]) + lip * cover[..., None]
    t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    outline = np.stack([cx - a * np.cos(t), cy - b * np.sin(t)], 1)
    return np.rint(img).astype(np.uint8), cover > 0.5, outline


def test_subpixel_contour_of_an_antialiased_ellipse():
    img, mask, outline = _ellipse_image()
    c = outer_contour(img, mask, 200)
    assert c.shape == (200, 2)
    assert contour_error(c, outline) < 0.05
    pix = outer_contour(img, mask, 200, subpixel=False)
    assert contour_error(pix, outline) > 2 * contour_error(c, outline)


def test_point_order_and_corners():
    img, mask, _ = _ellipse_image()
    c = outer_contour(img, mask, 200)
    assert np.argmin(c[:, 0]) in (0, 1, 199)  # point 0: left corner
    assert abs(int(np.argmax(c[:, 0])) - 100) <= 1  # point N/2: right corner
    assert (c[1:100, 1] < 60.7).all()  # upper contour first (smaller row)
    assert (c[101:, 1] > 60.7).all()
    assert np.all(np.diff(c[1:100, 0]) > 0)  # left to right along the upper contour


def test_scan_skips_empty_columns_between_regions():
    m = np.zeros((20, 30), bool)
    m[5:8, 2:10] = True
    m[12:15, 20:28] = True
    cols = scan_columns(m)
    assert cols.x.tolist() == list(range(2, 10)) + list(range(20, 28))
    assert cols.top[0] == 5 and cols.bottom[-1] == 14


def test_empty_or_single_column_mask_gives_none():
    img = np.zeros((10, 10, 3), np.uint8)
    assert outer_contour(img, np.zeros((10, 10), bool)) is None
    m = np.zeros((10, 10), bool)
    m[2:6, 4] = True
    assert outer_contour(img, m) is None


def test_no_contrast_stays_at_pixel_precision():
    img = np.full((30, 40, 3), 100, np.uint8)  # lips the same colour as skin
    m = np.zeros((30, 40), bool)
    m[10:20, 5:35] = True
    c = outer_contour(img, m, 40)
    assert np.isfinite(c).all()
    assert c[:, 1].min() == pytest.approx(10.0) and c[:, 1].max() == pytest.approx(19.0)


@pytest.mark.parametrize("n", [0, 3, 7])
def test_bad_point_count(n):
    img, mask, _ = _ellipse_image()
    with pytest.raises(InputArrayError):
        outer_contour(img, mask, n)


def test_mask_shape_mismatch():
    img, mask, _ = _ellipse_image()
    with pytest.raises(InputArrayError, match="does not match"):
        outer_contour(img, mask[:-1], 200)
