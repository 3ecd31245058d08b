"""Calibration from lip outlines clicked in labelme (calibration/outlines.py)."""
import json

import cv2
import numpy as np
import pytest

from lipcap.calibration.outlines import load_outlined, read_labelme
from lipcap.cli import main
from lipcap.errors import DatasetError
from lipcap.hil_sim.recording import open_recording
from lipcap.host.calib import LipCalibration


def _labelme(path, shapes, size=(64, 48)):
    path.write_text(json.dumps({"version": "5.5.0", "flags": {}, "imagePath": path.stem + ".png",
                                "imageData": None, "imageWidth": size[0], "imageHeight": size[1],
                                "shapes": [{"label": label, "points": np.asarray(pts).tolist(), "group_id": None,
                                            "shape_type": kind, "flags": {}} for label, pts, kind in shapes]}))


def _square(x0, y0, x1, y1):
    """Eight clicks round a box, in labelme's coordinates (pixel corners at integers)."""
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    return [(x0, y0), (xm, y0), (x1, y0), (x1, ym), (x1, y1), (xm, y1), (x0, y1), (x0, ym)]


def test_labelme_pixel_corners_become_pixel_centres(tmp_path):
    """A polygon round pixels 10..19 (labelme: corners 10 and 20) holds exactly those 100 pixels."""
    (tmp_path / "frames").mkdir()
    (tmp_path / "out").mkdir()
    cv2.imwrite(str(tmp_path / "frames" / "a.png"), np.full((48, 64, 3), 128, np.uint8))
    _labelme(tmp_path / "out" / "a.json", [("lips", _square(10, 10, 20, 20), "polygon")])
    (f,) = load_outlined(tmp_path / "frames", tmp_path / "out")
    assert f.mask.sum() == 100 and f.mask[10:20, 10:20].all()
    # The outline handed on: left corner first (smallest x), the upper lip (smaller y) first.
    assert f.outline.shape == (200, 2)
    assert f.outline[:, 0].min() == pytest.approx(9.5) and f.outline[0, 0] == pytest.approx(9.5)
    assert f.outline[1:100, 1].mean() < f.outline[101:, 1].mean()


def test_the_mouth_opening_is_not_lip(tmp_path):
    (tmp_path / "f").mkdir()
    cv2.imwrite(str(tmp_path / "f" / "a.png"), np.zeros((48, 64, 3), np.uint8))
    _labelme(tmp_path / "f" / "a.json", [("outer", _square(10, 10, 40, 30), "polygon"),
                                         ("Mouth", _square(15, 15, 35, 25), "polygon")])
    (f,) = load_outlined(tmp_path / "f", tmp_path / "f")  # labelme's default: beside the images
    assert f.mask.sum() == 30 * 20 - 20 * 10 and not f.mask[15:25, 15:35].any()


@pytest.mark.parametrize("shapes, size, message", [
    ([("lip", _square(10, 10, 20, 20), "polygon")], (64, 48), "labelled 'lip'"),
    ([("lips", _square(10, 10, 20, 20), "rectangle")], (64, 48), "draw it as a polygon"),
    ([("lips", _square(10, 10, 20, 20)[:4], "polygon")], (64, 48), "at least 6"),
    ([("lips", _square(10, 10, 20, 20), "polygon")] * 2, (64, 48), "found 2 and 0"),
    ([("mouth", _square(10, 10, 20, 20), "polygon")], (64, 48), "found 0 and 1"),
    ([("lips", _square(10, 10, 90, 20), "polygon")], (64, 48), "reaches off the 64x48 image"),
    ([("lips", _square(10, 10, 20, 20), "polygon")], (640, 480), "drawn on a 640x480 image"),
    ([("lips", [[1, 2, 3]] * 8, "polygon")], (64, 48), "[x, y] number pairs"),
    ([("lips", [["10", "10"]] * 8, "polygon")], (64, 48), "[x, y] number pairs"),
    ([("lips", [[True, False]] * 8, "polygon")], (64, 48), "[x, y] number pairs"),
    ([("lips", [[10 ** 400, 10]] * 8, "polygon")], (64, 48), "finite [x, y] pairs"),
    ([("lips", [(10 + k, 20) for k in range(8)], "polygon")], (64, 48), "encloses no area"),
    ([("lips", [(10, 10), (14, 14), (20, 20), (20, 10), (16, 14), (10, 20)], "polygon")], (64, 48),
     "crosses itself"),
    ([("lips", _square(10, 10, 40, 30), "polygon"), ("mouth", [(15, 15), (20, 15)], "polygon")], (64, 48),
     "click at least 3 round the opening"),
])
def test_bad_outline_files_are_refused_by_name(tmp_path, shapes, size, message):
    _labelme(tmp_path / "a.json", shapes, size)
    with pytest.raises(DatasetError, match="a.json") as e:
        read_labelme(tmp_path / "a.json", (64, 48))
    assert message in str(e.value)


def test_odd_files_say_what_is_odd(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("[]")
    with pytest.raises(DatasetError, match="not a labelme file"):
        read_labelme(path, (64, 48))
    path.write_text(json.dumps({"shapes": [], "imageWidth": "64", "imageHeight": 48}))
    with pytest.raises(DatasetError, match="whole numbers, got '64' and 48"):
        read_labelme(path, (64, 48))
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(DatasetError, match="not a readable labelme JSON"):
        read_labelme(path, (64, 48))
    # Saved with a byte-order mark, or as UTF-16, with a non-ASCII label elsewhere in the file: read.
    _labelme(path, [("lips", _square(10, 10, 20, 20), "polygon")])
    data = json.loads(path.read_text())
    data["flags"] = {"Lèvres": True}
    for encoded in (b"\xef\xbb\xbf" + json.dumps(data, ensure_ascii=False).encode(),
                    json.dumps(data, ensure_ascii=False).encode("utf-16")):
        path.write_bytes(encoded)
        outer, inner = read_labelme(path, (64, 48))
        assert outer.shape == (8, 2) and inner is None


def test_a_mouth_outside_the_lips_is_refused(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((48, 64, 3), np.uint8))
    _labelme(tmp_path / "a.json", [("lips", _square(5, 5, 25, 20), "polygon"),
                                   ("mouth", _square(35, 25, 50, 40), "polygon")])
    with pytest.raises(DatasetError, match="a.json: the mouth opening lies outside the lip outline"):
        load_outlined(tmp_path, tmp_path)


def test_missing_orphan_and_damaged_files_are_named(tmp_path):
    frames, outs = tmp_path / "frames", tmp_path / "outs"
    frames.mkdir()
    outs.mkdir()
    cv2.imwrite(str(frames / "a.png"), np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(DatasetError, match="no outline .* for frame.*a.png"):
        load_outlined(frames, outs)
    (outs / "a.json").write_text("{not json")
    with pytest.raises(DatasetError, match="a.json: not a readable labelme"):
        load_outlined(frames, outs)
    _labelme(outs / "a.json", [("lips", _square(10, 10, 20, 20), "polygon")])
    _labelme(outs / "b.json", [("lips", _square(10, 10, 20, 20), "polygon")])
    with pytest.raises(DatasetError, match="without a frame.*b.json"):
        load_outlined(frames, outs)
    with pytest.raises(DatasetError, match="outlines folder not found"):
        load_outlined(frames, tmp_path / "nowhere")


@pytest.fixture(scope="module")
def outlined(tmp_path_factory):
    """A synthetic recording with its true outer outlines written as labelme files."""
    d = tmp_path_factory.mktemp("rec")
    assert main(["synth", "--out", str(d), "--frames", "8", "--seed", "5"]) == 0
    rec = open_recording(d)
    outs = d / "outlines"
    outs.mkdir()
    for p, t in zip(sorted((d / "frames").glob("*.png")), rec.truth()):
        _labelme(outs / f"{p.stem}.json", [("lips", t["outline"] + 0.5, "polygon")], tuple(rec.meta["frame_size"]))
    return d


def test_calibrate_thresholds_from_outlines(outlined, tmp_path, capsys):
    out = tmp_path / "calib.json"
    assert main(["calibrate", "thresholds", str(outlined / "frames"), "--outlines", str(outlined / "outlines"),
                 "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "calibrating on 8 outlined frames" in captured.err
    mean_iou = float(captured.out.split("\nmean")[1].split()[0])
    assert mean_iou > 0.85
    assert "edge profiles:" in captured.out
    calib = LipCalibration.load(out)
    # Eight outlines, one of them out at a time: the prior is tried on them and its verdict printed.
    verdict = "kept" if calib.shape_prior is not None else "left out"
    assert f"shape prior: {verdict}" in captured.out
    assert calib.roi.w > 0 and calib.roi.h > 0
