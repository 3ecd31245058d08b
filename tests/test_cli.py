"""The lipcap command, run as a user would (in-process for speed, and once as a subprocess)."""
import argparse
import json
import re
import subprocess
import sys

import cv2
import numpy as np
import pytest

from lipcap.cli import build_parser, main
from lipcap.hil_sim.recording import bundled_recording, open_recording

COMMANDS = [[], ["demo"], ["extract"], ["batch"], ["bench", "batch"], ["calibrate"], ["calibrate", "thresholds"], ["synth"],
            ["bench"], ["bench", "extract"], ["bench", "accuracy"], ["footage"], ["footage", "fetch"], ["footage", "evaluate"],
            ["bench", "link"], ["bench", "tracker"], ["bench", "motion"], ["bench", "lighting"], ["bench", "shapefit"], ["link"], ["link", "selftest"], ["link", "encode"], ["link", "decode"],
            ["calibrate", "shape"], ["calibrate", "mapping"], ["bench", "display"], ["display"], ["render"],
            ["character"], ["character", "show"], ["character", "import"], ["character", "fetch"], ["pipeline"], ["pipeline", "show"], ["replay"],
            ["bench", "sim"], ["bench", "e2e"], ["bench", "automasks"], ["bench", "enroll"], ["record"], ["run"],
            ["enroll"], ["profile"], ["profile", "show"]]


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c) or "lipcap")
def test_help_on_every_command(cmd, capsys):
    assert main(cmd + ["--help"]) == 0
    assert "usage: lipcap" in capsys.readouterr().out


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "lipcap.cli", "--version"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("lipcap ")


def _command_paths(parser, prefix=()):
    yield list(prefix)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _command_paths(sub, prefix + (name,))


def test_every_subparser_is_listed():
    """COMMANDS (whose --help is checked above) holds every command the parser has."""
    assert sorted(_command_paths(build_parser())) == sorted(COMMANDS)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    assert main(["synth", "--out", str(d), "--frames", "14", "--seed", "4"]) == 0
    return d


def test_synth_writes_a_recording(recording):
    rec = open_recording(recording)
    assert rec.fps == 15.0 and rec.meta["frame_size"] == [320, 240]
    truth = rec.truth()
    assert len(truth) == 14 and truth[0]["outline"].shape[1] == 2
    assert len(list((recording / "masks").glob("*.png"))) == 14


def test_calibrate_then_extract(recording, tmp_path, capsys):
    calib = tmp_path / "calib.json"
    report = tmp_path / "report.png"
    assert main(["calibrate", "thresholds", str(recording / "frames"), "--masks",
                 str(recording / "masks"), "--out", str(calib), "--report", str(report)]) == 0
    printed = capsys.readouterr().out
    assert "mean" in printed and "000013.png" in printed
    mean_iou = float(printed.split("mean")[1].split()[0])
    assert mean_iou > 0.85
    assert cv2.imread(str(report)) is not None

    # A damaged frame in the input is reported in its line and the run goes on.
    frames = tmp_path / "frames"
    frames.mkdir()
    for p in sorted((recording / "frames").glob("*.png"))[:5]:
        (frames / p.name).write_bytes(p.read_bytes())
    (frames / "000002.png").write_bytes(b"garbage")
    cv2.imwrite(str(frames / "000009.png"), np.full((240, 320, 3), (120, 150, 205), np.uint8))
    out = tmp_path / "out.jsonl"
    assert main(["extract", str(frames), "--calib", str(calib), "--out", str(out), "--points", "100"]) == 0
    lines = [json.loads(s) for s in out.read_text().splitlines()]
    assert [ln["frame"] for ln in lines] == list(range(6))
    assert lines[2]["found"] is False and "000002.png" in lines[2]["error"]
    assert lines[5]["file"] == "000009.png" and lines[5]["found"] is False and "contour" not in lines[5]
    good = [ln for ln in lines if ln["found"]]
    assert len(good) == 4 and all(len(ln["contour"]) == 100 for ln in good)
    assert "000002.png" in capsys.readouterr().err
    # --tracker settings are checked even where they would not be used, and refused there.
    before = out.read_bytes()
    assert main(["extract", str(frames), "--calib", str(calib), "--out", str(out), "--tracker", "beta=1"]) == 2
    assert "needs --model" in capsys.readouterr().err
    assert main(["extract", str(frames), "--calib", str(calib), "--out", str(out), "--tracker", "betta=1"]) == 2
    assert "unknown key" in capsys.readouterr().err and out.read_bytes() == before


def test_errors_are_one_clear_line(tmp_path, capsys):
    assert main(["extract", str(tmp_path), "--calib", str(tmp_path / "none.json"),
                 "--out", str(tmp_path / "o.jsonl")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lipcap: error:") and "calibration file not found" in err


def test_link_encode_decode_round_trip(tmp_path, capsys):
    src = tmp_path / "in.jsonl"
    src.write_text("\n".join(json.dumps(d) for d in [
        {"frame": 0, "found": True, "coefficients": [0.5, 1.5, -2.0], "character": [0.25, -0.75]},
        {"frame": 1, "found": False},
        {"frame": 2, "found": True, "coefficients": [1.0, 2.0]},
    ]) + "\n")
    assert main(["link", "encode", str(src), "--out", str(tmp_path / "w.bin")]) == 0
    data = (tmp_path / "w.bin").read_bytes()
    # A corrupted byte in the middle frame: it is dropped and counted, the others decode.
    bad = bytearray(data)
    bad[len(data) // 2] ^= 0x10
    (tmp_path / "bad.bin").write_bytes(bytes(bad))
    assert main(["link", "decode", str(tmp_path / "w.bin"), "--out", str(tmp_path / "o.jsonl")]) == 0
    out = [json.loads(s) for s in (tmp_path / "o.jsonl").read_text().splitlines()]
    assert [o["type"] for o in out] == ["COEFFS", "STATUS", "COEFFS"]
    assert [o["seq"] for o in out] == [0, 1, 2]
    assert out[0]["character"] == [0.25, -0.75] and out[0]["coefficients"] == [0.5, 1.5, -2.0]
    assert out[1]["status"] == "no lips" and out[2]["character"] == [1.0, 2.0]
    assert [o["found"] for o in out] == [True, False, True] and out[0]["timestamp_us"] == 0
    # Named as run --out names them: a decoded capture encodes back to the same bytes, and renders.
    assert main(["link", "encode", str(tmp_path / "o.jsonl"), "--out", str(tmp_path / "again.bin")]) == 0
    assert (tmp_path / "again.bin").read_bytes() == data
    assert main(["render", str(tmp_path / "o.jsonl"), "--out", str(tmp_path / "cap"), "--size", "80x60"]) == 0
    capsys.readouterr()
    (tmp_path / "cut.bin").write_bytes(data[:-5])  # a capture that stops mid-frame
    assert main(["link", "decode", str(tmp_path / "cut.bin"), "--out", str(tmp_path / "c.jsonl")]) == 0
    last_frame = len(data) - (data[:-1].rindex(b"\x00") + 1)  # its 0x00 delimiter included
    assert f"the last {last_frame - 5} bytes are an unfinished frame" in capsys.readouterr().err
    capsys.readouterr()
    assert main(["link", "decode", str(tmp_path / "bad.bin"), "--out", str(tmp_path / "b.jsonl")]) == 0
    err = capsys.readouterr().err
    assert "decoded: 2 messages" in err and "0 CRC, 0 COBS, 0 length" not in err
    assert len((tmp_path / "b.jsonl").read_text().splitlines()) == 2


def test_link_selftest_command(capsys):
    assert main(["link", "selftest", "--rate", "60", "--seconds", "1"]) == 0
    out = capsys.readouterr().out
    assert "lost 0" in out and "23 bytes on the wire" in out  # COEFFS16, 2 character values, as lipcap run
    sent = re.search(r"sent (\d+), written (\d+), replaced before writing (\d+), received (\d+)", out)
    n, written, replaced, received = map(int, sent.groups())
    # Every pose written arrived; one replaced by a newer one only if the sending thread was late.
    assert n == 60 and received == written and written + replaced == 60 and replaced <= 3


def test_pipeline_show_and_replay(tmp_path, capsys):
    assert main(["pipeline", "show"]) == 0
    out = capsys.readouterr().out
    assert "ImageManip" in out and "crop x=160 y=80 320x240" in out and "BGR888i" in out
    assert main(["replay", str(bundled_recording()), "--out", str(tmp_path), "--drop-every", "4"]) == 0
    lines = [json.loads(s) for s in (tmp_path / "frames.jsonl").read_text().splitlines()]
    assert len(lines) == 90 and all(ln["seq"] % 4 != 3 for ln in lines)
    first = cv2.imread(str(tmp_path / lines[0]["file"]))
    original = cv2.imread(str(bundled_recording() / "frames" / "000000.jpg"))
    np.testing.assert_array_equal(first, original)


def test_record_from_the_simulated_device(tmp_path):
    assert main(["record", "--source", f"sim:{bundled_recording()}", "--out", str(tmp_path)]) == 0
    rec = open_recording(tmp_path)
    assert rec.meta["frame_size"] == [320, 240] and rec.meta["source"].startswith("sim:")
    assert len(list((tmp_path / "frames").glob("*.png"))) == 120
    assert main(["record", "--source", "usb:0", "--out", str(tmp_path / "x")]) == 2


def test_run_command_offline(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d")]) == 0
    d = tmp_path / "d"
    assert main(["run", "--source", f"sim:{bundled_recording()}", "--calib", str(d / "calib.json"),
                 "--model", str(d / "lip_model.npz"), "--mapping", str(d / "mapping.json"), "--fast",
                 "--out", str(tmp_path / "run.jsonl")]) == 0
    lines = [json.loads(s) for s in (tmp_path / "run.jsonl").read_text().splitlines()]
    assert [ln["frame"] for ln in lines] == list(range(120))
    assert all(ln["found"] and len(ln["character"]) == 2 and len(ln["coefficients"]) == 3 for ln in lines)
    err = capsys.readouterr().err
    assert "done: 120 frames" in err and "lips in 120" in err
    assert main(["run", "--source", "usb", "--calib", str(d / "calib.json"), "--model",
                 str(d / "lip_model.npz")]) == 2
    capsys.readouterr()
    # A mapping fitted to another lip model of the same size is refused, not used without a word.
    mapping = json.loads((d / "mapping.json").read_text())
    mapping["lip_model"] = "0123456789abcdef"
    (tmp_path / "other.json").write_text(json.dumps(mapping))
    assert main(["run", "--source", f"sim:{bundled_recording()}", "--calib", str(d / "calib.json"),
                 "--model", str(d / "lip_model.npz"), "--mapping", str(tmp_path / "other.json"), "--fast"]) == 2
    assert "fitted to another lip model" in capsys.readouterr().err


def test_tracker_help_names_every_setting():
    import dataclasses

    from lipcap.cli import TRACKER_HELP
    from lipcap.host.temporal import TrackerConfig

    assert all(f.name in TRACKER_HELP for f in dataclasses.fields(TrackerConfig))


@pytest.mark.parametrize("fps", [0, -15, "fast", float("nan")])
def test_a_recording_with_an_impossible_frame_rate_is_refused(recording, tmp_path, fps, capsys):
    """A recording made elsewhere with fps 0 would crash run, replay and extract; open_recording,
    which all of them read it through, refuses it (shown here through replay)."""
    import shutil

    rec = tmp_path / "rec"
    shutil.copytree(recording, rec)
    meta = json.loads((rec / "recording.json").read_text())
    meta["fps"] = fps
    (rec / "recording.json").write_text(json.dumps(meta))
    assert main(["replay", str(rec), "--out", str(tmp_path / "replayed")]) == 2
    assert "fps must be a number" in capsys.readouterr().err
    assert not (tmp_path / "replayed").exists()


def test_a_link_that_never_opens_reports_no_capture_to_sent(tmp_path, capsys):
    """The cable is not there (a device path that does not exist): the run runs, says so in its
    figures, and does not report capture→sent times for bytes that were never sent."""
    from lipcap.demo import calibrate_from_recording
    from lipcap.hil_sim.recording import open_recording

    d = tmp_path / "models"
    d.mkdir()
    calibrate_from_recording(open_recording(bundled_recording()), d)
    stats = tmp_path / "stats.json"
    assert main(["run", "--source", f"sim:{bundled_recording()}", "--calib", str(d / "calib.json"),
                 "--model", str(d / "lip_model.npz"), "--mapping", str(d / "mapping.json"), "--fast",
                 "--link", str(tmp_path / "ttyUSB-not-plugged"), "--stats", str(stats)]) == 0
    figures = json.loads(stats.read_text())
    assert figures["frames"] == 120 and figures["capture_to_sent_ms"]["p50"] is None
    capsys.readouterr()


@pytest.mark.parametrize("argv,message", [
    (["--out", "x.avi"], "written as .mp4"),
    (["--size", "7680x4320"], "out of range"),
])
def test_render_refuses_outputs_it_cannot_make_well(tmp_path, capsys, argv, message):
    src = tmp_path / "poses.jsonl"
    src.write_text('{"timestamp": 0.0, "character": [0.1]}\n')
    args = ["render", str(src), "--out", str(tmp_path / "f.mp4")]
    for i in range(0, len(argv), 2):
        if argv[i] in args:
            args[args.index(argv[i]) + 1] = str(tmp_path / argv[i + 1]) if argv[i] == "--out" else argv[i + 1]
        else:
            args += argv[i:i + 2]
    assert main(args) == 2
    assert message in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["poses.jsonl"]


def test_a_damaged_model_file_says_damaged_not_numpy_internals(tmp_path, capsys):
    bad = tmp_path / "lip_model.npz"
    bad.write_bytes(b"PK\x03\x04" + bytes(200))
    calib = tmp_path / "calib.json"
    calib.write_text("{}")
    assert main(["calibrate", "mapping", "--lip-model", str(bad), "--keys", "open=1", "--out",
                 str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err
    assert "not a readable lipcap lip model (damaged file" in err and "pickle" not in err


def test_run_moves_the_graphs_crop_after_a_slipping_rig(tmp_path):
    """lipcap run --follow-roi on the bundled recording drifting up until every upper lip starts 8 px
    above the calibrated ROI: the simulated device's ImageManip crop follows (runtime configurations)
    and the lips are found again, not held at the ROI's edge."""
    import cv2

    from lipcap.demo import calibrate_from_recording
    from lipcap.hil_sim.recording import open_recording, write_metadata
    from lipcap.host.calib import LipCalibration
    from lipcap.host.metrics import contour_error

    d = tmp_path / "models"
    d.mkdir()
    rec = open_recording(bundled_recording())
    calibrate_from_recording(rec, d)
    calib = LipCalibration.load(d / "calib.json")
    truth = [json.loads(s) for s in (bundled_recording() / "truth.jsonl").read_text().splitlines()]
    drift = int(max(min(p[1] for p in t["outline"]) for t in truth)) - calib.roi.y + 8
    slipped = tmp_path / "slipped"
    (slipped / "frames").mkdir(parents=True)
    files = sorted((bundled_recording() / "frames").glob("*.jpg"))
    assert len(files) == 120
    for k, f in enumerate(files):  # lossless from here on: the drift is the only change
        shift = int(round(drift * min(1.0, k / 25)))
        cv2.imwrite(str(slipped / "frames" / f"{f.stem}.png"), np.roll(cv2.imread(str(f)), -shift, axis=0))
    write_metadata(slipped, rec.fps, calib.frame_size)
    lines = {}
    for name, extra in (("fixed", []), ("followed", ["--follow-roi"])):
        out, stats = tmp_path / f"{name}.jsonl", tmp_path / f"{name}.json"
        assert main(["run", "--source", f"sim:{slipped}", "--calib", str(d / "calib.json"), "--model",
                     str(d / "lip_model.npz"), "--fast", "--contours", "--out", str(out), "--stats", str(stats),
                     *extra]) == 0
        lines[name] = [json.loads(s) for s in out.read_text().splitlines()][-40:]  # after the drift
        summary = json.loads(stats.read_text())
    # The followed run's contours are where the lips are in the slipped picture: each frame placed
    # with the crop it was cut with (the contours are in whole-frame pixels).
    errors = [contour_error(np.asarray(x["contour"]), np.asarray(truth[x["frame"]]["outline"]) - [0, drift])
              for x in lines["followed"] if x["found"]]
    assert np.median(errors) < 0.5, np.median(errors)
    assert summary["crop"] == "graph, followed" and summary["roi_offset"][1] <= -8 and summary["roi_moves"] > 0
    assert summary["roi_offset"][1] > -drift - 20  # it followed the lips, it did not run off
    edge = {k: sum(bool(x.get("at_roi_edge")) for x in v) for k, v in lines.items()}
    found = {k: sum(x["found"] for x in v) for k, v in lines.items()}
    print(f"slipping rig through the graph: last 40 frames at the ROI edge {edge}, found {found}, crop moved "
          f"by {summary['roi_offset']}")
    assert edge["fixed"] >= 30 and edge["followed"] <= 5, edge
    assert found["followed"] >= 38, found


def test_the_simulator_crops_in_the_graph_as_the_oak_does(tmp_path, capsys):
    """Parity: 'lipcap run --source sim:' crops the calibration's ROI in the DepthAI graph (the
    ImageManip, as on the device); 'lipcap extract' crops on the host. Same recording, same
    contours (fixed thresholds, so no lighting state differs); with --follow-roi the graph's crop is
    movable (runtime ImageManip configurations) and, the lips never reaching its border, stays put."""
    from lipcap.demo import calibrate_from_recording
    from lipcap.hil_sim.recording import open_recording

    d = tmp_path / "models"
    d.mkdir()
    calibrate_from_recording(open_recording(bundled_recording()), d)
    common = ["--calib", str(d / "calib.json"), "--fixed-thresholds"]
    runs = {}
    for name, extra in (("graph", []), ("graph, followed", ["--follow-roi"])):
        out, stats = tmp_path / f"{name}.jsonl", tmp_path / f"{name}.json"
        assert main(["run", "--source", f"sim:{bundled_recording()}", *common, "--model", str(d / "lip_model.npz"),
                     "--fast", "--contours", "--out", str(out), "--stats", str(stats), *extra]) == 0
        summary = json.loads(stats.read_text())
        assert summary["crop"] == name
        assert summary.get("roi_moves", 0) == 0  # the lips never reach the ROI's border here
        runs[name] = [json.loads(s) for s in out.read_text().splitlines()]
    assert main(["extract", str(bundled_recording()), *common, "--out", str(tmp_path / "x.jsonl")]) == 0
    extracted = [json.loads(s) for s in (tmp_path / "x.jsonl").read_text().splitlines()]
    assert "follow-roi" in capsys.readouterr().err
    for name, lines in runs.items():
        assert len(lines) == len(extracted) == 120
        diff = np.concatenate([np.linalg.norm(np.subtract(a["contour"], b["contour"]), axis=1)
                               for a, b in zip(lines, extracted) if a["found"] and b["found"]])
        assert diff.size >= 100 * 200 and np.median(diff) <= 0.05, (name, np.median(diff))
