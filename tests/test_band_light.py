"""The band model of the local lighting correction: one colour of light mixed in by a weight that
varies across the ROI, fitted on the skin and undone exactly (lipcap/host/band_light.py), and its
compiled kernels (lipcap/host/band_kernels.py) against the NumPy functions."""
import math

import numpy as np
import pytest

from lipcap.calibration.thresholds import calibrate_thresholds
from lipcap.hil_sim.synth import LightBand, apply_light_band, generate_sequence, light_band_weight
from lipcap.host import band_kernels as kernels
from lipcap.host.band_light import (across_profile, band_misfit, band_weights, edge_of_cube, fit_band_light,
                                    harmonic_fill, light_direction, scan_direction, unmix)
from lipcap.host.extract import Extractor
from lipcap.host.metrics import contour_error

from conftest import SUBJECT, labelled

GREEN_BGR = np.array([120.0, 255.0, 110.0])


def mixed(s, g, C, w):
    return (1.0 - w)[:, None] * (g * s) + w[:, None] * C


def cells(seed=0, n=120, lit=0.4):
    """Skin cells of a smooth calibration skin, a uniform light change and a band over some."""
    rng = np.random.default_rng(seed)
    s = np.array([122.0, 152.0, 206.0]) * (1 + 0.05 * rng.uniform(-1, 1, (n, 1))) + rng.normal(0, 2, (n, 3))
    w = np.where(rng.uniform(size=n) < lit, rng.uniform(0.05, 0.45, n), 0.0)
    return s, w


@pytest.mark.parametrize("colour", [(120.0, 255.0, 110.0), (120.0, 214.0, 255.0), (255.0, 255.0, 255.0)])
def test_fit_recovers_a_saturated_colour_the_gains_and_the_weights(colour):
    """Green, yellow and white light (each with a channel at full scale, as the band fault's
    colours): from the cells' colours alone, the fit finds the colour, the uniform gains and each
    cell's weight."""
    s, w = cells()
    g = np.array([1.15, 1.08, 1.1])
    C = np.asarray(colour)
    rng = np.random.default_rng(1)
    m = mixed(s, g, C, w) + rng.normal(0, 1.5, s.shape)  # sensor noise on the cell means
    gf, Cf, wf = fit_band_light(m, s)
    np.testing.assert_allclose(gf, g, atol=0.01)
    np.testing.assert_allclose(Cf, C, atol=4.0)
    # The noise moves a weight by about its size over the colour's distance from the skin (1.5 / 61
    # levels for yellow, / 145 for green).
    sigma = 1.5 / np.linalg.norm(C - g * s.mean(axis=0))
    err = np.abs(wf - w)
    assert err.max() < 4.5 * sigma + 0.005 and np.median(err) < 1.5 * sigma, (err.max(), np.median(err), sigma)
    # Started from the colour of earlier frames, it ends in the same place.
    _, C2, _ = fit_band_light(m, s, colour=Cf + 10, gains=gf)
    np.testing.assert_allclose(C2, Cf, atol=2.0)
    assert band_misfit(m, s, gf, Cf, wf) < 0.5 * band_misfit(m, s, gf, Cf, np.zeros_like(wf))


def test_fit_of_a_pale_colour_never_overstates_the_mix():
    """A pale colour mixed in is indistinguishable, on skin alone, from a weaker mix of a deeper
    one on the same line: the fit takes the weakest (the colour at the cube's edge), so the inverse
    restores part of the lips' contrast and never more than all of it."""
    s, w = cells(seed=2)
    C = np.array([150.0, 200.0, 150.0])  # no channel at full scale
    m = mixed(s, np.ones(3), C, w)
    _, Cf, wf = fit_band_light(m, s)
    assert np.all(wf <= w + 0.01) and wf[w > 0.2].min() > 0.2 * w[w > 0.2].min()
    assert np.isclose(Cf.max(), 255.0) or np.isclose(Cf.min(), 0.0)


def test_edge_of_cube_ignores_channels_that_cannot_bound_the_colour():
    anchor = np.array([140.0, 160.0, 200.0])
    np.testing.assert_allclose(edge_of_cube(anchor, anchor + [0.0, 10.0, -10.0]), [140.0, 255.0, 105.0])
    # Red already clipped at 255 (bright skin): the ray's exit is taken from green.
    clipped = np.array([140.0, 160.0, 252.0])
    np.testing.assert_allclose(edge_of_cube(clipped, clipped + [0.0, 10.0, 3.0]), [140.0, 255.0, 280.5])
    np.testing.assert_array_equal(edge_of_cube(anchor, anchor), anchor)


def test_harmonic_fill_is_exact_for_a_linear_field_and_keeps_measured_cells():
    y, x = np.mgrid[0:9, 0:16].astype(np.float64)
    field = 0.02 * x - 0.01 * y + 0.1
    holes = field.copy()
    holes[3:7, 2:14] = np.nan
    out = harmonic_fill(holes)
    np.testing.assert_allclose(out, field, atol=1e-5)
    np.testing.assert_array_equal(out[np.isfinite(holes)], holes[np.isfinite(holes)].astype(np.float32))
    np.testing.assert_allclose(kernels.membrane_fill(holes.astype(np.float32)), field, atol=1e-3)
    assert np.isnan(harmonic_fill(np.full((3, 3), np.nan))).all()


@pytest.mark.parametrize("tilt", [-15.0, 0.0, 10.0])
def test_light_direction_is_across_the_band(tilt):
    band = LightBand(strength=0.45, tilt_deg=tilt, phase=0.5, width=0.3)
    w = light_band_weight((240, 320), band, 0.0)
    cellsw = w[5::12, 5::12].astype(np.float64)
    cellsw[6:13, 6:20] = np.nan  # the mouth
    a = light_direction(cellsw)
    assert a is not None and abs(math.degrees(a) - tilt) < 3.0, (a, tilt)
    assert light_direction(np.full((9, 16), 0.2)) is None  # uniform: no direction
    # Only the top and bottom strips seen (no lips found yet): the samples still tell it.
    ys, xs = np.mgrid[1:240:3, 1:320:3]
    strips = (ys < 14) | (ys > 225)
    a = scan_direction(xs[strips].astype(float), ys[strips].astype(float), w[ys, xs][strips].astype(float), 3.0)
    assert a is not None and abs(math.degrees(a) - tilt) <= 2.5, (a, tilt)
    assert scan_direction(xs[strips].astype(float), ys[strips].astype(float), np.zeros(strips.sum()), 3.0) is None


def test_across_profile_bins_and_leaves_out_sparse_bins():
    u = np.array([0.0, 0.5, 1.0, 3.1, 3.2, 3.3, 9.0])
    w = np.array([0.0, 0.0, 0.3, 0.4, 0.4, 0.4, 1.0])
    centres, values = across_profile(u, w, 3.0)
    np.testing.assert_allclose(centres, [0.5, 3.2])
    np.testing.assert_allclose(values, [0.1, 0.4])
    assert across_profile(u[:2], w[:2], 3.0) is None


def test_unmix_inverts_the_mix_within_a_level():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (30, 40, 3)).astype(np.float64)
    w = np.clip(rng.uniform(-0.2, 0.7, (30, 40)), 0, None).astype(np.float32)
    lit = np.clip(np.round((1 - w[..., None]) * img + w[..., None] * GREEN_BGR), 0, 255).astype(np.uint8)
    back = unmix(lit, w, GREEN_BGR)
    # Rounding the lit image loses up to half a level, which the inverse scales by 1/(1 - w).
    assert np.all(np.abs(back.astype(float) - img) <= 0.5 / (1 - w[..., None]) + 0.51)
    fast = kernels.unmix_pixels(lit, w, GREEN_BGR, 0.95, 0.002)
    assert np.abs(fast.astype(int) - back.astype(int)).max() <= 1
    assert unmix(lit, np.zeros_like(w), GREEN_BGR) is lit


def test_compiled_fit_and_weights_equal_numpy():
    s, w = cells(seed=4)
    m = mixed(s, np.array([0.95, 1.05, 1.0]), GREEN_BGR, w) + np.random.default_rng(5).normal(0, 1.5, s.shape)
    g, C, wf = fit_band_light(m, s)
    none = np.zeros(3)
    gk, Ck, wk = kernels.fit_band(m, s, none, none, False, 4, 0.95)
    np.testing.assert_allclose(gk, g, atol=1e-9)
    np.testing.assert_allclose(Ck, C, atol=1e-6)
    np.testing.assert_allclose(wk, wf, atol=1e-9)
    assert math.isclose(kernels.misfit(m, s, g, C, wf), band_misfit(m, s, g, C, wf), rel_tol=1e-9)
    start = kernels.fit_band(m, s, C + 5, g, True, 4, 0.95)
    np.testing.assert_allclose(start[1], fit_band_light(m, s, C + 5, g)[1], atol=1e-6)
    sub = np.random.default_rng(6).integers(0, 256, (12, 20, 3), dtype=np.uint8)
    skin = np.broadcast_to(np.float32([122, 152, 206]), (12, 20, 3)).copy()
    np.testing.assert_allclose(kernels.sample_weights(sub, skin, g, C, 0.0, 0.95),
                               band_weights(sub.astype(np.float64), skin.astype(np.float64), g, C), atol=1e-5)


def test_compiled_band_unmix_equals_the_profile_interpolated_and_unmixed():
    rng = np.random.default_rng(7)
    crop = rng.integers(0, 256, (50, 70, 3), dtype=np.uint8)
    # A band's profile as the adapter measures it: a bin every 3 px, 25 px soft edges, noise.
    centres = np.arange(-20.0, 90.0, 3.0) + rng.uniform(-0.5, 0.5, 37)
    edge = np.clip((np.abs(centres - 35.0) - 10.0) / 25.0, 0.0, 1.0)
    values = np.clip(0.45 * 0.5 * (1 + np.cos(np.pi * edge)) + rng.normal(0, 0.01, 37), 0, None)
    rest = rng.normal(0, 0.02, (50, 70)).astype(np.float32)
    a = math.radians(12.0)
    y, x = np.mgrid[0:50, 0:70]
    w = np.clip(np.interp(x * math.cos(a) + y * math.sin(a), centres, values) + rest, 0, 0.95).astype(np.float32)
    ref = unmix(crop, w, GREEN_BGR)
    got = kernels.unmix_band(crop, rest, centres, values, math.cos(a), math.sin(a), GREEN_BGR, 0.95, 0.002)
    # The kernel tabulates the profile every 1/8 px: on the edges' slope (under 0.03 per px) a
    # weight within 0.002, a level after the inverse's gain at most, plus rounding.
    diff = np.abs(got.astype(int) - ref.astype(int))
    assert diff.max() <= 2 and (diff > 1).mean() < 0.01, (diff.max(), (diff > 1).mean())


@pytest.fixture(scope="module")
def natural():
    return calibrate_thresholds(labelled(15, seed=101, lips="natural")).calibration


@pytest.mark.parametrize("colour", ["green", "yellow"])
def test_band_model_keeps_the_contour_under_a_moving_band(natural, colour):
    """A 45 % band crossing the mouth (frames 12-44 of a 15 fps sequence: the band enters and
    crosses the mouth): with the band model the contour stays within 2 px on every frame and is
    found on all; the offset model, on green, is wrong by several pixels on some (README: p95 4 px)."""
    band = LightBand(strength=0.45, colour=colour)
    frames = list(generate_sequence(44, seed=303, lips="natural", subject=SUBJECT, band=band, fps=15.0))
    results = {}
    for model in ("band", "offset") if colour == "green" else ("band",):
        ex = Extractor(natural, local_lighting=True)
        ex.lighting.local.model = model
        errors = []
        for k, f in enumerate(frames):
            res = ex(f.image, t=k / 15.0)
            if k >= 12:
                errors.append(contour_error(res.contour, f.outline) if res.found else np.inf)
        results[model] = np.asarray(errors)
    band_err = results["band"]
    assert np.isfinite(band_err).all() and band_err.max() <= 2.0, band_err.max()
    assert np.median(band_err) <= 0.2
    if colour == "green":
        assert results["offset"].max() > 2.0 * band_err.max()


def test_band_model_weights_match_the_true_band_inside_the_mouth(natural):
    """The weights the band model gives the mouth's cells (no skin there to measure) follow the
    band's true weight: the profile across the band reaches into the mouth."""
    from lipcap.host.lighting import LocalLightingAdapter, cell_centres

    f = labelled(1, seed=404, lips="natural")[0]
    r = natural.roi
    crop = f.image[r.y : r.y + r.h, r.x : r.x + r.w]
    mask = f.mask[r.y : r.y + r.h, r.x : r.x + r.w]
    band = LightBand(strength=0.45, colour="green", tilt_deg=10.0, phase=0.45)
    lit = apply_light_band(crop, band, 0.0, origin=(r.x, r.y), frame_size=natural.frame_size)
    ad = LocalLightingAdapter(natural.lighting)
    ad(lit, lips=mask)
    assert ad.fit.active and not ad.fit.uncorrectable
    xs, ys = cell_centres(crop.shape[:2])
    cx = np.minimum(np.round((xs + 1) / 2 * (r.w - 1)).astype(int), r.w - 1)
    cy = np.minimum(np.round((ys + 1) / 2 * (r.h - 1)).astype(int), r.h - 1)
    truth = light_band_weight(crop.shape[:2], band, 0.0, origin=(r.x, r.y),
                              frame_size=natural.frame_size)[np.ix_(cy, cx)]
    mouth = ~np.isfinite(ad.measure(lit, mask)[..., 0])
    assert mouth.sum() >= 10 and truth[mouth].max() > 0.3  # the band is over the mouth …
    assert np.abs(ad.weights[mouth] - truth[mouth]).max() < 0.08  # … and its weight known there


def test_a_mix_bound_from_before_the_band_model_is_not_applied_to_it():
    """Files written before the band model hold the offset model's mix estimate as the bound: the
    band model does not compare its own (larger) estimate with it, and says so once."""
    import warnings

    from lipcap.host.lighting import LightingReference, LocalLightingAdapter

    old = LightingReference((120.0, 130.0, 140.0), (4, 4, 4, 4), local_mix_max=0.55)
    new = LightingReference((120.0, 130.0, 140.0), (4, 4, 4, 4), local_mix_max=0.8, local_mix_model="band")
    band = LocalLightingAdapter(old, model="band")
    with pytest.warns(UserWarning, match="recalibrate"):
        assert band._mix_bound() == 0.0  # the file's bound is the offset model's
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert band._mix_bound() == 0.0  # warned once
    assert LocalLightingAdapter(old, model="offset")._mix_bound() == 0.55
    assert LocalLightingAdapter(new, model="band")._mix_bound() == 0.8
    with pytest.warns(UserWarning, match="'band' model"):
        assert LocalLightingAdapter(new, model="offset")._mix_bound() == 0.0
    with pytest.raises(ValueError, match="local_mix_model"):
        LightingReference((120.0, 130.0, 140.0), (4, 4, 4, 4), local_mix_model="banded")
