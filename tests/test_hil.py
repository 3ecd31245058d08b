"""Hardware-in-the-loop over the whole chain, without hardware:
simulated device (DepthAI graph in dai.Pipeline(False)) → lipcap run → pty serial at 115200
baud → lipcap display (another process, rendering headless). The puppet's mouth opening,
measured in rendered pixels, must follow the recording's true lip opening."""
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from lipcap.cli import main
from lipcap.hil_sim.recording import bundled_recording, open_recording
from lipcap.link.virtual_pair import VirtualSerialPair
from lipcap.puppet.gl import DisplayError, headless_context
from lipcap.puppet.measure import mouth_opening_px


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    try:
        headless_context().release()
    except DisplayError as exc:
        pytest.skip(f"no headless OpenGL: {exc}")
    d = tmp_path_factory.mktemp("models")
    assert main(["demo", "--out", str(d)]) == 0  # calib.json, lip_model.npz, mapping.json
    return d


def test_puppet_mouth_follows_the_true_lip_opening(models, tmp_path):
    truth = [t["opening"] for t in open_recording(bundled_recording()).truth()]
    with VirtualSerialPair(115200) as pair:
        display = subprocess.Popen(
            [sys.executable, "-m", "lipcap.cli", "display", "--headless", "--link", pair.b_path,
             "--seconds", "11", "--fps", "30", "--size", "320x240", "--out", str(tmp_path / "frames"),
             "--log", str(tmp_path / "display.jsonl")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        run = subprocess.run(
            [sys.executable, "-m", "lipcap.cli", "run", "--source", f"sim:{bundled_recording()}",
             "--calib", str(models / "calib.json"), "--model", str(models / "lip_model.npz"),
             "--mapping", str(models / "mapping.json"), "--link", pair.a_path,
             "--out", str(tmp_path / "run.jsonl")],
            capture_output=True, text=True, timeout=120)
        _, display_err = display.communicate(timeout=60)
    assert run.returncode == 0, run.stderr
    assert display.returncode == 0, display_err
    sent = [json.loads(s) for s in (tmp_path / "run.jsonl").read_text().splitlines()]
    assert len(sent) == 120 and all(np.isfinite(s["character"]).all() for s in sent)
    log = [json.loads(s) for s in (tmp_path / "display.jsonl").read_text().splitlines()]
    frames = sorted((tmp_path / "frames").glob("*.png"))
    pairs = []
    for entry, path in zip(log, frames):
        # lipcap run numbers COEFFS by processed frame: with no drops, seq k is recording frame k.
        if entry["state"] == "tracking" and entry["seq"] is not None and entry["seq"] < len(truth):
            img = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)[:-24]  # without the status bar
            pairs.append((mouth_opening_px(img), truth[entry["seq"]]))
    assert len(pairs) > 150  # ~8 s of tracking at 30 fps
    rendered, true = np.array(pairs).T
    r = np.corrcoef(rendered, true)[0, 1]
    print(f"HIL: Pearson r(rendered mouth opening, true lip opening) = {r:.3f} over {len(pairs)} frames")
    assert r >= 0.9, r
    assert "ERROR" not in display_err and "dropped 0" in display_err
