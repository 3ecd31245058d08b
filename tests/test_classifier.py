"""The learnt lip colour classifier: mixtures, the lookup table, calibration files, both modes."""
import dataclasses
import json

import numpy as np
import pytest

from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
from lipcap.errors import DatasetError, FileFormatError
from lipcap.hil_sim.synth import generate_sequence
from lipcap.host.calib import LipCalibration
from lipcap.host.classifier import ProbabilityLUT, bgr_to_lab, fit_classifier, fit_mixture, thin_runs
from lipcap.host.extract import Extractor
from lipcap.host.metrics import mask_iou
from lipcap.host.threshold import lip_mask


def test_fit_mixture_recovers_two_clusters_deterministically():
    rng = np.random.default_rng(3)
    a = rng.normal([50, 20, 5], [2, 1, 1], size=(3000, 3))
    b = rng.normal([70, 5, 15], [1, 2, 1], size=(1000, 3))
    x = np.concatenate([a, b])
    g = fit_mixture(x, 2, seed=1)
    means = sorted(g.means)
    assert np.allclose(means[0], [50, 20, 5], atol=0.3)
    assert np.allclose(means[1], [70, 5, 15], atol=0.3)
    assert sorted(round(w, 2) for w in g.weights) == [0.25, 0.75]
    assert fit_mixture(x, 2, seed=1) == g  # same seed, same mixture


def test_fit_mixture_refuses_too_few_samples():
    with pytest.raises(DatasetError, match="too few colour samples"):
        fit_mixture(np.zeros((5, 3)), 2)


@pytest.fixture(scope="module")
def frames():
    return [LabelledFrame(str(k), f.image, f.lip_mask)
            for k, f in enumerate(generate_sequence(12, seed=101, lips="natural", subject=1))]


@pytest.fixture(scope="module")
def calib(frames):
    return calibrate_thresholds(frames).calibration


def test_table_matches_the_posterior(calib):
    lut = ProbabilityLUT(calib.classifier)
    rng = np.random.default_rng(0)
    colours = rng.integers(0, 256, size=(1, 5000, 3), dtype=np.uint8)
    direct = calib.classifier.posterior(bgr_to_lab(colours).reshape(-1, 3).astype(np.float64)) * 255
    raw = ProbabilityLUT(dataclasses.replace(calib.classifier, smooth_sigma=0.0)).probability(colours)
    # The 65³ grid is interpolated where the posterior is smooth, exact where it is steep.
    diff = np.abs(raw.ravel().astype(float) - direct)
    assert np.percentile(diff, 99) <= 1.0
    assert np.mean((raw.ravel() >= 128) != (direct >= 127.5)) <= 0.002
    assert lut(colours).dtype == bool


def test_classifier_reproduces_the_masks_better_than_the_box(frames, calib):
    roi = calib.roi
    lut = ProbabilityLUT(calib.classifier)
    ious_clf, ious_box = [], []
    for f in frames:
        crop = f.image[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w]
        truth = f.mask[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w]
        ious_clf.append(mask_iou(lut(crop), truth))
        ious_box.append(mask_iou(lip_mask(crop, calib.thresholds), truth))
    assert np.mean(ious_clf) >= 0.9
    assert np.mean(ious_clf) >= np.mean(ious_box) - 0.01
    assert 0.35 <= calib.classifier.threshold <= 0.65
    assert calib.classifier.edge_plane in ("probability", "luma")


def test_calibration_file_round_trip_and_old_files(calib, tmp_path):
    path = tmp_path / "c.json"
    calib.save(path)
    assert LipCalibration.load(path) == calib
    data = json.loads(path.read_text())
    del data["classifier"]  # a file from before the classifier: the HSI box
    path.write_text(json.dumps(data))
    assert LipCalibration.load(path).classifier is None
    data["classifier"] = json.loads(json.dumps(dataclasses.asdict(calib.classifier)))
    data["classifier"]["threshold"] = 1.5
    path.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="threshold"):
        LipCalibration.load(path)
    data["classifier"]["threshold"] = 0.5
    data["classifier"]["colour_space"] = "rgb"
    path.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="colour_space"):
        LipCalibration.load(path)


def test_corners_from_the_calibration_and_old_files(calib, tmp_path):
    from lipcap.host import corners
    from lipcap.host.corners import corner_step

    assert calib.classifier.corners == "valley"  # what calibration writes
    assert Extractor(calib).corners is corner_step
    assert corners._warm  # compiled before the first frame
    assert Extractor(calib, corners=None).corners is None
    path = tmp_path / "c.json"
    calib.save(path)
    data = json.loads(path.read_text())
    del data["classifier"]["corners"]  # a file from before the corner step: corners where the mask ends
    path.write_text(json.dumps(data))
    old = LipCalibration.load(path)
    assert old.classifier.corners == "mask" and Extractor(old).corners is None
    data["classifier"]["corners"] = "nearest"
    path.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="corners"):
        LipCalibration.load(path)


def test_hsi_box_mode_is_the_papers_box(frames):
    calib = calibrate_thresholds(frames, classifier="hsi-box").calibration
    assert calib.classifier is None
    f = frames[3]
    res = Extractor(calib, adapt_lighting=False)(f.image)
    roi = calib.roi
    crop = f.image[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w]
    from lipcap.host.regions import keep_lip_regions
    assert np.array_equal(res.mask, keep_lip_regions(lip_mask(crop, calib.thresholds), calib.min_area,
                                                     calib.max_area).mask)
    with pytest.raises(DatasetError, match="unknown classifier"):
        calibrate_thresholds(frames, classifier="svm")


def test_fit_classifier_refuses_empty_masks(frames):
    f = frames[0]
    with pytest.raises(DatasetError, match="too few pixels"):
        fit_classifier([f.image], [np.zeros(f.mask.shape, bool)])


def test_thin_runs_are_the_short_vertical_runs():
    m = np.zeros((12, 3), bool)
    m[1:3, 0] = True  # 2 tall
    m[2:9, 1] = True  # 7 tall
    m[0:2, 2] = m[5:11, 2] = True  # 2 and 6 tall
    got = thin_runs(m, 6)
    assert got[:, 0].tolist() == m[:, 0].tolist() and not got[:, 1].any()
    assert got[:, 2].tolist() == m[:, 2].tolist()
    assert not thin_runs(m, 0).any() and (thin_runs(m, 7) == m).all()


def test_a_thin_upper_lip_is_learnt_not_eroded_away():
    """A 2 px upper lip paler than the lower lip: the 3×3 erosion that drops the mixed edge
    pixels drops all of it, and the lip model then calls it skin; kept whole, it is lip."""
    rng = np.random.default_rng(7)

    def frame():
        img = np.empty((60, 90, 3), np.float64)
        img[:] = (130, 150, 200)  # skin, BGR
        mask = np.zeros((60, 90), bool)
        img[22:24, 15:75], mask[22:24, 15:75] = (122, 125, 192), True  # thin pale upper lip
        img[24:30, 19:71] = (50, 45, 70)  # the mouth opening
        img[30:42, 15:75], mask[30:42, 15:75] = (90, 80, 170), True  # lower lip, 12 px
        return np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8), mask

    images, masks = zip(*(frame() for _ in range(3)))
    test, _ = frame()

    def lip_share(clf, rows):
        lab = bgr_to_lab(test[rows, 20:70]).reshape(-1, 3).astype(np.float64)
        return float(np.mean(clf.posterior(lab) >= 0.5))

    kept, eroded = fit_classifier(images, masks), fit_classifier(images, masks, thin_lip_px=0)
    assert lip_share(kept, slice(22, 24)) > 0.9 and lip_share(eroded, slice(22, 24)) < 0.1
    for clf in (kept, eroded):
        assert lip_share(clf, slice(32, 40)) > 0.99 and lip_share(clf, slice(2, 15)) < 0.01
