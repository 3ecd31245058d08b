"""Hardware-in-the-loop over the whole chain, without hardware:
simulated device (DepthAI graph in dai.Pipeline(False)) → lipcap run → pty serial at 115200
baud → lipcap display (another process, rendering headless).

Each scenario says what the user sees on the lab monitor."""
import json
import shutil

import cv2
import numpy as np
import pytest

from lipcap.cli import main
from lipcap.hil_sim.recording import bundled_recording, open_recording
from lipcap.host.calib import LipCalibration
from lipcap.host.extract import Extractor
from lipcap.host.frame_source import iter_frames
from lipcap.host.metrics import contour_error
from lipcap.live import count_state, opening_pairs, run_chain
from lipcap.puppet.gl import DisplayError, headless_context
from lipcap.puppet.measure import frame_opening_px



@pytest.fixture(scope="module")
def models(tmp_path_factory):
    try:
        headless_context().release()
    except DisplayError as exc:
        pytest.skip(f"no headless OpenGL: {exc}")
    d = tmp_path_factory.mktemp("models")
    assert open_recording(bundled_recording()).meta["frame_size"] == [320, 240]
    assert main(["demo", "--out", str(d), "--headless"]) == 0  # calib.json, lip_model.npz, mapping.json, …
    return d


def test_demo_calibrates_then_runs_the_live_chain(models):
    """lipcap demo, the README's main job: what it writes and the figures it reports."""
    summary = json.loads((models / "summary.json").read_text())
    c = summary["calibration"]
    assert c["lips_found"] == summary["frames"] == 120
    assert c["contour_error_px"]["median"] <= 0.5 and c["contour_error_px"]["p95"] <= 1.0
    assert abs(c["pearson_r_dog_jaw_vs_true_opening"]) >= 0.9  # the mapping, offline
    live = summary["live"]
    assert live["frames"] == 120 and live["lips_found"] == 120 and live["dropped"] == 0
    assert live["non_finite_on_wire"] == 0
    assert live["pearson_r_rendered_mouth_vs_true_opening"] >= 0.9
    assert 0 < live["capture_to_sent_ms"]["p50"] <= live["capture_to_pixels_ms"]["p50"]
    for name in ("side_by_side.mp4", "overlay.png", "coefficients.png", "lip_model.png",
                 "calib.json", "lip_model.npz", "mapping.json", "live/run.jsonl", "live/display.jsonl"):
        assert (models / name).stat().st_size > 0, name
    cap = cv2.VideoCapture(str(models / "side_by_side.mp4"))
    ok, frame = cap.read()
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert ok and frame.shape == (480, 1280, 3) and n == live["side_by_side_frames"] > 200


def chain(tmp_path, models, recording=None, run_args=(), during=None):
    """Run display + run over a virtual serial pair; returns (run, display stderr, log, frames, sent, output).

    The display runs until the run has ended (and 1 s more), however long the run takes to
    start on this machine; scenarios act on events (``during``), not on the clock."""
    out = run_chain(models, tmp_path, recording or bundled_recording(), run_args=run_args,
                    display_args=["--fps", "30", "--size", "320x240", "--out", str(tmp_path / "frames")],
                    during=during, timeout_s=300)
    return out.run_stderr, out.display_stderr, out.display_log, out.frames, out.run_lines, out


TRUE_OPENING = [t["opening"] for t in open_recording(bundled_recording()).truth()]


def states(log):
    """Runs of the display state, e.g. ['no signal', 'tracking', 'no signal']."""
    out = []
    for e in log:
        if not out or out[-1] != e["state"]:
            out.append(e["state"])
    return out


def gaps_recovered(seen, gap="no signal"):
    """How many times a run of ``gap`` sits between two runs of tracking."""
    return sum(1 for i in range(1, len(seen) - 1)
               if seen[i] == gap and "tracking" in seen[:i] and "tracking" in seen[i + 1:])


def test_puppet_mouth_follows_the_true_lip_opening(models, tmp_path):
    """The user sees the dog's mouth open and close with the speaker's lips."""
    run_err, display_err, log, frames, sent, out = chain(tmp_path, models)
    assert len(sent) == 120 and all(np.isfinite(s["character"]).all() for s in sent)
    rendered, true = opening_pairs(out, TRUE_OPENING)
    # ~8 s of tracking drawn at up to 30 fps: ~240 pairs on an idle machine, fewer on a loaded
    # one (the display draws what it can); 60 pairs pin r to ±0.05 at r = 0.95.
    assert rendered.size >= 60
    r = np.corrcoef(rendered, true)[0, 1]
    print(f"HIL: Pearson r(rendered mouth opening, true lip opening) = {r:.3f} over {rendered.size} frames")
    assert r >= 0.9, r
    # Nothing damaged or out of range reached the display.
    assert "ERROR" not in display_err and "dropped 0" in display_err and "clamped" not in display_err
    assert all(np.abs(s["coefficients"]).max() <= 4.0 for s in sent)


def test_serial_unplugged_and_replugged_mid_run(models, tmp_path):
    """The user sees "no signal" and the dog easing to rest while the cable is out, then the
    dog speaking again once it is back, without restarting anything."""
    def pull_cable(chain):
        log = chain.wait_display("10 tracked poses drawn", lambda log: count_state(log, "tracking") >= 10)
        chain.pair.unplug()
        cut = len(log)
        log = chain.wait_display("15 frames of 'no signal' with the cable out",
                                 lambda log: count_state(log, "no signal", cut) >= 15)
        chain.pair.replug()
        back = len(log)
        chain.wait_display("10 tracked poses after the replug",
                           lambda log: count_state(log, "tracking", back) >= 10)
        chain.stop("run")  # the recording loops: the scenario ends when it has been seen

    run_err, display_err, log, frames, sent, out = chain(tmp_path, models, run_args=["--loop"],
                                                         during=pull_cable)
    assert gaps_recovered(states(log)) >= 1, states(log)
    assert "link lost" in run_err and run_err.count("link connected") >= 2
    assert "link lost" in display_err


def test_device_stall_and_reconnect(models, tmp_path):
    """The camera stalls for 1.5 s and then drops off for 1 s: the user sees "no signal" and
    the dog at rest each time, then tracking resumes by itself."""
    run_err, display_err, log, frames, sent, out = chain(
        tmp_path, models, run_args=["--stall-at", "30", "--stall-s", "1.5",
                                    "--disconnect-at", "70", "--reconnect-after", "1.0"])
    assert gaps_recovered(states(log)) >= 2, states(log)
    assert len(sent) == 120 and all(s["found"] for s in sent)
    first = next(i for i, e in enumerate(log) if e["state"] == "tracking")  # before it: the run starting
    quiet = [frame_opening_px(p) for e, p in list(zip(log, frames))[first:] if e["state"] == "no signal"]
    assert quiet and np.median(quiet) < 8  # eased to the closed neutral pose


def test_projector_light_sweep(models, tmp_path):
    """Projector light crosses the face for 4 s: brightness swings ±45 % with a warm/cool colour
    swing, then the light is steady again. The thresholds follow the light (the calibration's
    fixed box alone loses the lips in the dim half, see test_lighting.py): the user sees the
    dog keep speaking through the sweep and after it, without recalibrating."""
    run_err, display_err, log, frames, sent, out = chain(
        tmp_path, models, run_args=["--light-sweep", "0.45", "--light-period", "4", "--light-cycles", "1"])
    found = np.array([s["found"] for s in sent])
    assert found.mean() >= 0.95, found.mean()
    assert found[60:].all()  # steady light again after the sweep
    gains = np.array([s["light_gains"] for s in sent])
    assert gains[:60, 1].max() / gains[:60, 1].min() > 2.0  # the correction did follow the sweep …
    # … and after it is what it is on the same frames with no sweep at all.
    ex = Extractor(LipCalibration.load(models / "calib.json"))
    steady = [ex(f.image, t=f.index / 15.0).light_gains for f in iter_frames(open_recording(bundled_recording()).frames_dir)]
    np.testing.assert_allclose(gains[70:], np.array(steady)[70:], atol=0.03)
    rendered, true = opening_pairs(out, TRUE_OPENING)
    assert np.corrcoef(rendered, true)[0, 1] >= 0.85


@pytest.mark.parametrize("colour", ["yellow", "green", "white"])
def test_coloured_light_band_moving_across_the_mouth(models, tmp_path, colour):
    """A band of projector light (a fifth of the frame wide, mixing up to 45 % towards its colour)
    sweeps sideways across the face every 4 s: it lights one corner of the mouth and not the
    other. The local correction fits the band's colour and weight on the skin around the lips and
    undoes the mix: the user sees the dog keep speaking, and the contours sent stay on the true lips."""
    run_err, display_err, log, frames, sent, out = chain(
        tmp_path, models, run_args=["--light-band", "0.45", "--light-band-colour", colour, "--contours", "--local-lighting"])
    assert len(sent) == 120
    found = np.array([s["found"] for s in sent])
    assert found.mean() >= 0.99, found.mean()
    truth = open_recording(bundled_recording()).truth()
    errors = [contour_error(np.array(s["contour"]), np.array(t["outline"])) for s, t in zip(sent, truth) if s["found"]]
    p95 = float(np.percentile(errors, 95))
    print(f"HIL light band {colour}: lips in {found.mean():.1%} of frames, contour error median "
          f"{np.median(errors):.2f} px, p95 {p95:.2f} px, max {max(errors):.2f} px")
    assert p95 <= 2.0, p95
    rendered, true = opening_pairs(out, TRUE_OPENING)
    assert np.corrcoef(rendered, true)[0, 1] >= 0.85


def test_a_stretch_without_lips_and_a_corrupt_tail(models, tmp_path):
    """Frames 40-64 show no lips (the speaker turned away) and the last 10 frame files are
    damaged: the user sees the dog hold, then rest while the lips are gone, then speak again;
    the run names the damaged files and finishes normally."""
    rec = tmp_path / "rec"
    shutil.copytree(bundled_recording(), rec)
    frames_dir = rec / "frames"
    files = sorted(frames_dir.glob("*.jpg"))
    skin = cv2.imread(str(files[0]))
    skin[:] = np.median(skin[:40, :40].reshape(-1, 3), axis=0)
    for f in files[40:65]:
        cv2.imwrite(str(f), skin)
    for f in files[-10:]:
        f.write_bytes(f.read_bytes()[:200])  # truncated JPEG
    run_err, display_err, log, out_frames, sent, _ = chain(tmp_path, models, recording=rec)
    assert [s["frame"] for s in sent] == list(range(110))
    assert not any(s["found"] for s in sent[40:65]) and all(s["found"] for s in sent[:40])
    assert [s["state"] for s in sent[40:65]][:3] == ["held", "held", "held"]
    assert sent[60]["state"] == "lost"
    assert all(f"{f.name}" in run_err for f in files[-10:])
    assert gaps_recovered(states(log), gap="no lips") >= 1, states(log)
    resting = [frame_opening_px(p) for e, p in zip(log, out_frames) if e["state"] == "no lips"]
    assert resting and min(resting) < 5  # the mouth closes while the lips are gone


def test_bench_e2e_reports_what_it_measured(models, tmp_path, capsys):
    """A short lipcap bench e2e: figures come from the processes that ran (no timing asserted)."""
    out = tmp_path / "e2e.json"
    assert main(["bench", "e2e", "--seconds", "6", "--warmup", "2", "--models", str(models),
                 "--json", str(out)]) == 0
    fig = json.loads(out.read_text())
    r = fig["run"]
    assert r["frames"] >= 100  # ~360 at 60 Hz on an idle machine; enough for percentiles on any
    # Frames processed and dropped are both counted, and together no more than the source made.
    assert r["dropped"] >= 0 and r["frames"] + r["dropped"] <= 60 * 6 + 60
    lat = fig["capture_to_pixels_ms"]
    assert 0 < lat["p50"] <= lat["p99"] <= lat["max"] and fig["poses_measured"] > 100
    for name in ("run_process", "display_process"):
        p = fig[name]
        assert p["camera_frames"] > 100 and p["cpu_ms_per_frame"] > 0 and p["rss_mb_start"] > 10
    printed = capsys.readouterr().out
    assert "capture → pixels" in printed and "ms/frame" in printed
    # 60 Hz at 115200 baud has an issue #16 target, said met or missed; the load is on record
    assert "issue #16 targets at 60 Hz / 115200 baud: p99 ≤ 8 ms " in printed
    assert fig["cpus"] >= 1 and set(fig["load_average"]) == {"start", "end"}
    assert fig["cpu_ms_per_frame_total"] == pytest.approx(
        fig["run_process"]["cpu_ms_per_frame"] + fig["display_process"]["cpu_ms_per_frame"], abs=2e-3)
    # Where the time went, per pose, from the cable's trace; the dog's pose went as a 23-byte
    # COEFFS16 without lip coefficients (was 39 bytes)
    bd = fig["breakdown"]
    assert bd["bytes_per_frame"] == 23 and bd["poses"] > 100 and "where it goes, per pose" in printed
    for q in bd["parts_ms"].values():
        assert q["p50"] <= q["p99"] <= q["max"]
    assert bd["parts_ms"]["cable (paced) + display's reader"]["p50"] >= 23 * 10e3 / 115200 - 0.05


def test_lip_coefficients_and_float32_frames_on_the_cable_when_asked(models, tmp_path):
    """lipcap run --link-lip --link-float32 sends what it sent before COEFFS16 (39-byte COEFFS with
    the 3 lip coefficients after the dog's 2): the cable carries them, the display animates from
    them as from COEFFS16."""
    from lipcap.link.codec import COEFFS, Decoder

    out = run_chain(models, tmp_path, bundled_recording(), run_args=["--link-lip", "--link-float32"],
                    display_args=["--fps", "20", "--size", "160x120"], trace_link=True, timeout_s=300)
    dec = Decoder()
    sent = [m for from_run, _, _, data in out.link_trace if from_run for m in dec.feed(data)]
    poses = [m for m in sent if m.type == COEFFS]
    assert len(poses) == 120 and dec.stats.by_type.get("COEFFS16", 0) == 0 and dec.stats.dropped == 0
    assert all(len(m.character) == 2 and len(m.lip) == 3 for m in poses)
    hello = next(m for m in sent if m.type_name == "HELLO")
    assert (hello.n_character, hello.n_lip) == (2, 3)
    for m, line in zip(poses, out.run_lines):  # the run's own figures, to float32
        assert m.lip == pytest.approx(line["coefficients"], abs=1e-5)
        assert m.character == pytest.approx(line["character"], abs=1e-5)
    assert count_state(out.display_log, "tracking") > 50


def test_closing_the_display_stops_a_looping_run_cleanly(models, tmp_path):
    """As in the windowed demo: the display goes first (SIGTERM once it has drawn pose 130 stands
    in for closing the window), then the run, looping the 120-frame recording, gets SIGTERM: it
    stops, writes every frame's line and its statistics, and exits 0."""
    def close_window(chain):
        chain.wait_display("pose 130 drawn (the recording looped)",
                           lambda log: any((e["seq"] or 0) >= 130 for e in log), timeout_s=120)
        chain.stop("display")

    out = run_chain(models, tmp_path, bundled_recording(), run_args=["--loop"],
                    display_args=["--fps", "20", "--size", "160x120"], during=close_window,
                    until="display", timeout_s=300)
    assert out.run_stats is not None and out.run_stats["frames"] == len(out.run_lines) > 130
    assert out.run_lines[-1]["frame"] == len(out.run_lines) - 1  # looped frames keep counting
    assert "lipcap run: done" in out.run_stderr


def test_bench_motion_measures_each_step_in_the_drawn_pixels(models, tmp_path, capsys):
    """lipcap bench motion: every step of the mouth is found in the pixels the display drew, with
    the time it took (figures reported, no timing asserted)."""
    out = tmp_path / "motion.json"
    assert main(["bench", "motion", "--steps", "2", "--hold", "0.8", "--json", str(out)]) == 0
    fig = json.loads(out.read_text())
    assert [s["direction"] for s in fig["steps"]] == ["opening", "closing"]
    for s in fig["steps"]:
        assert abs(s["to_px"] - s["from_px"]) > 10  # the dog's mouth did open and close
        assert s["ms_to_50"] is not None and 0 <= s["ms_to_50"] <= s["ms_to_90"]
    assert "camera frames" in capsys.readouterr().out
