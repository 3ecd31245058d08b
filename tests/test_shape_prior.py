"""The calibration outlines' shape prior: shapes up to a similarity; spikes cut, clean columns kept."""
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
from lipcap.errors import DatasetError, FileFormatError
from lipcap.hil_sim.synth import generate_sequence
from lipcap.host.calib import LipCalibration
from lipcap.host.contour import LipEdges
from lipcap.host.extract import Extractor
from lipcap.host.metrics import contour_error, point_to_polyline_distance
from lipcap.host.shape_prior import constrain_with_prior, fit_shape, fit_shape_prior

from test_shape_fit import _spiked


def _lens(upper: float, lower: float, w: float = 60.0, n: int = 200) -> np.ndarray:
    """A mouth of two arcs, (n, 2) in outer_contour's order, corners at (∓w/2, 0), y down."""
    h = n // 2
    t = np.linspace(-1, 1, h + 1)
    up = np.column_stack([t * w / 2, -upper * (1 - t ** 2)])
    lo = np.column_stack([t[::-1] * w / 2, lower * (1 - t[::-1] ** 2)])
    return np.vstack([up, lo[1:-1]])


def _pose(c: np.ndarray, scale: float, angle: float, shift) -> np.ndarray:
    r = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    return scale * c @ r.T + np.asarray(shift, float)


def _edges(upper_fn, lower_fn, x0: int, x1: int) -> LipEdges:
    x = np.arange(x0, x1 + 1, dtype=float)
    return LipEdges(x, upper_fn(x), lower_fn(x), np.array([x0 - 0.5, upper_fn(np.array([x0 - 0.5]))[0]]),
                    np.array([x1 + 0.5, upper_fn(np.array([x1 + 0.5]))[0]]))


def _lens_edges(cx=160.0, cy=120.0, w=80.0, upper=14.0, lower=18.0):
    def u(x):
        return cy - upper * (1 - ((x - cx) / (w / 2)) ** 2)

    def lo(x):
        return cy + lower * (1 - ((x - cx) / (w / 2)) ** 2)
    return _edges(u, lo, int(cx - w / 2) + 1, int(cx + w / 2) - 1)


@pytest.fixture(scope="module")
def family_prior():
    rng = np.random.default_rng(5)
    outlines = [_pose(_lens(rng.uniform(8, 16), rng.uniform(12, 24)), rng.uniform(0.8, 1.3),
                      rng.uniform(-0.15, 0.15), rng.uniform(50, 200, 2)) for _ in range(8)]
    return fit_shape_prior(outlines)


def _edges_of(contour: np.ndarray) -> LipEdges:
    """Column edges of a contour in outer_contour's order (each lip a function of x)."""
    h = contour.shape[0] // 2
    up = contour[: h + 1]
    lo = np.vstack([contour[h:], contour[:1]])[::-1]
    x = np.arange(math.ceil(contour[:, 0].min() + 0.5), math.floor(contour[:, 0].max() - 0.5) + 1, dtype=float)
    return LipEdges(x, np.interp(x, up[:, 0], up[:, 1]), np.interp(x, lo[:, 0], lo[:, 1]), contour[0], contour[h])


def test_one_shape_in_any_pose_is_recovered():
    base = _lens(10, 16)
    prior = fit_shape_prior([_pose(base, s, a, (t, 2 * t)) for s, a, t in ((1, 0, 0), (1.2, 0.1, 30),
                                                                           (0.9, -0.2, 70), (1.1, 0.3, 5))])
    assert prior.std == ()  # every outline the same shape: nothing varies up to a similarity
    target = _pose(base, 1.37, -0.12, (120.0, 80.0))
    shape, weights = fit_shape(_edges_of(target), prior)
    assert point_to_polyline_distance(shape, target).max() < 0.1  # px, on a mouth 82 px wide
    assert weights.all()


def test_a_new_shape_of_the_family_is_fitted_closely(family_prior):
    target = _pose(_lens(12, 20), 1.1, 0.05, (160.0, 120.0))
    shape, _ = fit_shape(_edges_of(target), family_prior)
    assert contour_error(shape, target) < 0.3  # px: two directions of a nonlinear family


def test_the_prior_has_unit_mean_and_orthonormal_directions(family_prior):
    mean, comp, std = family_prior.arrays
    assert abs(mean @ mean - 1) < 1e-9
    assert comp.shape == (2, 2 * family_prior.points)
    assert np.allclose(comp @ comp.T, np.eye(2), atol=1e-9)
    assert np.abs(comp @ mean).max() < 1e-9  # shape directions, not the mean's own size
    assert (std > 0).all() and std[0] >= std[1]
    assert family_prior.n_frames == 8


def test_a_mouth_opened_wider_than_any_outline_is_left_as_measured(family_prior):
    """The puppet's extremes are the point: a mouth two to four times as open as the widest
    calibration outline (lower lip 24 px deep at most there), or with a thinner upper lip, is not
    pulled back towards the outlines' shapes (the prior's linear directions cannot follow such
    shapes: most columns disagree, which is no spike). Held to ±3 SD instead of free, the
    coefficients would pull (20, 70) in over 25 columns."""
    for upper, lower in ((16.0, 48.0), (20.0, 70.0), (24.0, 90.0), (4.0, 60.0)):
        wide = _lens_edges(cx=160.0, cy=120.0, w=80.0, upper=upper, lower=lower)
        out, replaced = constrain_with_prior(wide, family_prior)
        assert replaced == 0 and out is wide, (upper, lower)
    # Lopsided (the lower lip's depth growing from 45 px on the left to 58 on the right): the fit
    # lies outside the edges there; with outward moves allowed beyond 15 % without a step, 24
    # columns went up to 4.4 px into the chin.
    def bulge(x):
        return 1 - ((x - 160.0) / 40.0) ** 2

    lopsided = _edges(lambda x: 120.0 - 14.0 * bulge(x),
                      lambda x: 120.0 + (45.0 + 13.0 * (x - 120.0) / 80.0) * bulge(x), 121, 199)
    out, replaced = constrain_with_prior(lopsided, family_prior)
    assert replaced == 0 and out is lopsided


@pytest.mark.parametrize("width", [20, 26, 30])
def test_a_lip_the_mask_missed_over_a_third_of_its_columns_is_restored(family_prior, width):
    """More columns than a spike may take (MAX_PULLED_IN) move, outward, where the run between
    two steps is the outlier (a bridged fit): lip restored. (The single 15 % bound left 26 and 30
    columns as measured.)"""
    clean = _lens_edges(cx=150.0, cy=110.0, w=80.0, upper=12.0, lower=17.0)
    top = clean.top.copy()
    at = slice(clean.x.size - 5 - width, clean.x.size - 5)  # the right part of the upper lip
    top[at] += 10.0  # its edge 10 px low, a step at each end: the thin lip over the corner called skin
    out, replaced = constrain_with_prior(replace(clean, top=top), family_prior)
    assert replaced == width
    assert np.abs(out.top[at] - clean.top[at]).max() < 1.0  # 0.4-0.8 px measured
    others = np.ones(clean.x.size, bool)
    others[at] = False
    assert np.array_equal(out.top[others], top[others]) and np.array_equal(out.bottom, clean.bottom)


def test_a_lip_missed_over_half_its_columns_is_left_as_measured(family_prior):
    """Beyond MAX_REPLACED the fit is torn between lip and miss: nothing is replaced."""
    clean = _lens_edges(cx=150.0, cy=110.0, w=80.0, upper=12.0, lower=17.0)
    top = clean.top.copy()
    top[clean.x.size - 45 : clean.x.size - 5] += 10.0
    missed = replace(clean, top=top)
    out, replaced = constrain_with_prior(missed, family_prior)
    assert replaced == 0 and out is missed


def test_jump_runs_split_an_edge_at_its_steps():
    from lipcap.host.shape_prior import jump_runs

    y = np.array([10.0, 10.5, 11.0, 20.0, 20.5, 21.0, 21.5, 12.0, 12.5])
    assert jump_runs(y, jump=8.0) == [(0, 3), (3, 7), (7, 9)]
    assert jump_runs(y, jump=9.2) == [(0, 7), (7, 9)]  # only the 9.5-px step is a jump
    assert jump_runs(np.linspace(0.0, 40.0, 9), jump=8.0) == []  # a steep but smooth edge has none


def test_bridged_draws_a_line_between_the_columns_either_side_or_to_a_corner():
    from lipcap.host.shape_prior import bridged

    x = np.arange(10.0, 20.0)
    e = LipEdges(x, np.full(10, 5.0), np.full(10, 30.0), np.array([9.0, 17.0]), np.array([20.0, 18.0]))
    e.bottom[3:6] = 45.0
    mid = bridged(e, "bottom", 3, 6)
    assert np.allclose(mid.bottom, 30.0) and np.array_equal(mid.top, e.top)
    start = bridged(e, "top", 0, 2)  # from the left corner (9, 17) to column 12's 5.0
    assert np.allclose(start.top[:2], [17.0 - 12.0 / 3, 17.0 - 24.0 / 3]) and np.allclose(start.top[2:], 5.0)
    end = bridged(e, "top", 8, 10)  # from column 17's 5.0 to the right corner (20, 18)
    assert np.allclose(end.top[8:], [5.0 + 13.0 / 3, 5.0 + 26.0 / 3])


def test_clean_edges_are_left_as_measured(family_prior):
    edges = _lens_edges()
    out, replaced = constrain_with_prior(edges, family_prior)
    assert replaced == 0 and out is edges


# A narrow spike, one over a seventh of the mouth's width, and one over a quarter (20 columns 15 px
# deep: the plain robust fit is torn between lip and spike; the run between the spike's two steps,
# tried as the outlier, explains the rest of the mouth: see the module docstring).
@pytest.mark.parametrize("width", [5, 12, 20])
def test_a_spike_is_cut_and_the_other_columns_keep_their_edges(family_prior, width):
    clean = _lens_edges(cx=150.0, cy=110.0, w=80.0, upper=12.0, lower=17.0)
    bottom = clean.bottom.copy()
    at = slice(40, 40 + width)
    bottom[at] += 15.0  # the mask leaking into the chin
    spiked = replace(clean, bottom=bottom)
    out, replaced = constrain_with_prior(spiked, family_prior)
    assert replaced == width
    assert np.abs(out.bottom[at] - clean.bottom[at]).max() < 1.0  # back on the lip, not 15 px off
    kept = np.ones(clean.x.size, bool)
    kept[at] = False
    # Every clean column keeps its measured (sub-pixel) edge: copied, not recomputed.
    assert np.array_equal(out.bottom[kept], spiked.bottom[kept]) and np.array_equal(out.top, clean.top)


def test_calibration_learns_a_prior_that_cuts_a_spike_into_the_chin():
    train = list(generate_sequence(12, seed=101, subject=3))
    result = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask) for k, f in enumerate(train)])
    calib = result.calibration
    assert calib.shape_prior is not None and calib.shape_prior.n_frames == 12
    assert all(np.isfinite(result.shape_prior_error_px))  # the keep rule's figures are reported
    # Clean calibration shapes vary in their openness: the prior's directions are shape, not size.
    mean, comp, _ = calib.shape_prior.arrays
    assert np.abs(comp @ mean).max() < 1e-9
    with_prior, without = Extractor(calib, adapt_lighting=False), Extractor(calib, adapt_lighting=False,
                                                                         shape_prior=None)
    worst_with, worst_without, err_with, err_without = [], [], [], []
    for f in generate_sequence(6, seed=202, subject=3):
        img = _spiked(f)
        a, b = without(img), with_prior(img)
        worst_without.append(point_to_polyline_distance(a.contour, f.outline).max())
        worst_with.append(point_to_polyline_distance(b.contour, f.outline).max())
        err_with.append(contour_error(with_prior(f.image).contour, f.outline))
        err_without.append(contour_error(without(f.image).contour, f.outline))
    assert min(worst_without) > 2.0  # the blob really makes a spike …
    assert np.median(worst_with) < 0.5 * np.median(worst_without)  # … that no calibration shape makes
    assert np.median(err_with) <= np.median(err_without) + 0.03  # clean frames keep their accuracy


def test_the_prior_survives_the_calibration_file(tmp_path, family_prior):
    calib = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask)
                                  for k, f in enumerate(generate_sequence(3, seed=7))]).calibration
    assert calib.shape_prior is None  # three frames: too few to leave one out
    calib = replace(calib, shape_prior=family_prior)
    path = tmp_path / "calib.json"
    calib.save(path)
    assert LipCalibration.load(path).shape_prior == family_prior
    data = json.loads(path.read_text())
    data["shape_prior"]["stdev"] = data["shape_prior"].pop("std")
    path.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="stdev"):
        LipCalibration.load(path)


@pytest.mark.parametrize("change, message", [
    (dict(points=7), "even"),
    (dict(mean=(0.0,) * 100), "unit size"),
    (dict(std=(1.0, -1.0)), "> 0"),
    (dict(components=(0.0,) * 200), "orthonormal"),
    (dict(std=(1.0,)), "needs"),
    (dict(k=float("nan")), "finite"),
    (dict(rounds=0), "rounds"),
    (dict(n_frames=-1), "n_frames"),
])
def test_a_malformed_prior_is_refused(family_prior, change, message):
    with pytest.raises(ValueError, match=message):
        replace(family_prior, **change)


def test_a_replaced_edge_never_crosses_the_other_lip(family_prior):
    """A flat upper lip (beyond the family's shapes) over a spiked lower one: the fitted shape's
    edges may cross the measured ones, the replaced columns must not (the contour would loop)."""
    clean = _lens_edges(cx=150.0, cy=110.0, w=80.0, upper=1.0, lower=16.0)
    bottom = clean.bottom.copy()
    bottom[30:33] += 15.0
    out, replaced = constrain_with_prior(replace(clean, bottom=bottom), family_prior)
    assert replaced > 0
    assert (out.top <= out.bottom).all()


def test_edges_that_are_not_finite_are_left_alone(family_prior):
    clean = _lens_edges()
    top = clean.top.copy()
    top[3] = np.nan
    bad = replace(clean, top=top)
    out, replaced = constrain_with_prior(bad, family_prior)
    assert out is bad and replaced == 0


def test_too_few_or_empty_outlines_are_refused():
    with pytest.raises(DatasetError, match="at least 3"):
        fit_shape_prior([_lens(10, 15), _lens(11, 15)])
    with pytest.raises(DatasetError, match="no area"):
        fit_shape_prior([_lens(10, 15), _lens(11, 15), np.zeros((20, 2))])
    with pytest.raises(DatasetError, match="no area"):  # a line drawn there and back
        fit_shape_prior([_lens(10, 15), _lens(11, 15), _lens(0.0, 0.0)])
