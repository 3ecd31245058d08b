"""Mouth corners at the end of the dark valley between the lips (host/corners.py)."""
import numpy as np
import pytest

from lipcap.errors import InputArrayError
from lipcap.host.contour import lip_edges, outline
from lipcap.host.corners import corner_step, find_corners

SKIN, LIP, CREASE = (120, 140, 175), (95, 90, 160), (35, 30, 45)  # BGR; luma ~150, ~111, ~33
W, H = 160, 80
X0, X1, YC = 30.0, 130.0, 40.0  # true corners (x) and the mouth line (y)


def _lens(x0, x1, up, down, ss=8):
    """Supersampled coverage (H, W) of a lens between x0 and x1: upper arc ``up`` px above the
    mouth line at its middle, lower arc ``down`` px below."""
    ys, xs = np.mgrid[0 : H * ss, 0 : W * ss] / ss - (0.5 - 0.5 / ss)
    u = np.clip((xs - x0) / (x1 - x0), 0, 1)
    prof = np.sqrt(np.clip(4 * u * (1 - u), 0, 1))
    inside = (xs > x0) & (xs < x1) & (ys > YC - up * prof) & (ys < YC + down * prof)
    return inside.reshape(H, ss, W, ss).mean(axis=(1, 3))


def _picture(crease_x=(X0, X1), open_mouth=0.0, lip=LIP):
    """Skin, a closed (or, with ``open_mouth`` px, open) mouth between X0 and X1, and a dark line
    (crease, or cavity) between ``crease_x``."""
    lips = _lens(X0, X1, 10, 14)
    dark = _lens(crease_x[0], crease_x[1], 0.9 + open_mouth, 0.9 + open_mouth)
    img = np.empty((H, W, 3))
    for k in range(3):
        img[..., k] = SKIN[k] + lips * (lip[k] - SKIN[k])
        img[..., k] += dark * (CREASE[k] - img[..., k])
    rng = np.random.default_rng(7)
    return np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8), lips, dark


def _short_mask(lips, dark, short):
    """The lip mask as a classifier that misses the shaded ends sees it: ``short`` px cut from
    each end, the dark line not lip."""
    m = (lips >= 0.5) & (dark < 0.5)
    m[:, : int(X0 + short)] = False
    m[:, int(X1 - short) + 1 :] = False
    return m


def test_corners_move_to_the_end_of_the_crease():
    img, lips, dark = _picture()
    mask = _short_mask(lips, dark, 9)
    edges = lip_edges(img, mask)
    assert edges.left[0] - X0 > 7 and X1 - edges.right[0] > 7  # the mask's corners fall short
    left, right = find_corners(img, edges)
    assert left is not None and right is not None
    assert abs(left.x - X0) <= 1.5 and abs(right.x - X1) <= 1.5
    assert abs(left.y - YC) <= 1.0 and abs(right.y - YC) <= 1.0
    out = corner_step(img, mask, edges)
    assert np.allclose(out.left, [left.x, left.y]) and np.allclose(out.right, [right.x, right.y])
    assert np.all(np.diff(out.x) > 0)
    assert np.all(out.top <= out.bottom)
    assert np.all(np.isfinite(outline(out, 200)))


def test_open_mouth_end_columns_with_one_lip_are_dropped():
    # An open mouth: the cavity parts the lips; the upper lip's mask ends 6 px before the lower's.
    img, lips, dark = _picture(crease_x=(X0 + 2, X1 - 2), open_mouth=3.0)
    mask = _short_mask(lips, dark, 8)
    mask[: int(YC), int(X1 - 14) :] = False  # the upper lip's shaded end is missed too
    edges = lip_edges(img, mask)
    right_cols = edges.x > X1 - 14
    assert np.all(edges.top[right_cols] > YC)  # there the "top" edge is the lower lip's top
    out = corner_step(img, mask, edges)
    assert abs(out.right[0] - (X1 - 2)) <= 2.0 and abs(out.right[1] - YC) <= 1.0
    near = (out.x > X1 - 14) & (out.x < out.right[0] - 1)
    assert near.any() and np.all(out.top[near] < out.right[1])  # tapered onto the corner from above
    assert np.all(out.bottom[near] > out.right[1])


def test_one_lip_columns_beyond_the_walks_start_are_dropped_too():
    # The upper lip's shaded end missed over 20 px, farther in than where the valley walk starts
    # (8 % of the width inside the mask's end): no column there may keep the lower lip's top as
    # its "top" edge (a vertical drop in the contour, py-feat frame 264's worst point).
    img, lips, dark = _picture(crease_x=(X0 + 2, X1 - 2), open_mouth=3.0)
    mask = _short_mask(lips, dark, 8)
    mask[: int(YC), int(X1 - 30) :] = False
    out = corner_step(img, mask, lip_edges(img, mask))
    assert abs(out.right[0] - (X1 - 2)) <= 2.0
    near = out.x > X1 - 30
    assert near.any() and np.all(out.top[near] < out.right[1])
    assert np.all(np.diff(out.top[near]) > 0)  # falling onto the corner, no step down to the lower lip


def test_a_valley_ending_inside_the_mask_keeps_its_corners():
    # Lips that join beyond the mouth line (the synthetic recordings' commissures): the mask's
    # corners are lip pixels and stay.
    img, lips, dark = _picture(crease_x=(X0 + 7, X1 - 7))
    mask = _short_mask(lips, dark, 0)
    edges = lip_edges(img, mask)
    out = corner_step(img, mask, edges)
    assert out is edges


def test_lips_darker_than_skin_are_their_own_valley():
    img, lips, dark = _picture(crease_x=(X0, X0 + 1e-3))  # no crease drawn
    mask = _short_mask(lips, dark, 6)
    out = corner_step(img, mask, lip_edges(img, mask))
    assert abs(out.left[0] - X0) <= 1.5 and abs(out.right[0] - X1) <= 1.5


def test_no_dark_line_no_change():
    # Red lips as bright as the skin, no crease: nothing to follow, the mask's corners stay.
    img, lips, dark = _picture(crease_x=(X0, X0 + 1e-3), lip=(150, 120, 200))
    mask = _short_mask(lips, dark, 6)
    edges = lip_edges(img, mask)
    assert find_corners(img, edges) == (None, None)
    assert corner_step(img, mask, edges) is edges


def test_a_valley_dark_to_the_border_is_no_corner():
    # Darkness that does not fade within reach (a shadow, a dark background) is not a corner.
    img, lips, dark = _picture()
    img[int(YC) - 1 : int(YC) + 2, : int(X0) + 1] = 30
    mask = _short_mask(lips, dark, 9)
    edges = lip_edges(img, mask)
    left, right = find_corners(img, edges)
    assert left is None and right is not None


def test_mismatched_mask_is_refused():
    img, lips, dark = _picture()
    mask = _short_mask(lips, dark, 9)
    edges = lip_edges(img, mask)
    with pytest.raises(InputArrayError, match="mask shape"):
        corner_step(img, mask[:-1], edges)


def test_extraction_hook_gets_roi_edges_and_its_result_is_used():
    from dataclasses import replace

    from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
    from lipcap.hil_sim.synth import generate_sequence
    from lipcap.host.extract import Extractor

    frames = list(generate_sequence(3, seed=5, lips="natural", subject=0))
    calib = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask) for k, f in enumerate(frames)]
                                 ).calibration
    seen = []

    def shift_right_corner(crop, mask, edges):
        seen.append((crop.shape, mask.shape, edges.right.copy()))
        return replace(edges, right=edges.right + (3.0, 0.0))

    img = frames[1].image
    # Edge profiles (if the calibration kept any) would move the corners after the hook.
    plain = Extractor(calib, corners=None, profiles=None)(img)
    hooked = Extractor(calib, corners=shift_right_corner, profiles=None)(img)
    roi = calib.roi
    (crop_shape, mask_shape, right), = seen
    assert crop_shape[:2] == mask_shape == (roi.h, roi.w)
    assert np.allclose(right + (roi.x, roi.y), plain.contour[100], atol=1e-9)  # ROI coordinates in
    assert np.allclose(hooked.contour[100], plain.contour[100] + (3.0, 0.0), atol=1e-9)  # point N/2


def test_a_valley_ending_inside_the_mask_of_one_lip_takes_the_corner():
    # An open mouth whose mask reaches the lower lip's end, beyond the valley's end, but misses the
    # upper lip's shaded end (py-feat smile frames 288 and 312): the mask's last columns hold the
    # lower lip only, its end point well below the valley's row. That is no commissure: the
    # valley's end is the corner, the vertical drop to the lower lip goes.
    img, lips, dark = _picture(crease_x=(X0 + 4, X1 - 4), open_mouth=3.0)
    mask = _short_mask(lips, dark, 0)
    mask[: int(YC) + 4, int(X1 - 14) :] = False  # and the lower lip's thin band along the cavity
    edges = lip_edges(img, mask)
    assert edges.right[0] > X1 - 3 and edges.right[1] > YC + 2.5  # ends beyond the valley, on the lower lip
    out = corner_step(img, mask, edges)
    assert abs(out.right[0] - (X1 - 4)) <= 2.0 and abs(out.right[1] - YC) <= 1.0
    near = out.x > X1 - 14
    assert near.any() and np.all(out.top[near] < out.right[1]) and np.all(out.bottom[near] > out.right[1])
    assert np.allclose(out.left, edges.left)  # the left end, lips joined beyond the valley, keeps its corner
