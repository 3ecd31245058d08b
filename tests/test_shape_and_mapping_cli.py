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
                 "--out", str(out), "--model", str(workdir / "lip.npz")]) == 0
    lines = [json.loads(s) for s in out.read_text().splitlines()]
    assert all(len(ln["coefficients"]) == 3 for ln in lines)
    assert all(np.isfinite(ln["coefficients"]).all() for ln in lines)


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
