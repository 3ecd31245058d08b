"""The compiled loops (host/kernels.py) against the plain NumPy/OpenCV computations they replace."""
import cv2
import numpy as np
import pytest

from lipcap.host import kernels
from lipcap.host.contour import scan_columns
from lipcap.host.regions import keep_lip_regions


def _masks(seed: int, n: int = 30):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        m = rng.random((rng.integers(20, 90), rng.integers(20, 120))) > rng.uniform(0.5, 0.995)
        yield cv2.dilate(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)


def test_scan_columns_matches_argmax():
    for m in _masks(0):
        cols, top, bottom = kernels.scan_columns(m)
        has = m.any(axis=0)
        np.testing.assert_array_equal(cols, np.flatnonzero(has))
        np.testing.assert_array_equal(top, m.argmax(axis=0)[has])
        np.testing.assert_array_equal(bottom, m.shape[0] - 1 - m[::-1].argmax(axis=0)[has])
    e = scan_columns(np.zeros((5, 5), bool))
    assert e.x.size == 0


@pytest.mark.parametrize("min_area,max_area", [(1, None), (12, None), (5, 60)])
def test_regions_match_opencv_statistics(min_area, max_area):
    for m in _masks(1):
        n, labels, stats, _ = cv2.connectedComponentsWithStats(m.view(np.uint8), connectivity=8)
        areas = stats[1:, cv2.CC_STAT_AREA]
        keep = areas >= min_area
        if max_area is not None:
            keep &= areas <= max_area
        expected = np.isin(labels, np.flatnonzero(keep) + 1)
        got = keep_lip_regions(m, min_area, max_area)
        np.testing.assert_array_equal(got.mask, expected)
        assert got.n_candidates == n - 1
        assert got.areas == tuple(sorted(areas[keep].tolist(), reverse=True))
        if keep.any():
            ys, xs = np.nonzero(expected)
            assert got.bbox == (xs.min(), ys.min(), xs.max(), ys.max())
        else:
            assert got.bbox is None


def test_region_boxes_of_labels():
    labels = np.array([[0, 1, 1, 0], [2, 0, 1, 0], [2, 2, 0, 3]], np.int32)
    area, box = kernels.region_boxes(labels, 5)
    np.testing.assert_array_equal(area, [0, 3, 3, 1, 0])
    np.testing.assert_array_equal(box[1:4], [[1, 0, 2, 1], [0, 1, 1, 2], [3, 2, 3, 2]])
    assert box[4, 0] > box[4, 2]  # a label with no pixel


def test_resample_loop_matches_interp():
    rng = np.random.default_rng(2)
    for _ in range(50):
        m = int(rng.integers(4, 40))
        xs, ys = rng.normal(size=m) * 20, rng.normal(size=m) * 10
        xs[-1], ys[-1] = xs[0], ys[0]
        xs[m // 3] = xs[m // 3 - 1]  # a zero-length segment
        ys[m // 3] = ys[m // 3 - 1]
        corner, half = int(rng.integers(1, m - 1)), int(rng.integers(2, 60))
        s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(ys)))])
        frac = np.arange(half) / half
        t = np.concatenate([frac * s[corner], s[corner] + frac * (s[-1] - s[corner])])
        expected = np.stack([np.interp(t, s, xs), np.interp(t, s, ys)], axis=1)
        np.testing.assert_allclose(kernels.resample_loop(xs, ys, corner, half), expected, atol=1e-9)


def test_refine_lines_finds_a_sub_pixel_edge():
    # Skin 40 above an edge at y = 10.3, lip 200 below; each pixel holds its share of lip.
    coverage = np.clip(np.arange(30) + 0.5 - 10.3, 0.0, 1.0)
    plane = np.repeat((40 + 160 * coverage)[:, None], 25, axis=1).astype(np.float32)
    n = 25  # two runs of n columns (as the upper and lower edges are), here both on this edge
    cols = np.tile(np.arange(n), 2)
    off, contrast = kernels.refine_lines(plane, np.full(2 * n, 11), cols, np.ones(2 * n, np.int64),
                                         np.ones(2 * n, bool), np.full(2 * n, 8), np.zeros(2 * n), n, 6,
                                         (3, 4), (2, 3))
    np.testing.assert_allclose(11 + off, 10.3, atol=1e-6)  # offsets are inward from the start pixel
    assert contrast == pytest.approx(160.0, abs=1e-6)


def test_lookup_bgr_matches_take():
    rng = np.random.default_rng(3)
    table = rng.integers(0, 256, 1 << 24).astype(np.uint8)
    frame = rng.integers(0, 256, (50, 70, 3)).astype(np.uint8)
    view = frame[5:40, 7:60]  # a crop, not contiguous
    code = (view[..., 0].astype(np.int64) | (view[..., 1].astype(np.int64) << 8)
            | (view[..., 2].astype(np.int64) << 16))
    out, box = kernels.lookup_bgr(view, table, np.empty(view.shape[:2], np.uint8), 250)
    np.testing.assert_array_equal(out, table[code])
    ys, xs = np.nonzero(out >= 250)
    assert box == (xs.min(), ys.min(), xs.max(), ys.max())
    assert kernels.lookup_bgr(view, table, out, 256)[1][2] < 0  # nothing reaches 256


def test_strided_medians_match_numpy():
    rng = np.random.default_rng(4)
    img = rng.integers(0, 256, (60, 80, 3)).astype(np.uint8)
    for boxes in ([(0, 60, 3, 0, 10, 3), (0, 60, 3, 70, 80, 3), (0, 8, 3, 10, 70, 3)],
                  [(0, 60, 1, 0, 1, 1)], [(10, 11, 1, 5, 6, 1), (20, 21, 1, 5, 6, 1)]):
        pix = np.concatenate([img[r0:r1:rs, c0:c1:cs].reshape(-1, 3) for r0, r1, rs, c0, c1, cs in boxes])
        med, n = kernels.strided_medians(img, np.array(boxes, np.int64))
        assert n == len(pix)
        np.testing.assert_array_equal(med, np.median(pix, axis=0))
    assert kernels.strided_medians(img, np.zeros((0, 6), np.int64))[1] == 0


def test_candidates_and_plane_equal_the_smoothed_probability():
    """ProbabilityLUT.plane_and_candidates smooths only round the candidates: the same mask as
    smoothing everything, and the same plane wherever the contour step reads it."""
    import dataclasses

    from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
    from lipcap.hil_sim.synth import generate_sequence
    from lipcap.host.classifier import ProbabilityLUT
    from lipcap.host.contour import PLANE_REACH

    frames = list(generate_sequence(8, seed=5))
    calib = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask) for k, f in enumerate(frames[:4])]
                                 ).calibration
    rng = np.random.default_rng(6)
    for sigma in (0.8, 1.0, 1.5, 2.5):
        lut = ProbabilityLUT(dataclasses.replace(calib.classifier, smooth_sigma=sigma))
        images = [f.image for f in frames] + [rng.integers(0, 256, (120, 160, 3)).astype(np.uint8)]
        images.append(np.zeros((40, 50, 3), np.uint8))  # nothing lip-coloured
        raw = ProbabilityLUT(dataclasses.replace(lut.classifier, smooth_sigma=0.0))
        impulse = np.zeros((41, 41), np.uint8)
        impulse[20, 20] = 255
        support = 20 - int(np.flatnonzero(cv2.GaussianBlur(impulse, (0, 0), sigma)[20]).min())
        for img in images:
            full = lut.probability(img)
            plane, cand = lut.plane_and_candidates(img, PLANE_REACH)
            np.testing.assert_array_equal(cand, full >= lut.cut)
            seeds = raw.probability(img) >= lut.cut  # a candidate lies within the kernel of one
            if seeds.any():
                ys, xs = np.nonzero(seeds)
                grow = support + PLANE_REACH
                y0, x0 = max(ys.min() - grow, 0), max(xs.min() - grow, 0)
                y1, x1 = ys.max() + grow + 1, xs.max() + grow + 1
                np.testing.assert_array_equal(plane[y0:y1, x0:x1], full[y0:y1, x0:x1])


def test_the_benchmark_reference_contour_is_the_pixel_contour():
    """`lipcap bench extract`'s plain-NumPy reference computes what the compiled pixel-level
    contour does, so the speed ratio compares the same work."""
    from lipcap.host.bench import _reference_contour
    from lipcap.host.contour import outer_contour

    for m in _masks(7):
        img = np.zeros((*m.shape, 3), np.uint8)
        a, b = _reference_contour(m, 40), outer_contour(img, m, 40, subpixel=False)
        if b is None:
            assert a is None
        else:
            np.testing.assert_allclose(a, b, atol=1e-9)


def test_smoothing_window_is_exact_on_a_textured_plane():
    """Below-cut texture all round the lips (as real skin has): the windowed smoothing still gives
    the full smoothing's values within reach of every seed, for each kernel size."""
    import dataclasses

    from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
    from lipcap.hil_sim.synth import generate_sequence
    from lipcap.host.classifier import ProbabilityLUT
    from lipcap.host.contour import PLANE_REACH

    f = next(iter(generate_sequence(1, seed=5)))
    clf = calibrate_thresholds([LabelledFrame("0", f.image, f.lip_mask)]).calibration.classifier
    rng = np.random.default_rng(8)
    img = np.zeros((200, 260, 3), np.uint8)
    img[..., 0] = rng.integers(0, 150, img.shape[:2])  # "probability" = the blue channel, below the cut
    img[80:110, 90:170, 0] = 255  # the lips
    for sigma in (0.8, 1.0, 1.5, 2.5):
        lut = ProbabilityLUT(dataclasses.replace(clf, smooth_sigma=sigma))
        lut._table = (np.arange(1 << 24) & 0xFF).astype(np.uint8)  # table[B | G << 8 | R << 16] = B
        lut.cut = 200
        full = lut.probability(img)
        plane, cand = lut.plane_and_candidates(img, PLANE_REACH)
        np.testing.assert_array_equal(cand, full >= 200)
        grow = int(np.ceil(3 * sigma)) + PLANE_REACH  # the kernel's reach and the contour's
        np.testing.assert_array_equal(plane[80 - grow : 110 + grow, 90 - grow : 170 + grow],
                                      full[80 - grow : 110 + grow, 90 - grow : 170 + grow])


def test_normal_samples_are_bilinear_with_edges_repeated():
    from scipy.ndimage import map_coordinates

    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    for view in (img, img[3:35, 5:50]):
        pts = rng.uniform(-3, 62, (25, 2))  # some beyond the image
        ang = rng.uniform(0, 2 * np.pi, 25)
        nor = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        got = kernels.normal_samples(view, pts, nor, -4, 9)
        off = np.arange(-4, 5)
        x = np.clip(pts[:, None, 0] + off * nor[:, None, 0], 0, view.shape[1] - 1)
        y = np.clip(pts[:, None, 1] + off * nor[:, None, 1], 0, view.shape[0] - 1)
        want = np.stack([map_coordinates(view[..., c].astype(np.float64), [y.ravel(), x.ravel()], order=1)
                         .reshape(x.shape) for c in range(3)], axis=-1)
        np.testing.assert_allclose(got, want, atol=1e-3)


def test_profile_search_matches_numpy():
    rng = np.random.default_rng(4)
    m, half, search = 12, 4, 3
    t = 2 * half + 1
    samples = rng.normal(100, 20, (m, t + 2 * search, 3)).astype(np.float32)
    mean = rng.normal(0, 10, (m, t, 3)).astype(np.float32)
    inv_var = rng.uniform(0.01, 0.1, (t, 3)).astype(np.float32)
    shift, distance = kernels.profile_search(samples, mean, inv_var, search)
    windows = np.swapaxes(np.lib.stride_tricks.sliding_window_view(samples.astype(np.float64), t, axis=1), -1, -2)
    d = windows - windows.mean(axis=-2, keepdims=True) - mean[:, None]
    cost = np.einsum("mktc,tc->mk", d * d, inv_var.astype(np.float64))
    best = cost.argmin(axis=1)
    np.testing.assert_allclose(distance, cost[np.arange(m), best] / (3 * t), rtol=1e-5)
    for j in range(m):
        b = best[j]
        want = b - search
        if 0 < b < 2 * search:
            c0, c1, c2 = cost[j, b - 1 : b + 2]
            want += 0.5 * (c0 - c2) / (c0 - 2 * c1 + c2)
        assert abs(shift[j] - want) < 1e-4
        assert abs(shift[j] - (b - search)) <= 0.5 + 1e-9  # the parabola stays within its cell
