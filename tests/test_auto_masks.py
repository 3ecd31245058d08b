"""Automatic lip masks: synthetic truth, teeth and cavity left out, refusals, the CLI."""
import json
import re
import subprocess
import sys

import cv2
import numpy as np
import pytest

from lipcap.calibration.auto_masks import AutoMaskConfig, NoLipsError, auto_lip_masks, evenly_spaced
from lipcap.hil_sim.synth import generate_sequence
from lipcap.host.metrics import mask_iou


@pytest.fixture(scope="module")
def frames():
    return list(generate_sequence(8, seed=5, subject=2))


def test_masks_match_truth_on_synthetic_subject(frames):
    found = auto_lip_masks([f.image for f in frames])
    ious = [mask_iou(a, f.lip_mask) for a, f in zip(found.masks, frames)]
    assert min(ious) >= 0.9, ious
    assert min(found.confidence) == 1.0
    assert found.lip_lab[1] > found.skin_lab[1]  # lips redder than skin


def test_the_same_frames_give_the_same_masks_whatever_ran_before(frames):
    """GrabCut's k-means draws on OpenCV's global random state; lipcap seeds it per call."""
    images = [f.image for f in frames]
    noisy = [np.clip(im.astype(np.int16) + np.random.default_rng(k).integers(-12, 13, im.shape), 0, 255)
             .astype(np.uint8) for k, im in enumerate(images)]  # noise: k-means' start matters
    first = auto_lip_masks(noisy).masks
    cv2.setRNGSeed(987)
    cv2.randu(np.zeros((64, 64), np.float32), 0, 1)  # another user of the random state in between
    second = auto_lip_masks(noisy).masks
    assert all(np.array_equal(a, b) for a, b in zip(first, second))


def test_teeth_and_cavity_are_not_lip(frames):
    f = max(frames, key=lambda f: f.shape.opening)
    assert f.shape.opening > 6
    mask = auto_lip_masks([g.image for g in frames]).masks[frames.index(f)]
    # The mouth's inside: within the outer outline, not lip.
    outer = np.zeros(f.lip_mask.shape, np.uint8)
    cv2.fillPoly(outer, [np.round(f.outline * 8).astype(np.int32)], 1, shift=3)
    inside = outer.astype(bool) & ~f.lip_mask
    inside = cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)  # not the edge pixels
    assert inside.sum() > 200
    assert (mask & inside).sum() / inside.sum() < 0.05


def test_without_grabcut_still_close(frames):
    found = auto_lip_masks([f.image for f in frames], AutoMaskConfig(grabcut_iters=0))
    assert min(mask_iou(a, f.lip_mask) for a, f in zip(found.masks, frames)) >= 0.75


@pytest.mark.parametrize("what", ["grey", "covered lens", "skin only"])
def test_no_lips_is_refused(what):
    rng = np.random.default_rng(3)
    base = {"grey": (128, 128, 128), "covered lens": (3, 3, 3), "skin only": (120, 140, 200)}[what]
    img = np.clip(np.array(base) + rng.normal(0, 2.5, (240, 320, 3)), 0, 255).astype(np.uint8)
    with pytest.raises(NoLipsError, match="no lip|dark"):
        auto_lip_masks([img, img.copy()])


def test_bad_arrays_are_refused():
    from lipcap.errors import InputArrayError

    with pytest.raises(InputArrayError, match="no frames"):
        auto_lip_masks([])
    with pytest.raises(InputArrayError, match="uint8"):
        auto_lip_masks([np.zeros((240, 320, 3), np.float32)])
    with pytest.raises(InputArrayError, match="frame 1"):
        auto_lip_masks([np.zeros((240, 320, 3), np.uint8), np.zeros((240, 300, 3), np.uint8)])


def test_evenly_spaced():
    assert evenly_spaced(5, 24) == [0, 1, 2, 3, 4]
    assert evenly_spaced(100, 3) == [0, 50, 99]
    assert evenly_spaced(10, 1) == [0]


def _lipcap(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "lipcap.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def test_cli_auto_calibration_writes_masks_and_report(tmp_path, frames):
    src = tmp_path / "frames"
    src.mkdir()
    for k, f in enumerate(frames):
        cv2.imwrite(str(src / f"{k:03d}.png"), f.image)
    out = tmp_path / "calib.json"
    r = _lipcap("calibrate", "thresholds", src, "--auto", "--out", out, "--masks-out", tmp_path / "masks",
                "--report", tmp_path / "report.png")
    assert r.returncode == 0, r.stderr
    assert "confidence" in r.stdout
    # The edge-profile decision is reported with the errors it was made on.
    assert re.search(r"edge profiles: (kept|left out \(too little gain\)): the frames' contours [0-9.]+ px", r.stdout)
    assert re.search(r"shape prior: (kept \(\d shape directions from \d+ outlines\)|left out \(it moved the "
                     r"contours away from their outlines\)): the frames' contours [0-9.]+ px", r.stdout)
    calib = json.loads(out.read_text())
    assert calib["mean_iou"] > 0.85
    written = sorted((tmp_path / "masks").glob("*.png"))
    assert [p.stem for p in written] == [f"{k:03d}" for k in range(len(frames))]
    m = cv2.imread(str(written[0]), cv2.IMREAD_GRAYSCALE) > 127
    assert mask_iou(m, frames[0].lip_mask) > 0.9
    assert cv2.imread(str(tmp_path / "report.png")) is not None
    # The written masks calibrate again through --masks (the fix-by-hand loop).
    r2 = _lipcap("calibrate", "thresholds", src, "--masks", tmp_path / "masks", "--out", tmp_path / "c2.json")
    assert r2.returncode == 0, r2.stderr


def test_cli_refuses_grey_frames_and_writes_nothing(tmp_path):
    src = tmp_path / "frames"
    src.mkdir()
    rng = np.random.default_rng(0)
    for k in range(3):
        cv2.imwrite(str(src / f"{k}.png"), np.clip(128 + rng.normal(0, 2, (120, 160, 3)), 0, 255).astype(np.uint8))
    r = _lipcap("calibrate", "thresholds", src, "--auto", "--out", tmp_path / "c.json")
    assert r.returncode != 0
    assert "no lip-coloured region" in r.stderr
    assert not (tmp_path / "c.json").exists()


def test_cli_option_combinations(tmp_path):
    r = _lipcap("calibrate", "thresholds", tmp_path, "--out", tmp_path / "c.json")
    assert r.returncode == 2 and "--masks" in r.stderr and "--auto" in r.stderr
    r = _lipcap("calibrate", "thresholds", tmp_path, "--masks", tmp_path, "--masks-out", tmp_path / "m",
                "--out", tmp_path / "c.json")
    assert r.returncode == 2 and "--masks-out goes with --auto" in r.stderr


def test_real_footage_masks_when_cached():
    from lipcap.calibration.bench_automasks import load_real_set, real_rows
    from lipcap.hil_sim.footage import PYFEAT, STILLS

    if PYFEAT.cached() is None or STILLS.cached() is None:
        pytest.skip("real footage not cached (fetch it with 'lipcap footage fetch'); tests never download")
    sets = [(name, *load_real_set(name)) for name in ("py-feat", "FG-NET")]
    # The first seven annotated frames (the whole set doubles this test's ~20 s).
    name, frames, anns = sets[0]
    clip = real_rows(sets=[(name, frames, [a for a in anns if a.frame in (0, 12, 24, 48, 240, 264, 312)])])
    assert {r["placement"] for r in clip} == {"closed", "smile"}
    # Lips together: whole lips, IoU as on synthetic faces. Open smile: thin bands round the teeth,
    # where the same boundary error costs far more IoU (0.63-0.77 measured); the contours still agree.
    assert min(r["iou"] for r in clip if r["placement"] == "closed") >= 0.85
    assert min(r["iou"] for r in clip if r["placement"] == "smile") >= 0.5
    for place in ("closed", "smile"):
        auto = np.mean([r["auto_pct"] for r in clip if r["placement"] == place])
        hand = np.mean([r["hand_pct"] for r in clip if r["placement"] == place])
        assert auto <= 1.5 * hand, place
    # The FG-NET stills' pale lips under blocky JPEG chroma: the automatic masks miss them, and say
    # so by their confidence, so 'calibrate thresholds --auto' leaves those frames out.
    from lipcap.calibration.auto_masks import auto_lip_masks
    from lipcap.calibration.bench_automasks import rig_view

    _, views, anns = sets[1]
    x0, y0, w, h = rig_view(anns, (240, 320))
    auto = auto_lip_masks([views[a.frame][y0 : y0 + h, x0 : x0 + w] for a in anns])
    assert len(auto.confidence) == 11 and max(auto.confidence) < 0.5  # MIN_CONFIDENCE: all refused
