"""calibrate shape → extract --model → calibrate mapping, through the command line."""
import json

import cv2
import numpy as np
import pytest

from lipcap.cli import main
from lipcap.hil_sim.synth import Look, NATURAL_LIPS, SKIN, key_shape_poses, latent_mode_poses, render, sequence_looks
from lipcap.host.mapping import Mapping
from lipcap.host.shape_model import LipShapeModel
from lipcap.puppet.character import Character, default_character_path

# Largest residual (standard deviations of the character's components) allowed
# for a mapped key frame: E_map is 2 x 2 fitted to 4 key shapes, so it is a
# least-squares compromise, not an exact fit.
KEY_RESIDUAL_TOLERANCE = 0.8


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("shape")
    for sub in ("frames", "masks", "keys"):
        (d / sub).mkdir()
    poses, _ = latent_mode_poses(60, seed=21)
    for k, (p, lk) in enumerate(zip(poses, sequence_looks(60, seed=21))):
        f = render(p, lk, seed=k)
        cv2.imwrite(str(d / "frames" / f"{k:04d}.png"), f.image)
        if k < 15:
            cv2.imwrite(str(d / "masks" / f"{k:04d}.png"), f.lip_mask.astype(np.uint8) * 255)
    for name, p in key_shape_poses().items():
        cv2.imwrite(str(d / "keys" / f"{name}.png"), render(p, Look(NATURAL_LIPS, SKIN), seed=99).image)
    # Calibrate thresholds on the masked frames only.
    calib_frames = d / "calib_frames"
    calib_frames.mkdir()
    for k in range(15):
        (calib_frames / f"{k:04d}.png").write_bytes((d / "frames" / f"{k:04d}.png").read_bytes())
    assert main(["calibrate", "thresholds", str(calib_frames), "--masks", str(d / "masks"),
                 "--out", str(d / "calib.json")]) == 0
    return d


def test_shape_model_command_and_report(workdir, capsys):
    assert main(["calibrate", "shape", str(workdir / "frames"), "--calib", str(workdir / "calib.json"),
                 "--out", str(workdir / "lip.npz"), "--components", "3"]) == 0
    out = capsys.readouterr().out
    assert "explained" in out and len([ln for ln in out.splitlines() if ln.strip()[:1].isdigit()]) == 3
    model = LipShapeModel.load(workdir / "lip.npz")
    assert model.n_components == 3 and model.meta["n_frames"] == 60
    report = cv2.imread(str(workdir / "lip.png"))
    assert report is not None and report.shape[1] > 600


def test_extract_adds_coefficients(workdir):
    out = workdir / "o.jsonl"
    assert main(["extract", str(workdir / "keys"), "--calib", str(workdir / "calib.json"),
                 "--out", str(out), "--model", str(workdir / "lip.npz"), "--independent"]) == 0
    lines = [json.loads(s) for s in out.read_text().splitlines()]
    assert all(len(ln["coefficients"]) == 3 for ln in lines)
    assert all(np.isfinite(ln["coefficients"]).all() for ln in lines)
    model = LipShapeModel.load(workdir / "lip.npz")
    for ln in lines:  # independent stills: each one's own projection, nothing carried over
        assert "state" not in ln
        np.testing.assert_allclose(ln["coefficients"], model.project(np.array(ln["contour"])), atol=2e-3)


def test_extract_tracks_a_sequence_by_default(workdir, tmp_path):
    """Over a sequence, extract filters the coefficients and holds the pose through a short gap,
    as the live run does; --independent does neither."""
    seq = tmp_path / "seq"
    seq.mkdir()
    for k, f in enumerate(sorted((workdir / "frames").glob("*.png"))):
        img = cv2.imread(str(f))
        if 30 <= k < 33:  # three frames without lips (a hand in front of the mouth)
            img[:] = img[5, 5]
        cv2.imwrite(str(seq / f.name), img)
    runs = {}
    for mode in ("tracked", "independent"):
        out = tmp_path / f"{mode}.jsonl"
        args = ["extract", str(seq), "--calib", str(workdir / "calib.json"), "--out", str(out),
                "--model", str(workdir / "lip.npz"), "--fps", "15"]
        assert main(args + (["--independent"] if mode == "independent" else [])) == 0
        runs[mode] = [json.loads(s) for s in out.read_text().splitlines()]
    tracked, independent = runs["tracked"], runs["independent"]
    gap = tracked[30:33]
    assert [ln["found"] for ln in gap] == [False] * 3 and [ln["state"] for ln in gap] == ["held"] * 3
    assert all(ln["coefficients"] == tracked[29]["coefficients"] for ln in gap)
    assert all("coefficients" not in ln for ln in independent[30:33])
    assert tracked[40]["state"] == "tracking" and tracked[40]["timestamp"] == round(40 / 15, 6)
    rough = {m: np.abs(np.diff([ln["coefficients"] for ln in r if ln["found"]], axis=0)).mean()
             for m, r in runs.items()}
    assert rough["tracked"] < rough["independent"], rough


def test_mapping_command_key_frames_land_on_the_character(workdir, capsys):
    keys = ",".join(f"{k}={workdir / 'keys' / (k + '.png')}" for k in ("open", "closed", "clenched", "e"))
    assert main(["calibrate", "mapping", "--lip-model", str(workdir / "lip.npz"), "--keys", keys,
                 "--out", str(workdir / "map.json")]) == 0
    printed = capsys.readouterr().out
    assert "residual" in printed
    m = Mapping.load(workdir / "map.json")
    dog = Character.load(default_character_path())
    assert m.meta["character"] == dog.identity()
    assert max(m.meta["residual"]) <= KEY_RESIDUAL_TOLERANCE, m.meta["residual"]
    # The jaw reads right: the mapped "open" frame has the character's open-jaw coefficient sign,
    # and lies furthest of the four in the open-jaw direction.
    model = LipShapeModel.load(workdir / "lip.npz")
    from lipcap.host.extract import Extractor
    from lipcap.host.calib import LipCalibration

    ex = Extractor(LipCalibration.load(workdir / "calib.json"))
    mapped = {k: m.apply(model.project(ex(cv2.imread(str(workdir / "keys" / f"{k}.png"))).contour))
              for k in ("open", "closed", "clenched", "e")}
    a_open = dog.key_coefficients("open")[0]
    assert np.sign(mapped["open"][0]) == np.sign(a_open)
    direction = np.sign(a_open)
    assert direction * mapped["open"][0] == max(direction * v[0] for v in mapped.values())


def test_mapping_errors(workdir):
    assert main(["calibrate", "mapping", "--lip-model", str(workdir / "lip.npz"), "--keys",
                 f"open={workdir / 'keys' / 'open.png'}", "--out", str(workdir / "m.json")]) == 2
    assert main(["calibrate", "mapping", "--lip-model", str(workdir / "lip.npz"), "--keys",
                 "open", "--out", str(workdir / "m.json")]) == 2
