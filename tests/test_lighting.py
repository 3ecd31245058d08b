"""Lighting adaptation: the thresholds follow a light change within the calibrated bounds."""
import json

import numpy as np
import pytest

from lipcap.calibration.thresholds import calibrate_thresholds
from lipcap.errors import FileFormatError
from lipcap.host.calib import LipCalibration
from lipcap.host.extract import Extractor
from lipcap.host.lighting import (DEADBAND, LightingAdapter, LightingReference, apply_gains, band_mask,
                                  band_samples, channel_medians, skin_band_widths)
from lipcap.host.metrics import contour_error

from lipcap.hil_sim.synth import generate_sequence

from conftest import SUBJECT, labelled


def relit(image, gains_bgr):
    return np.clip(image.astype(np.float64) * np.asarray(gains_bgr) + 0.5, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def natural():
    """Calibrated on 15 frames of natural lips (the conftest's session fixture, one lip colour)."""
    return calibrate_thresholds(labelled(15, seed=101, lips="natural")).calibration


def test_apply_gains_is_per_channel_multiply_round_and_clip():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (7, 9, 3), dtype=np.uint8)
    g = np.array([0.7, 1.0, 1.9])
    exact = np.clip(img * g, 0, 255)
    got = apply_gains(img, g)
    assert np.abs(got - exact).max() <= 0.5 + 1e-9  # rounded to nearest (ties either way)
    assert got[..., 2].max() == 255  # clipped, not wrapped


@pytest.mark.parametrize("n", [1, 2, 999, 1000])
def test_channel_medians_equal_numpy(n):
    px = np.random.default_rng(n).integers(0, 256, (n, 3), dtype=np.uint8)
    np.testing.assert_array_equal(channel_medians(px), np.median(px, axis=0))


def test_band_samples_cover_the_band_and_nothing_else():
    shape, band = (60, 90), (9, 7, 12, 5)
    hit = np.zeros(shape, int)
    for r, c in band_samples(shape, band, target=10**9):  # no striding
        hit[r, c] += 1
    np.testing.assert_array_equal(hit, band_mask(shape, band).astype(int))  # each pixel once
    n = sum(np.zeros(shape)[r, c].size for r, c in band_samples(shape, band, target=300))
    assert 200 <= n <= 450


def test_skin_band_stays_clear_of_every_calibration_lip():
    a = np.zeros((40, 60), bool)
    a[10:25, 15:45] = True
    b = np.zeros((40, 60), bool)
    b[12:30, 12:40] = True
    band = skin_band_widths((40, 60), [a, b], guard=3)
    assert band == (9, 7, 12, 7)
    m = band_mask((40, 60), band)
    assert not (m & (a | b)).any()
    assert m[:, :9].all() and m[:7].all() and m[:, -12:].all() and m[-7:].all()


def test_skin_estimate_ignores_the_lips_and_specks_in_the_band():
    crop = np.full((20, 30, 3), 100, np.uint8)
    crop[5:15, 5:25] = (0, 0, 255)  # "lips" inside, outside the band
    crop[0, :3] = 250  # a few bright specks in the band do not move a median
    ad = LightingAdapter(LightingReference((100.0, 100.0, 100.0), (4, 4, 4, 4)), time_constant_s=0.0)
    assert ad(crop) is crop and np.all(ad.gains == 1.0)
    ad(crop // 2)  # half the light: gains of 2
    np.testing.assert_allclose(ad.gains, 2.0)


def test_calibration_learns_the_skin_reference_and_wider_bounds_than_the_box_alone(natural):
    ref = natural.lighting
    assert ref is not None
    frames = labelled(15, seed=101, lips="natural")
    r = natural.roi
    crops = [f.image[r.y : r.y + r.h, r.x : r.x + r.w] for f in frames]
    np.testing.assert_allclose(ref.skin_bgr, np.median(np.concatenate(
        [c[band_mask(c.shape[:2], ref.band)] for c in crops]), axis=0), atol=0.5)
    lo, hi = ref.raw_range
    # Adapted, the box follows a wider range of light than it does unadapted.
    assert 1 / ref.gain_max < lo and ref.gain_min <= 1 / hi + 1e-9
    assert 1 / ref.gain_max <= 0.6, ref


def test_adapter_recovers_the_light_within_bounds_and_clips_beyond(natural):
    f = labelled(1, seed=202, lips="natural")[0]
    r = natural.roi
    crop = f.image[r.y : r.y + r.h, r.x : r.x + r.w]
    ad = LightingAdapter(natural.lighting, time_constant_s=0.0)
    base = ad(crop).copy()
    g0 = ad.gains.copy()  # this frame's skin is not exactly the calibration's median
    light = np.array([0.6, 0.7, 0.8])  # dim and warm
    ad(relit(crop, light))
    np.testing.assert_allclose(ad.gains, g0 / light, rtol=0.03)
    assert not ad.limited
    # Far darker than calibration showed the box can follow: gains clipped, and said so.
    ad(relit(crop, [0.1, 0.1, 0.1]))
    assert ad.limited and np.all(ad.gains <= natural.lighting.gain_max + 1e-9)
    # Under the calibration light the frame is passed through untouched.
    ad.reset()
    same = ad(base)
    if np.all(np.abs(ad.gains - 1) < DEADBAND):
        assert same is base


def test_adapter_smooths_over_time():
    ref = LightingReference((100.0, 100.0, 100.0), (2, 2, 2, 2), 0.25, 4.0)
    ad = LightingAdapter(ref, time_constant_s=0.1)
    grey = np.full((10, 10, 3), 100, np.uint8)
    ad(grey, t=0.0)
    np.testing.assert_allclose(ad.gains, 1.0)
    ad(np.full((10, 10, 3), 50, np.uint8), t=0.1)  # light halves; one time constant later …
    np.testing.assert_allclose(np.log(ad.gains), (1 - np.exp(-1)) * np.log(2.0), rtol=1e-6)
    for k in range(2, 30):
        ad(np.full((10, 10, 3), 50, np.uint8), t=0.1 * k)
    np.testing.assert_allclose(ad.gains, 2.0, rtol=1e-3)  # … and settled


@pytest.mark.parametrize("light", [(0.4, 0.4, 0.4), (0.5, 0.55, 0.6), (1.3, 1.3, 1.3), (1.25, 1.3, 1.35)])
def test_extraction_follows_light_the_fixed_box_loses(natural, light):
    """Dim, dim and warm, bright, bright and cool: adapted, the contour stays within a
    fraction of a pixel; with the calibration's fixed box it is lost or wrong by pixels."""
    frames = list(generate_sequence(12, seed=303, lips="natural", subject=SUBJECT))
    adapted = Extractor(natural)
    fixed = Extractor(natural, adapt_lighting=False)
    errors, fixed_errors = [], []
    for f in frames:
        img = relit(f.image, light)
        res = adapted(img)
        assert res.found and res.light_gains is not None
        errors.append(contour_error(res.contour, f.outline))
        old = fixed(img)
        fixed_errors.append(contour_error(old.contour, f.outline) if old.found else np.inf)
    assert np.median(errors) < 0.5, errors
    assert np.median(fixed_errors) > 2.0, fixed_errors


def test_calibration_without_lighting_still_loads_and_runs_fixed(natural, tmp_path):
    natural.save(tmp_path / "c.json")
    data = json.loads((tmp_path / "c.json").read_text())
    del data["lighting"]
    (tmp_path / "old.json").write_text(json.dumps(data))
    old = LipCalibration.load(tmp_path / "old.json")
    assert old.lighting is None and Extractor(old).lighting is None
    data["lighting"] = {"skin_bgr": [1, 2, 3], "band": [1, 1, 1, 1], "gain": 2}
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="unknown key.*gain"):
        LipCalibration.load(tmp_path / "bad.json")


def test_reference_rejects_nonsense():
    with pytest.raises(ValueError, match="skin_bgr"):
        LightingReference((0.0, 100.0, 100.0), (1, 1, 1, 1))
    with pytest.raises(ValueError, match="band"):
        LightingReference((90.0, 100.0, 100.0), (0, 0, 0, 0))
    with pytest.raises(ValueError, match="gain_min"):
        LightingReference((90.0, 100.0, 100.0), (1, 1, 1, 1), gain_min=1.2)
