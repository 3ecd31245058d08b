"""Enrolment from a simulated session: end to end, each bad session, profiles in run/extract."""
import json
import subprocess
import sys

import numpy as np
import pytest

from lipcap.calibration.enroll import EnrolmentError, enroll
from lipcap.calibration.schedule import DEFAULT_SCHEDULE, Schedule, Step, load_schedule
from lipcap.errors import ConfigError, FileFormatError
from lipcap.hil_sim.session import session_frames, session_poses
from lipcap.hil_sim.synth_cli import write_synthetic
from lipcap.profile import load_profile
from lipcap.puppet.character import Character, default_character_path

FPS = 10.0


def _lipcap(*args):
    # depthai 3.12.0's host ImageManip sometimes damages the heap (README "The device side",
    # scripts/repro_depthai_heap.py): a run killed by SIGABRT/SIGSEGV is run again, at most twice,
    # saying so, as .ci/run does for the test process itself. Any other failure is the test's.
    for attempt in range(1, 4):
        r = subprocess.run([sys.executable, "-m", "lipcap.cli", *map(str, args)], capture_output=True, text=True,
                           timeout=300)
        if r.returncode not in (-6, -11):
            return r
        print(f"lipcap {args[0]} died of signal {-r.returncode} (a native crash, not a failure) on try "
              f"{attempt} of 3: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else ''}", file=sys.stderr)
    return r


@pytest.fixture(scope="module")
def dog():
    return Character.load(default_character_path())


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("session")
    write_synthetic(out, 0, seed=4, lips="natural", size=(320, 240), fps=FPS, fmt="jpg", subject=2,
                    schedule=DEFAULT_SCHEDULE)
    return out


@pytest.fixture(scope="module")
def profile(session, tmp_path_factory):
    out = tmp_path_factory.mktemp("p") / "speaker"
    r = _lipcap("enroll", "--source", f"sim:{session}", "--out", out, "--speaker", "S2")
    assert r.returncode == 0, r.stderr
    return out, r


def test_default_schedule_windows():
    w = DEFAULT_SCHEDULE.windows(15.0)
    assert [s.name for s, _, _ in w] == ["rest", "closed", "open", "clenched", "e", "speech"]
    assert (w[0][1], w[0][2], w[1][2], w[-1][2]) == (0, 30, 75, 360)
    assert DEFAULT_SCHEDULE.step_at(2.5)[0].name == "closed"
    assert DEFAULT_SCHEDULE.step_at(24.0) is None


def test_schedule_file_and_bad_ones(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps({"format": "lipcap.schedule", "version": 1,
                             "steps": [{"name": "o", "seconds": 2, "key": "open"}]}))
    assert load_schedule(p).keys == ("open",)
    p.write_text(json.dumps({"format": "lipcap.schedule", "version": 1,
                             "steps": [{"name": "o", "seconds": 2, "kee": "open"}]}))
    with pytest.raises(ConfigError, match="kee"):
        load_schedule(p)
    p.write_text(json.dumps({"format": "lipcap.schedule", "version": 1, "steps": [{"name": "o", "seconds": -1}]}))
    with pytest.raises(ConfigError, match="seconds"):
        load_schedule(p)
    p.write_text(json.dumps({"format": "lipcap.schedule", "version": 2, "steps": []}))
    with pytest.raises(FileFormatError, match="version"):
        load_schedule(p)


def test_session_follows_the_schedule():
    poses, steps = session_poses(DEFAULT_SCHEDULE, FPS, seed=1)
    assert len(poses) == 240
    opening = np.array([p.opening for p in poses])
    steps = np.array(steps)
    # Settled part of 'open' is wide open, of 'closed' shut.
    assert opening[(steps == "open")][15:].min() > 40
    assert opening[(steps == "closed")][15:].max() < 1.5


def test_enrolment_end_to_end(profile, session):
    out, r = profile
    prof = load_profile(out)
    rep = prof.meta["enrolment"]
    assert rep["lips_found_share"] >= 0.99
    assert rep["calibration_mean_iou"] > 0.85
    # Key frames lie in their prompted steps, after the speaker settled.
    w = {s.key: (a, b) for s, a, b in DEFAULT_SCHEDULE.windows(FPS) if s.key}
    for key, frames in rep["key_frames"].items():
        a, b = w[key]
        assert all(a + 0.4 * (b - a) - 1 <= f < b for f in frames), (key, frames)
    for name in ("enrolment.png", "key_frames.png", "schedule.json"):
        assert (out / name).is_file()
    assert len(list((out / "masks").glob("*.png"))) == 24
    shown = _lipcap("profile", "show", out)
    assert shown.returncode == 0 and "S2" in shown.stdout and "key frames" in shown.stdout


def _r2(rows, truth):
    from lipcap.calibration.bench_enroll import jaw_r2

    got = [(line["coefficients"], truth[line["frame"]]) for line in rows if line.get("found")]
    assert len(got) >= 55
    return jaw_r2(np.array([g[0] for g in got]), np.array([g[1] for g in got]))


def test_run_and_extract_with_profile_follow_the_jaw(profile, tmp_path):
    out, _ = profile
    other = tmp_path / "other"
    write_synthetic(other, 60, seed=99, lips="natural", size=(320, 240), fps=FPS, fmt="jpg", subject=2)
    truth = {json.loads(t)["frame"]: json.loads(t)["opening"] for t in (other / "truth.jsonl").read_text().splitlines()}
    ex = tmp_path / "ex.jsonl"
    r = _lipcap("extract", other / "frames", "--profile", out, "--independent", "--out", ex)
    assert r.returncode == 0, r.stderr
    assert _r2([json.loads(line) for line in ex.read_text().splitlines()], truth) >= 0.95
    rows = tmp_path / "run.jsonl"
    # Paced at the recording's rate (not --fast): the tracker filters by timestamps, and frames
    # delivered as fast as the machine allows would make its smoothing depend on the machine.
    r = _lipcap("run", "--source", f"sim:{other}", "--profile", out, "--out", rows)
    assert r.returncode == 0, r.stderr
    run_rows = [json.loads(line) for line in rows.read_text().splitlines()]
    assert all("character" in line for line in run_rows if line.get("found"))  # the profile's mapping
    assert _r2(run_rows, truth) >= 0.95


def test_run_without_profile_or_calib_is_refused(session, tmp_path):
    r = _lipcap("run", "--source", f"sim:{session}", "--fast")
    assert r.returncode != 0 and "--profile" in r.stderr


def _images(bad=None, schedule=DEFAULT_SCHEDULE, seed=4):
    return [f.image for f, _ in session_frames(schedule, FPS, seed=seed, subject=2, bad=bad)]


def test_mouth_never_opened_is_refused(dog):
    with pytest.raises(EnrolmentError, match="never opened during 'open'"):
        enroll(_images("never-opened"), FPS, DEFAULT_SCHEDULE, dog)


def test_lips_lost_during_e_is_refused(dog):
    with pytest.raises(EnrolmentError, match="lips lost during 'e'"):
        enroll(_images("lost-during-e"), FPS, DEFAULT_SCHEDULE, dog)


def test_short_session_and_mixed_sizes_are_refused(dog):
    images = _images()
    with pytest.raises(EnrolmentError, match="schedule lasts 24 s"):
        enroll(images[:100], FPS, DEFAULT_SCHEDULE, dog)
    images[50] = images[50][:200]
    with pytest.raises(EnrolmentError, match="frame 50 is 320x200"):
        enroll(images, FPS, DEFAULT_SCHEDULE, dog)


def test_schedule_missing_a_key_is_refused(dog):
    s = Schedule((Step("o", 2.0, key="open"), Step("c", 2.0, key="closed")))
    with pytest.raises(ConfigError, match="clenched"):
        enroll([], FPS, s, dog)


def test_grey_session_names_the_masks_step(dog):
    rng = np.random.default_rng(0)
    grey = [np.clip(128 + rng.normal(0, 2, (240, 320, 3)), 0, 255).astype(np.uint8) for _ in range(240)]
    with pytest.raises(EnrolmentError, match="step 1"):
        enroll(grey, FPS, DEFAULT_SCHEDULE, dog)


def test_bad_session_writes_no_profile(tmp_path):
    rec = tmp_path / "bad"
    write_synthetic(rec, 0, seed=4, lips="natural", size=(320, 240), fps=FPS, fmt="jpg", subject=2,
                    schedule=DEFAULT_SCHEDULE, bad="never-opened")
    r = _lipcap("enroll", "--source", f"sim:{rec}", "--out", tmp_path / "prof")
    assert r.returncode != 0 and "never opened" in r.stderr
    assert not (tmp_path / "prof").exists()


def test_mixed_profile_is_refused(profile, tmp_path):
    import shutil

    out, _ = profile
    broken = tmp_path / "broken"
    shutil.copytree(out, broken)
    m = json.loads((broken / "mapping.json").read_text())
    m["lip_model"] = "0" * 16
    (broken / "mapping.json").write_text(json.dumps(m))
    with pytest.raises(FileFormatError, match="another lip model"):
        load_profile(broken)
    (broken / "calib.json").unlink()
    with pytest.raises(FileFormatError, match="lacks calib.json"):
        load_profile(broken)


def test_live_enrolment_records_the_session_beside_the_profile(tmp_path):
    """The live path (prompts, recording on the schedule's clock) through the simulated device."""
    sched = tmp_path / "short.json"
    sched.write_text(json.dumps({"format": "lipcap.schedule", "version": 1, "steps": [
        {"name": "rest", "seconds": 0.6}, {"name": "closed", "seconds": 1.2, "key": "closed"},
        {"name": "open", "seconds": 1.2, "key": "open"}, {"name": "clenched", "seconds": 1.2, "key": "clenched"},
        {"name": "e", "seconds": 1.2, "key": "e", "prompt": "say eee"}, {"name": "speech", "seconds": 2.0}]}))
    rec = tmp_path / "rec"
    write_synthetic(rec, 0, seed=6, lips="natural", size=(320, 240), fps=15.0, fmt="jpg", subject=1,
                    schedule=load_schedule(sched))
    out = tmp_path / "spk"
    r = _lipcap("enroll", "--source", f"sim:{rec}", "--live", "--schedule", sched, "--out", out)
    assert r.returncode == 0, r.stderr
    assert "[e] say eee" in r.stderr and "[open]" in r.stderr
    session = tmp_path / "spk.session"
    meta = json.loads((session / "recording.json").read_text())
    assert meta["schedule"]["steps"][4]["prompt"] == "say eee"
    assert len(list((session / "frames").glob("*.jpg"))) == 111  # 7.4 s at 15 fps
    assert load_profile(out).meta["session"] == str(session)
    # Offline from the kept session: the same key frames.
    again = _lipcap("enroll", "--source", f"sim:{session}", "--out", tmp_path / "again")
    assert again.returncode == 0, again.stderr
    assert load_profile(tmp_path / "again").meta["enrolment"]["key_frames"] == \
        load_profile(out).meta["enrolment"]["key_frames"]
