"""The operator preview: the composed picture (contour placement, bars, state), the window under
Xvfb read back against it, the paced mp4 (and no half file after a crash), the no-screen error,
and the enrolment prompts."""
import json
import os
import re
import select
import shutil
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from lipcap.cli import main
from lipcap.errors import InputArrayError
from lipcap.hil_sim.recording import bundled_recording
from lipcap.preview import (BAR_RANGE_SD, CHAR_BAR, CONTOUR, HEADER_PX, LIP_BAR, PreviewLayout, PreviewView,
                            compose_preview)

REC = bundled_recording()


def _lipcap(*args, env=None):
    return subprocess.Popen([sys.executable, "-m", "lipcap.cli", *map(str, args)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """Calibration (from 6 of the bundled true masks), lip model and mapping for the bundled recording."""
    from lipcap.calibration.dataset import read_mask
    from lipcap.calibration.mapping import fit_mapping, key_frame_coefficients
    from lipcap.calibration.shape import fit_shape_model
    from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
    from lipcap.host.extract import Extractor
    from lipcap.host.frame_source import read_image
    from lipcap.puppet.character import Character, default_character_path

    d = tmp_path_factory.mktemp("models")
    frames = sorted((REC / "frames").glob("*.jpg"))
    calib = calibrate_thresholds([LabelledFrame(f.stem, read_image(f), read_mask(REC / "masks" / f"{f.stem}.png"))
                                  for f in frames[::20]], classifier="hsi-box").calibration  # fast to fit
    calib.save(d / "calib.json")
    ext = Extractor(calib)
    contours = [r.contour for r in (ext(read_image(f)) for f in frames[::3]) if r.found]
    model = fit_shape_model(np.stack(contours), calib, n_components=3)
    model.save(d / "lip_model.npz")
    dog = Character.load(default_character_path())
    keyed = [(k, f"{k}.jpg", read_image(REC / "keys" / f"{k}.jpg")) for k in dog.key_names]
    a_lip, s = key_frame_coefficients(ext, model, keyed, dog.key_names)
    fit_mapping(a_lip, s, dog.coefficients[:2], meta={"lip_model": model.identity(),
                                                      "character": dog.identity()}).save(d / "mapping.json")
    return d, calib


def _lips_picture():
    """A 120x80 skin-coloured ROI with a red ellipse (the lips) and its outline as a contour in
    input-frame pixels, the ROI at (100, 50)."""
    img = np.full((80, 120, 3), (120, 150, 200), np.uint8)
    cv2.ellipse(img, (60, 40), (30, 15), 0, 0, 360, (60, 40, 170), -1)
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    contour = np.stack([100 + 60 + 30 * np.cos(t), 50 + 40 + 15 * np.sin(t)], axis=1)
    return img, (100, 50), contour


def _near_colour(img, colour, tol=60):
    return np.linalg.norm(img.astype(float) - np.asarray(colour, float), axis=2) < tol


def test_the_contour_is_drawn_around_the_lips_it_was_found_on():
    img, origin, contour = _lips_picture()
    view = PreviewView(img, origin, contour, "tracking")
    out = compose_preview(view)
    assert out.shape == (480, 640, 3) and out.dtype == np.uint8
    lay = PreviewLayout.for_view(view)
    # Along the contour, mapped into the preview, the pixels have the contour's colour.
    on = _near_colour(out, CONTOUR)
    pts = np.round(lay.to_view(contour, origin)).astype(int)
    hit = [on[y - 1:y + 2, x - 1:x + 2].any() for x, y in pts[1:]]  # point 0 carries the corner mark
    assert np.mean(hit) > 0.97
    # Independently of to_view: the red lips as drawn in the preview (no contour) fill the contour.
    bare = compose_preview(PreviewView(img, origin, None, "tracking"))
    ys, xs = np.nonzero(_near_colour(bare, (60, 40, 170), 40)[HEADER_PX:])
    ys = ys + HEADER_PX
    cy, cx = np.nonzero(on & ~_near_colour(bare, CONTOUR))
    for a, b in ((xs.min(), cx.min()), (xs.max(), cx.max()), (ys.min(), cy.min()), (ys.max(), cy.max())):
        assert abs(a - b) <= 3, (a, b)  # the line is 2 px wide, anti-aliased
    # The same contour with the ROI offset forgotten lands elsewhere: the check can fail.
    wrong = _near_colour(compose_preview(PreviewView(img, (0, 0), contour, "tracking")), CONTOUR)
    assert np.mean([wrong[y - 1:y + 2, x - 1:x + 2].any() for x, y in pts[1:]]) < 0.3


def _bar_extent(out, row, colour):
    y = (row[0] + row[1]) // 2
    xs = np.nonzero(_near_colour(out[y:y + 1], colour, 30)[0])[0]
    return (xs.min(), xs.max()) if xs.size else None


def test_bars_scale_with_the_coefficients():
    img, origin, contour = _lips_picture()
    lip, char = [0.5, 1.0, -2.0, 5.0], [1.5, -0.75]
    view = PreviewView(img, origin, contour, "tracking", coefficients=np.array(lip), character=np.array(char))
    out = compose_preview(view)
    lay = PreviewLayout.for_view(view)
    cx, half = lay.bar_track
    rows = lay.bar_rows()
    assert len(rows) == 6
    for v, row, colour in zip(lip + char, rows, [LIP_BAR] * 4 + [CHAR_BAR] * 2):
        lo, hi = _bar_extent(out, row, colour)
        expected = min(abs(v), BAR_RANGE_SD) / BAR_RANGE_SD * half
        length = (hi - cx) if v > 0 else (cx - lo)
        assert abs(length - expected) <= 2, (v, length, expected)
        assert (lo >= cx - 1) if v > 0 else (hi <= cx + 1)  # drawn on the side of its sign
    # Doubling a coefficient doubles its bar.
    twice = compose_preview(PreviewView(img, origin, contour, "tracking", coefficients=np.array(lip) * 2,
                                        character=np.array(char)))
    hi1 = _bar_extent(out, rows[0], LIP_BAR)[1]
    hi2 = _bar_extent(twice, rows[0], LIP_BAR)[1]
    assert abs((hi2 - cx) - 2 * (hi1 - cx)) <= 2


def test_state_light_and_prompt_change_their_own_regions():
    img, origin, contour = _lips_picture()
    base = dict(image=img, origin=origin, contour=contour, light_gains=(1.0, 1.0, 1.0), coefficients=[0.3])
    shots = {s: compose_preview(PreviewView(state=s, **base)).astype(int) for s in ("tracking", "held", "lost")}
    badge = np.s_[:HEADER_PX, :130]
    for a, b in (("tracking", "held"), ("held", "lost"), ("tracking", "lost")):
        assert np.abs(shots[a][badge] - shots[b][badge]).mean() > 20, (a, b)
        rest = np.abs(shots[a] - shots[b])
        rest[badge] = 0
        assert rest.max() == 0  # the state changes the badge only
    limited = compose_preview(PreviewView(state="tracking", light_limited=True, **base)).astype(int)
    diff = np.abs(limited - shots["tracking"]).max(axis=2)
    ys, xs = np.nonzero(diff)
    assert ys.size > 200 and ys.min() > 480 - 150 and xs.min() > 640 - 200  # in the light panel only
    prompted = compose_preview(PreviewView(state="open", prompt="open wide", countdown_s=2.1, **base)).astype(int)
    ys, _ = np.nonzero(np.abs(prompted - shots["tracking"]).max(axis=2)[HEADER_PX:])
    assert ys.size > 500 and ys.max() < 40  # the prompt band over the top of the image


def test_bad_views_are_refused():
    img = _lips_picture()[0]
    with pytest.raises(InputArrayError, match="uint8"):
        compose_preview(PreviewView(img.astype(float)))
    with pytest.raises(InputArrayError, match=r"\(N, 2\)"):
        compose_preview(PreviewView(img, contour=np.zeros((5, 3))))
    with pytest.raises(InputArrayError, match="too small"):
        compose_preview(PreviewView(img), size=(200, 100))
    nan = compose_preview(PreviewView(img, coefficients=[np.nan, 1.0]))  # drawn as "?", not a crash
    assert nan.shape == (480, 640, 3)


def _run_args(models, *extra):
    d, _ = models
    return ["run", "--source", f"sim:{REC}", "--calib", d / "calib.json", "--model", d / "lip_model.npz",
            "--mapping", d / "mapping.json", *extra]


def test_preview_without_a_screen_says_to_use_preview_out(models, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main([str(a) for a in _run_args(models, "--preview", "--seconds", "5")]) == 2
    err = capsys.readouterr().err
    assert "--preview needs a screen" in err and "--preview-out FILE.mp4" in err
    assert "lipcap run: sim:" not in err and len(err.strip().splitlines()) == 1  # refused before the run starts


@pytest.mark.parametrize("extra,message", [
    (["--preview", "--preview-out", "{tmp}/p.mp4"], "choose one"),
    (["--preview-out", "{tmp}/p.avi"], "as an .mp4 video"),
    (["--preview-out", "{tmp}/p.mp4", "--preview-screenshot", "{tmp}/s.png"], "give --preview too"),
])
def test_preview_options_that_cannot_work_are_refused(models, tmp_path, capsys, extra, message):
    assert main([str(a) for a in _run_args(models, "--seconds", "5")] +
                [e.format(tmp=tmp_path) for e in extra]) == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def _frames(path):
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    return frames


def test_preview_out_writes_a_paced_video_and_no_half_file(models, tmp_path):
    video, stats = tmp_path / "preview.mp4", tmp_path / "stats.json"
    p = _lipcap(*_run_args(models, "--seconds", "2", "--preview-out", video, "--stats", stats))
    _, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    frames = _frames(video)
    n = json.loads(stats.read_text())["frames"]
    # One video frame per tick of the source's 15 fps from the first frame on: as many as processed.
    assert n >= 20 and abs(len(frames) - n) <= 3, (len(frames), n)
    assert frames[0].shape == (480, 640, 3)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["preview.mp4", "stats.json"]
    # A run killed mid-way leaves the earlier video as it was and no half file under its name.
    before = video.read_bytes()
    p = _lipcap(*_run_args(models, "--seconds", "30", "--preview-out", video))
    tick, deadline = threading.Event(), time.monotonic() + 30
    while time.monotonic() < deadline and not [t for t in tmp_path.glob(".preview.writing-*.mp4") if t.stat().st_size]:
        tick.wait(0.05)
    p.kill()
    p.communicate(timeout=30)
    assert video.read_bytes() == before
    for t in tmp_path.glob(".preview.writing-*"):  # what a killed writer leaves is only ever the temp name
        t.unlink()


@pytest.fixture()
def xvfb():
    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb)")
    ready_r, ready_w = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(ready_w), "-screen", "0", "800x600x24", "-nolisten", "tcp"],
                            pass_fds=(ready_w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(ready_w)
    try:
        assert select.select([ready_r], [], [], 30)[0], "Xvfb did not start in 30 s"
        yield ":" + os.read(ready_r, 64).decode().strip()
    finally:
        os.close(ready_r)
        proc.terminate()
        proc.wait(10)


def test_preview_window_under_xvfb_shows_the_composed_view(models, xvfb, tmp_path):
    _, calib = models
    shot, rows = tmp_path / "window.png", tmp_path / "run.jsonl"
    p = _lipcap(*_run_args(models, "--seconds", "2.5", "--preview", "--preview-screenshot", shot, "--out", rows,
                           "--contours"), env={**os.environ, "DISPLAY": xvfb})
    _, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    m = re.search(r"preview screenshot of frame (\d+) \(fps ([0-9.e+-]+|None)\)", err)
    assert m, err
    seq, fps = int(m.group(1)), None if m.group(2) == "None" else float(m.group(2))
    line = next(json.loads(s) for s in rows.read_text().splitlines() if json.loads(s)["frame"] == seq)
    r = calib.roi
    frame = cv2.imread(str(REC / "frames" / f"{seq:06d}.jpg"))[r.y:r.y + r.h, r.x:r.x + r.w]
    expected = compose_preview(PreviewView(
        np.ascontiguousarray(frame), (r.x, r.y), np.array(line["contour"]) if "contour" in line else None,
        line["state"], tuple(line["light_gains"]) if "light_gains" in line else None, False,
        np.array(line.get("coefficients")) if "coefficients" in line else None,
        np.array(line.get("character")) if "character" in line else None, fps, seq,
        at_roi_edge=line.get("at_roi_edge", False)))
    got = cv2.imread(str(shot))
    assert got.shape == expected.shape
    diff = np.abs(got.astype(int) - expected.astype(int)).max(axis=2)
    # The run's values are rounded in run.jsonl (contour 0.01 px, coefficients 1e-5): anti-aliased
    # edges may move a shade, nothing else.
    assert diff.mean() < 1.0 and np.mean(diff > 40) < 0.002, (diff.mean(), np.mean(diff > 40))
    assert "lips in" in err and "preview:" in err


def test_enrolment_prompts_and_the_provisional_contour_in_the_preview(tmp_path, capsys):
    """The live session's recording loop hands each frame to the preview with its step's prompt and
    countdown; after the rest step the preview calibrates on its frames and draws the contour."""
    from lipcap.calibration.enroll_cli import ProvisionalContour, _open_live, record_session
    from lipcap.calibration.schedule import Schedule, Step
    from lipcap.hil_sim.synth_cli import write_synthetic
    from lipcap.preview_live import LivePreview, PreviewVideo

    schedule = Schedule((Step("rest", 1.2, "relax"), Step("open", 3.0, "open wide", key="open")))
    session = tmp_path / "session"
    write_synthetic(session, 0, seed=5, lips="natural", size=(320, 240), fps=15.0, fmt="jpg", subject=1,
                    schedule=schedule)
    source, fps = _open_live(f"sim:{session}", (640, 480), 30.0)
    provisional, drawn, last = ProvisionalContour("rest"), threading.Event(), []

    def prepare(view):
        last[:] = [view]
        view = provisional(view)
        if view.contour is not None:
            drawn.set()
        return view

    video, prompts = tmp_path / "enrol.mp4", []
    preview = LivePreview(PreviewVideo(str(video), fps), prepare=prepare).start()
    (tmp_path / "rec").mkdir()
    try:
        record_session(source, schedule, tmp_path / "rec", fps, prompt=prompts.append, preview=preview)
        recorded = preview.shown
        # The calibration runs on the wall clock beside the recording (~1.4 s idle here, over 6 s on a
        # loaded 2-core machine), so it may end after the session: then the next view gets the contour.
        assert provisional.ready.wait(120), "the provisional calibration did not end within 120 s"
        if not drawn.is_set():
            preview.offer(last[0])
            assert drawn.wait(30), "the preview drew no contour after its calibration"
    finally:
        preview.stop(ok=True)
    assert prompts == ["[rest] relax — 1.2 s", "[open] open wide — 3 s"]
    assert abs(recorded - fps * schedule.seconds) <= 4, recorded
    frames = _frames(video)
    band = np.array([f[HEADER_PX + 5:HEADER_PX + 35, 320:].mean() for f in frames])  # the prompt band, darkened
    below = np.array([f[HEADER_PX + 60:HEADER_PX + 90, 320:].mean() for f in frames])
    assert np.mean(band < 0.6 * below) > 0.9
    # The countdown runs: the prompt band's text changes within a step.
    assert np.abs(frames[20][HEADER_PX:HEADER_PX + 40].astype(int) - frames[40][HEADER_PX:HEADER_PX + 40]).max() > 100
    # No contour during the rest step; once its frames have calibrated, the live contour is drawn.
    contour_px = [int(_near_colour(f[HEADER_PX + 40:-150], CONTOUR, 60).sum()) for f in frames]
    assert max(contour_px[:15]) < 30 and contour_px[-1] > 200, contour_px
    assert "no provisional contour" not in capsys.readouterr().err


def test_enrolment_preview_is_for_live_sessions(tmp_path, capsys):
    assert main(["enroll", "--source", f"sim:{REC}", "--out", str(tmp_path / "p"), "--preview-out",
                 str(tmp_path / "e.mp4")]) == 2
    assert "live session" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
