"""Edge profiles: a contour moves to where the image across it looks like the learnt outline."""
import dataclasses
import json

import numpy as np
import pytest

from lipcap.calibration.thresholds import PROFILE_MIN_GAIN, LabelledFrame, calibrate_thresholds
from lipcap.errors import DatasetError, FileFormatError, InputArrayError
from lipcap.hil_sim.synth import generate_sequence
from lipcap.host.calib import LipCalibration
from lipcap.host.edge_profiles import (EdgeProfiles, fit_profiles, outward_normals, refine_contour,
                                       resample_halves)
from lipcap.host import kernels
from lipcap.host.extract import Extractor
from lipcap.host.metrics import contour_error, point_to_polyline_distance

SKIN = np.array([150.0, 170.0, 205.0])  # BGR
LIP = np.array([120.0, 105.0, 185.0])


def _ellipse(cx, cy, a, b, n=200):
    """An ellipse in the outline order: left corner, upper half rightwards, right corner, lower half back."""
    t = np.linspace(0.0, np.pi, n // 2, endpoint=False)
    upper = np.stack([cx - a * np.cos(t), cy - b * np.sin(t)], axis=1)
    lower = np.stack([cx + a * np.cos(t), cy + b * np.sin(t)], axis=1)
    return resample_halves(np.vstack([upper, lower]), n)


def _mouth(cx, cy, a, b, seed, drawn_out=1.5, ramp=1.2, shape=(90, 140)):
    """A lip-coloured ellipse whose colour fades into the skin over ``ramp`` px round half-axes
    (a, b); the "hand-drawn" outline lies ``drawn_out`` px outside that fade's middle (where a person
    draws the border of a soft edge), as real outlines lie off the lip probability's 50 % line."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    r = np.hypot((x - cx) / a, (y - cy) / b)
    dist = (1.0 - r) * min(a, b)  # roughly signed distance to the ellipse, + inside
    lip = 1.0 / (1.0 + np.exp(-dist / ramp))
    img = SKIN * (1 - lip[..., None]) + LIP * lip[..., None]
    img += np.random.default_rng(seed).normal(0.0, 2.0, img.shape)
    # The outline drawn_out px outside the ellipse: scale the half-axes.
    return np.clip(img + 0.5, 0, 255).astype(np.uint8), _ellipse(cx, cy, a + drawn_out, b + drawn_out)


@pytest.fixture(scope="module")
def trained():
    frames = [_mouth(70 + dx, 45 + dy, a, b, seed) for seed, (dx, dy, a, b) in
              enumerate([(0, 0, 40, 14), (3, -2, 44, 16), (-4, 2, 38, 12), (2, 3, 42, 18), (-2, -3, 46, 15)])]
    return fit_profiles([f[0] for f in frames], [f[1] for f in frames])


def test_normals_point_out_of_the_mouth_either_way_round():
    c = _ellipse(70, 45, 40, 14)
    n = outward_normals(c)
    assert np.all(np.einsum("ij,ij->i", n, c - c.mean(axis=0)) > 0)
    assert np.allclose(np.hypot(n[:, 0], n[:, 1]), 1.0)
    r = c[::-1]
    assert np.all(np.einsum("ij,ij->i", outward_normals(r), r - r.mean(axis=0)) > 0)


def test_halves_keep_their_corners():
    c = _ellipse(70, 45, 40, 14)
    r = resample_halves(c, 50)
    assert r.shape == (50, 2)
    assert np.allclose(r[0], c[0]) and np.allclose(r[25], c[100])


def test_a_curl_at_a_corner_is_straightened():
    """Shifts along a corner's fast-turning normals can curl the contour over itself; each lip is
    made to run left to right again, between the corners, with its rows untouched."""
    c = _ellipse(70, 45, 40, 14)
    assert np.array_equal(kernels.monotone_halves(c), c)  # a lip that runs left to right is left alone
    curled = c.copy()
    curled[2:7, 0] = c[0, 0] - np.array([1.0, 4.0, 6.0, 4.0, 1.0])  # the upper lip turns back past the corner
    curled[150:153, 0] = curled[147, 0] + 3.0  # and the lower lip turns back on itself
    out = kernels.monotone_halves(curled)
    assert (np.diff(curled[:101, 0]) < 0).any() and (np.diff(curled[100:, 0]) > 0).any()
    # Both lips from the left corner to the right: x never decreases.
    assert (np.diff(np.r_[out[0, 0], out[1:100, 0], out[100, 0]]) >= -1e-12).all()
    assert (np.diff(np.r_[out[0, 0], out[199:100:-1, 0], out[100, 0]]) >= -1e-12).all()
    assert np.array_equal(out[:, 1], curled[:, 1]) and np.array_equal(out[[0, 100]], c[[0, 100]])
    assert np.array_equal(out[20:140, 0], c[20:140, 0])  # far from the curls nothing moves


def test_a_contour_on_the_colour_edge_moves_to_where_the_outline_is_drawn(trained):
    img, truth = _mouth(68, 46, 41, 15, seed=99)
    on_the_fade = _ellipse(68, 46, 41, 15)  # where the lip probability would cross 50 %
    start = contour_error(on_the_fade, truth)
    assert start > 1.3
    refined = refine_contour(img, on_the_fade, trained)
    assert contour_error(refined, truth) < 0.4
    # From inside the lip too (a mask that ate into it), within the search's reach.
    inside = _ellipse(68, 46, 38, 12)
    assert contour_error(refine_contour(img, inside, trained), truth) < 0.5
    # The order stays: corners first and half-way, x increasing along the upper half.
    assert refined[0, 0] < refined[1, 0] and refined[99, 0] < refined[100, 0]
    assert abs(refined[0, 1] - 46) < 1.0 and abs(refined[100, 1] - 46) < 1.0


def test_the_move_is_bounded(trained):
    """A contour far from any lip edge moves at most search × iterations pixels."""
    img, _ = _mouth(70, 45, 40, 14, seed=7)
    far = _ellipse(70, 45, 20, 5)
    out = refine_contour(img, far, trained)
    assert np.isfinite(out).all()
    assert point_to_polyline_distance(out, far).max() <= trained.search * trained.iterations + 1e-6


def test_bad_inputs_are_refused(trained):
    img, truth = _mouth(70, 45, 40, 14, seed=1)
    with pytest.raises(DatasetError, match="at least 2"):
        fit_profiles([img], [truth])
    with pytest.raises(DatasetError, match="1 images but 2 outlines"):
        fit_profiles([img], [truth, truth])
    bad = truth.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputArrayError, match="finite"):
        refine_contour(img, bad, trained)
    with pytest.raises(InputArrayError, match="N even"):
        refine_contour(img, truth[:-1], trained)
    with pytest.raises(ValueError, match="needs"):
        dataclasses.replace(trained, mean=trained.mean[:-1])
    with pytest.raises(ValueError, match="> 0"):
        dataclasses.replace(trained, inv_var=(0.0,) + trained.inv_var[1:])
    with pytest.raises(ValueError, match="even"):
        EdgeProfiles(points=5, half=1, search=1, mean=(0.0,) * 45, inv_var=(1.0,) * 9)
    with pytest.raises(ValueError, match="half must be an integer"):
        dataclasses.replace(trained, half=1.5)
    with pytest.raises(ValueError, match="tuples"):
        dataclasses.replace(trained, mean=np.asarray(trained.mean))
    # Finite in float64, not in the float32 the search uses.
    with pytest.raises(ValueError, match="float32"):
        dataclasses.replace(trained, inv_var=(1e-50,) * len(trained.inv_var))
    with pytest.raises(InputArrayError, match="even number >= 4"):
        resample_halves(truth, 7)


@pytest.fixture(scope="module")
def outlined_calibration():
    """A synthetic subject calibrated with outlines drawn 1.5 px outside its lips' true outline: the
    profiles must learn that offset (the column scan cannot)."""
    frames = list(generate_sequence(16, seed=31, subject=2))
    def drawn(f):
        o = f.outline
        return o + 1.5 * outward_normals(o)
    res = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask, drawn(f)) for k, f in enumerate(frames[:10])])
    return res, frames[10:], drawn


def test_calibration_keeps_profiles_that_help_and_extraction_uses_them(outlined_calibration):
    res, held_out, drawn = outlined_calibration
    assert res.calibration.profiles is not None
    plain_err, refined_err = res.profiles_error_px
    assert refined_err < plain_err
    with_profiles = Extractor(res.calibration, adapt_lighting=False)
    without = Extractor(res.calibration, adapt_lighting=False, profiles=None)
    e_with = [contour_error(with_profiles(f.image).contour, drawn(f)) for f in held_out]
    e_without = [contour_error(without(f.image).contour, drawn(f)) for f in held_out]
    assert np.mean(e_without) > 1.0  # the column scan finds the lips' own edge
    assert np.mean(e_with) < 0.5 * np.mean(e_without)


def test_lips_unlike_the_speakers_are_refused_not_sent(outlined_calibration):
    """A frame whose lip edges look like none the calibration saw (here: heavily blurred, as a lip
    the mask half-missed or a face out of focus) is reported without lips; the speaker's own frames
    are not."""
    import cv2

    res, held_out, _ = outlined_calibration
    ex = Extractor(res.calibration, adapt_lighting=False)
    own = [ex(f.image) for f in held_out]
    assert all(r.found and not r.profile_refused for r in own)
    assert max(r.profile_misfit for r in own) < 1.0
    smeared = ex(cv2.GaussianBlur(held_out[0].image, (0, 0), 4.0))
    assert smeared.profile_refused and not smeared.found and smeared.contour is None
    assert smeared.profile_misfit > res.calibration.profiles.misfit_max
    # Without profiles the same frame is "found": the refusal is the profiles' evidence.
    assert Extractor(res.calibration, adapt_lighting=False, profiles=None)(
        cv2.GaussianBlur(held_out[0].image, (0, 0), 4.0)).found


def test_lips_the_roi_cuts_are_refused_but_still_followed(outlined_calibration):
    """Lips half outside the ROI look unlike the speaker's (the crop's border repeats): refused, yet
    their mask touches the border, so a followed ROI moves to them and they are found again."""
    from lipcap.host.roi_follow import RoiFollower

    res, held_out, _ = outlined_calibration
    calib = res.calibration
    ex = Extractor(calib, adapt_lighting=False)
    follower = RoiFollower(calib.roi, calib.frame_size)
    shifted = [np.roll(f.image, -(calib.roi.h // 2), axis=0) for f in held_out]  # the mouth rose
    first = ex(shifted[0], roi=follower.roi)
    assert not first.found and first.has_lip_regions and first.at_roi_edge
    found = []
    for _ in range(8):
        for img in shifted:
            r = ex(img, roi=follower.roi)
            follower.update(r.has_lip_regions, r.at_roi_edge, r.mask)
            found.append(r.found)
    assert follower.moves > 0 and all(found[-len(shifted):])


def test_calibration_leaves_profiles_out_where_they_do_not_help():
    """Masks alone on sharp synthetic lips: the column scan is already at their edge."""
    frames = list(generate_sequence(10, seed=32, subject=1))
    res = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask) for k, f in enumerate(frames)])
    plain_err, refined_err = res.profiles_error_px
    gain_frac, gain_px = PROFILE_MIN_GAIN
    kept = refined_err <= min(plain_err * (1 - gain_frac), plain_err - gain_px)
    assert (res.calibration.profiles is not None) == kept
    assert res.calibration.profiles is None and abs(refined_err - plain_err) < 0.05


def test_the_hsi_box_has_no_profiles():
    frames = list(generate_sequence(6, seed=33, subject=2))
    res = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask, f.outline) for k, f in enumerate(frames)],
                               classifier="hsi-box")
    assert res.calibration.profiles is None and res.profiles_error_px is None


def test_a_bad_outline_is_named():
    f = next(iter(generate_sequence(1, seed=34, subject=1)))
    with pytest.raises(DatasetError, match="f0: its outline must be finite"):
        calibrate_thresholds([LabelledFrame("f0", f.image, f.lip_mask, f.outline[:7])])
    # Another start or direction would teach the profiles the wrong places: refused, not guessed.
    for wrong in (np.roll(f.outline, 25, axis=0), f.outline[::-1]):
        with pytest.raises(DatasetError, match="f0: its outline must start at the left mouth corner"):
            calibrate_thresholds([LabelledFrame("f0", f.image, f.lip_mask, wrong)])


def test_profiles_round_trip_in_the_calibration_file(outlined_calibration, tmp_path):
    calib = outlined_calibration[0].calibration
    calib.save(tmp_path / "c.json")
    back = LipCalibration.load(tmp_path / "c.json")
    assert back.profiles == calib.profiles
    data = json.loads((tmp_path / "c.json").read_text())
    data["profiles"]["spare"] = 1
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="spare"):
        LipCalibration.load(tmp_path / "bad.json")
    data["profiles"].pop("spare")
    data["profiles"]["inv_var"][0] = -1.0
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="inverse variances"):
        LipCalibration.load(tmp_path / "bad.json")


def test_real_lips_come_closer_to_the_hand_outline_when_cached():
    """The py-feat clip's closed lips, frames 18 and 0 held out (calibrated on the other six each):
    the profiles are kept and bring each contour closer to the annotators' consensus."""
    from lipcap.hil_sim.footage import ANNOTATIONS, fetch_clip, labelled_frames, load_annotations, read_video
    from lipcap.registry_fetch import cache_dir

    if not (cache_dir() / "WolfgangLanger_Pexels.mp4").is_file():
        pytest.skip("real footage not cached (fetch it with 'lipcap footage fetch'); tests never download")
    frames = read_video(fetch_clip())
    anns = [a for a in load_annotations(ANNOTATIONS) if a.placement == "closed"]
    labelled = labelled_frames(frames, anns)
    for held in (18, 0):
        truth = next(a for a in anns if a.frame == held)
        res = calibrate_thresholds([labelled[a.frame] for a in anns if a.frame != held])
        assert res.calibration.profiles is not None, res.profiles_error_px
        plain = Extractor(res.calibration, profiles=None)(frames[held])
        refined = Extractor(res.calibration)(frames[held])
        assert refined.found and refined.profile_misfit < 1.0  # real lips the mask found are not refused
        before, after = (contour_error(r.contour, truth.outer) for r in (plain, refined))
        # Measured: 18: 1.67 -> 0.67 px, 0: 1.46 -> 1.17 px.
        assert after < 0.85 * before, (held, before, after)
