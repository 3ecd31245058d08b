"""Lighting adaptation: the thresholds follow a light change within the calibrated bounds."""
import json

import numpy as np
import pytest

from lipcap.calibration.thresholds import calibrate_thresholds
from lipcap.errors import FileFormatError
from lipcap.host.calib import LipCalibration
from lipcap.host.extract import Extractor
from lipcap.host.lighting import (DEADBAND, LightingAdapter, LightingReference, apply_gains, band_mask,
                                  band_samples, skin_band_widths)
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


@pytest.mark.parametrize("width", [30, 91])
def test_gains_come_from_the_band_pixels_median(width):
    """The adapter's gains are reference / median of the band's sampled pixels, per channel
    (counted over strided boxes, equal to np.median of the gathered pixels)."""
    rng = np.random.default_rng(width)
    crop = rng.integers(60, 200, (50, width, 3), dtype=np.uint8)
    band = (5, 4, 6, 3)
    ref = LightingReference((120.0, 130.0, 140.0), band, 0.25, 4.0)
    ad = LightingAdapter(ref, time_constant_s=0.0)
    ad(crop)
    px = np.concatenate([crop[r, c].reshape(-1, 3) for r, c in band_samples(crop.shape[:2], band)])
    np.testing.assert_allclose(ad.gains, np.array(ref.skin_bgr) / np.median(px, axis=0), rtol=1e-12)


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


# --- Light that varies across the ROI: the moving coloured band and the local correction ---------

from lipcap.hil_sim.synth import LightBand, apply_light_band, light_band_weight  # noqa: E402
from lipcap.host.lighting import LocalLightingAdapter  # noqa: E402


def test_light_band_weight_has_the_stated_width_strength_and_scales_with_the_frame():
    band = LightBand(strength=0.45, width=0.225, tilt_deg=0.0, phase=0.5)
    for w, h in ((400, 300), (320, 240)):
        m = light_band_weight((h, w), band, t=0.0)
        assert m.shape == (h, w) and m.dtype == np.float32
        assert abs(m.max() - 0.45) < 1e-6 and m.min() == 0.0
        row = m[h // 2]
        half = int((row >= 0.225).sum())
        assert abs(half - 0.225 * w) <= 2, (w, half)  # half-height width: 90 px of 400, 72 of 320
        assert ((row > 0) & (row < 0.45)).sum() >= 0.2 * half  # soft edges, not a step
    # A crop sees the light of its place in the frame.
    full = light_band_weight((240, 320), band, 1.3)
    crop = light_band_weight((100, 150), band, 1.3, origin=(60, 70), frame_size=(320, 240))
    np.testing.assert_allclose(crop, full[70:170, 60:210], atol=1e-6)
    # It moves sideways over a period.
    c0 = np.argmax(light_band_weight((1, 320), band, 0.0)[0] > 0.44)
    c1 = np.argmax(light_band_weight((1, 320), band, 0.4)[0] > 0.44)
    assert c1 > c0


def test_light_band_mixes_towards_its_colour_and_leaves_the_truth_alone():
    img = np.full((60, 80, 3), 100, np.uint8)
    band = LightBand(strength=0.5, colour="green", width=2.0, softness=0.0, tilt_deg=0.0, phase=0.5)
    out = apply_light_band(img, band, 0.0)  # the band covers the whole image at its full mix
    np.testing.assert_array_equal(out[30, 40], [110, 178, 105])  # BGR: halfway to (120, 255, 110)
    lit = list(generate_sequence(3, seed=7, lips="natural", subject=SUBJECT, band=LightBand(0.45, "white", phase=0.5)))
    plain = list(generate_sequence(3, seed=7, lips="natural", subject=SUBJECT))
    for a, b in zip(lit, plain):
        np.testing.assert_array_equal(a.lip_mask, b.lip_mask)
        np.testing.assert_array_equal(a.outline, b.outline)
        assert not np.array_equal(a.image, b.image)
    with pytest.raises(ValueError, match="colour"):
        LightBand(colour="pink")


def _crop(f, roi):
    return f.image[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w], f.mask[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w]


def test_local_correction_recovers_a_smooth_coloured_light(natural):
    """A soft band of light mixed towards yellow over the left of the mouth: the change of the skin
    the correction measures is the band's own (w(x, y) · (colour - skin)) within a few levels, and
    the contour under it is within half a pixel, better than with the global gains alone."""
    from lipcap.host.lighting import cell_centres, fill_cells

    f = labelled(1, seed=404, lips="natural")[0]
    r = natural.roi
    crop, mask = _crop(f, r)
    band = LightBand(strength=0.4, colour="yellow", width=0.35, tilt_deg=0.0, phase=0.3)
    lit = apply_light_band(crop, band, 0.0, origin=(r.x, r.y), frame_size=natural.frame_size)
    ad = LocalLightingAdapter(natural.lighting)
    unlit_d, lit_d = (ad.measure(c, mask) for c in (crop, lit))
    known = np.isfinite(unlit_d[..., 0]) & np.isfinite(lit_d[..., 0])
    measured = (lit_d - unlit_d)[known]
    # The truth at the cell centres: the band's weight there times (colour - this frame's skin).
    xs, ys = cell_centres(crop.shape[:2])
    cx = np.minimum(((xs + 1) / 2 * (r.w - 1)).round().astype(int), r.w - 1)
    cy = np.minimum(((ys + 1) / 2 * (r.h - 1)).round().astype(int), r.h - 1)
    wgt = light_band_weight(crop.shape[:2], band, 0.0, origin=(r.x, r.y), frame_size=natural.frame_size)[np.ix_(cy, cx)]
    skin = fill_cells(unlit_d) + ad._skin
    truth = (wgt[..., None] * (np.array([120.0, 214.0, 255.0]) - skin))[known]
    err = np.abs(measured - truth)
    assert np.abs(truth).max() > 30  # the light is strong …
    assert np.median(err) <= 2.0 and np.percentile(err, 90) <= 5.0, (np.median(err), np.percentile(err, 90))
    out = ad(lit, lips=mask)
    assert ad.fit.active and not ad.fit.uncorrectable and out.shape == crop.shape
    # … and undone well enough for the contour.
    frame = f.image.copy()
    frame[r.y : r.y + r.h, r.x : r.x + r.w] = lit
    truth_outline = next(generate_sequence(1, seed=404, lips="natural", subject=SUBJECT)).outline
    local, gains = Extractor(natural, local_lighting=True), Extractor(natural, local_lighting=False)
    for ex in (local, gains):
        ex(f.image)  # the previous frame, in plain light
    e_local = contour_error(local(frame).contour, truth_outline)
    e_gains = contour_error(gains(frame).contour, truth_outline)
    assert e_local < 0.5 and e_local < 0.5 * e_gains, (e_local, e_gains)
    # Uniform light is left to the global gains: the local step passes the crop through.
    dim = relit(crop, (0.7, 0.7, 0.7))
    assert ad(dim, lips=mask) is dim and not ad.fit.active


def test_light_beyond_correction_is_flagged_and_reported_without_lips(natural):
    """A band mixing 90 % towards white across the mouth: the correction cannot restore the lips,
    the frames say so (light_uncorrectable) and carry no contour; at 30 % nothing is flagged and
    the contour is right."""
    ex = Extractor(natural, local_lighting=True)
    strong = LightBand(strength=0.9, colour="white", tilt_deg=0.0, phase=0.5)  # centred on the frame
    flagged = []
    for k, f in enumerate(generate_sequence(4, seed=505, lips="natural", subject=SUBJECT)):
        res = ex(apply_light_band(f.image, strong, 0.0), t=k / 15)
        flagged.append(res.light_uncorrectable)
        if res.light_uncorrectable:
            assert not res.found and res.contour is None and res.light_local
    assert sum(flagged) >= 3, flagged
    ex = Extractor(natural, local_lighting=True)
    usual = LightBand(strength=0.3, colour="white", tilt_deg=0.0, phase=0.5)
    for k, f in enumerate(generate_sequence(4, seed=505, lips="natural", subject=SUBJECT)):
        res = ex(apply_light_band(f.image, usual, 0.0), t=k / 15)
        assert res.found and res.light_local and not res.light_uncorrectable
        assert contour_error(res.contour, f.outline) < 1.0


def test_calibration_from_before_the_local_correction_still_loads(natural, tmp_path):
    natural.save(tmp_path / "c.json")
    data = json.loads((tmp_path / "c.json").read_text())
    assert len(data["lighting"]["skin_poly"]) == 18 and 0 < data["lighting"]["local_mix_max"] < 1
    for key in ("skin_poly", "local_residual_max", "local_mix_max"):
        del data["lighting"][key]
    (tmp_path / "old.json").write_text(json.dumps(data))
    old = LipCalibration.load(tmp_path / "old.json")
    assert old.lighting.skin_poly == () and old.lighting.local_mix_max == 0.0
    f = next(generate_sequence(1, seed=606, lips="natural", subject=SUBJECT))
    assert Extractor(old)(f.image).found  # uniform skin reference, no bounds checked
    with pytest.raises(ValueError, match="skin_poly"):
        LightingReference((90.0, 100.0, 100.0), (1, 1, 1, 1), skin_poly=(1.0, 2.0))


def test_band_fault_of_the_simulated_device_is_seeded_and_checked():
    from lipcap.errors import ConfigError
    from lipcap.hil_sim.sim_device import Faults, _lighting

    img = np.full((240, 320, 3), 120, np.uint8)
    f = Faults(light_band=0.45, light_band_colour="green", seed=3)
    a = [_lighting(img, k, 15.0, f) for k in range(0, 60, 6)]
    b = [_lighting(img, k, 15.0, Faults(light_band=0.45, light_band_colour="green", seed=3)) for k in range(0, 60, 6)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b))  # same seed, same light
    assert any(not np.array_equal(x, img) for x in a)
    over = Faults(light_band=0.45, light_band_cycles=1.0)
    assert np.array_equal(_lighting(img, 61, 15.0, over), img)  # gone after one crossing (4 s)
    with pytest.raises(ConfigError, match="colour"):
        Faults(light_band=0.4, light_band_colour="pink")
