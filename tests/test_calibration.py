import json

import cv2
import numpy as np
import pytest

from lipcap.calibration.dataset import load_labelled
from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds, choose_roi
from lipcap.errors import DatasetError, FileFormatError
from lipcap.hil_sim.synth import generate_sequence
from lipcap.host.calib import LipCalibration


@pytest.fixture(scope="module")
def sample_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("samples")
    (d / "frames").mkdir()
    (d / "masks").mkdir()
    for k, f in enumerate(generate_sequence(6, seed=7)):
        cv2.imwrite(str(d / "frames" / f"f{k}.png"), f.image)
        cv2.imwrite(str(d / "masks" / f"f{k}.png"), f.lip_mask.astype(np.uint8) * 255)
    return d


def test_calibration_reproduces_masks_and_roi_contains_them(calibrated):
    lips, result = calibrated
    c = result.calibration
    assert all(v > 0.8 for v in result.per_frame_iou), result.per_frame_iou
    assert c.roi.w % 2 == 0 and c.roi.h % 2 == 0
    assert c.min_area >= 1 and c.n_frames == 15
    if lips == "blue":
        assert c.thresholds.hue_min < 240 < c.thresholds.hue_max or c.thresholds.hue_is_full
    else:  # natural lips are red: the hue range covers 0/360 or is unconstrained
        t = c.thresholds
        assert t.hue_is_full or t.hue_min > t.hue_max or t.hue_min < 5 or t.hue_max > 355


def test_roi_is_union_plus_margin():
    a = np.zeros((100, 120), bool)
    a[40:50, 30:60] = True
    b = np.zeros((100, 120), bool)
    b[45:60, 50:90] = True
    roi = choose_roi([a, b], margin=5)
    # Union 30…89 × 40…59 grown by 5 is 25…94 × 35…64; the origin moves to even (24, 34), one more
    # pixel of margin, because the ImageManip crops NV12 on even pixels.
    assert (roi.x, roi.y) == (24, 34)
    assert roi.x + roi.w >= 95 and roi.y + roi.h >= 65
    assert roi.w % 2 == 0 and roi.h % 2 == 0


def test_save_load_round_trip_and_version_checks(calibrated, tmp_path):
    _, result = calibrated
    p = tmp_path / "calib.json"
    result.calibration.save(p)
    assert LipCalibration.load(p) == result.calibration
    data = json.loads(p.read_text())
    data["version"] = 99
    p.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="version 99"):
        LipCalibration.load(p)
    data["version"] = 1
    data["colour"] = "red"
    p.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="colour"):
        LipCalibration.load(p)
    p.write_text("{ not json")
    with pytest.raises(FileFormatError, match="not a JSON"):
        LipCalibration.load(p)
    with pytest.raises(FileFormatError, match="not found"):
        LipCalibration.load(tmp_path / "missing.json")


def test_dataset_errors_name_the_file(sample_dir, tmp_path):
    frames = load_labelled(sample_dir / "frames", sample_dir / "masks")
    assert [f.name for f in frames] == [f"f{k}.png" for k in range(6)]

    import shutil

    d = tmp_path / "d"
    shutil.copytree(sample_dir, d)
    (d / "masks" / "f2.png").unlink()
    with pytest.raises(DatasetError, match="f2.png"):
        load_labelled(d / "frames", d / "masks")
    cv2.imwrite(str(d / "masks" / "f2.png"), np.zeros((240, 320), np.uint8))
    with pytest.raises(DatasetError, match="f2.png: mask has no lip pixels"):
        load_labelled(d / "frames", d / "masks")
    cv2.imwrite(str(d / "masks" / "f2.png"), np.full((10, 10), 255, np.uint8))
    with pytest.raises(DatasetError, match="f2.png: mask is 10x10"):
        load_labelled(d / "frames", d / "masks")
    shutil.copy(sample_dir / "masks" / "f2.png", d / "masks" / "f2.png")
    shutil.copy(sample_dir / "masks" / "f2.png", d / "masks" / "extra.png")
    with pytest.raises(DatasetError, match="extra.png"):
        load_labelled(d / "frames", d / "masks")
    (d / "masks" / "extra.png").unlink()
    (d / "frames" / "f3.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(DatasetError, match="f3.png: not a readable image"):
        load_labelled(d / "frames", d / "masks")


def test_calibrate_refuses_inconsistent_frames():
    img = np.zeros((20, 20, 3), np.uint8)
    m = np.zeros((20, 20), bool)
    with pytest.raises(DatasetError, match="no labelled frames"):
        calibrate_thresholds([])
    with pytest.raises(DatasetError, match="a: mask has no lip pixels"):
        calibrate_thresholds([LabelledFrame("a", img, m)])
    m2 = m.copy()
    m2[5, 5] = True
    with pytest.raises(DatasetError, match="b: image is 10x10"):
        calibrate_thresholds([LabelledFrame("a", img, m2), LabelledFrame("b", img[:10, :10], m2[:10, :10])])
