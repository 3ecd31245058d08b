"""No command loses data: outputs are checked against inputs before any work, and written beside
their final name and renamed into place only when complete.

The cases are generated from the parser itself, so a new command is covered when it declares its
paths with the types of :mod:`lipcap.outputs` (and a test fails when it does not)."""
import argparse
import hashlib
import json
from pathlib import Path

import pytest

from lipcap import argtypes
from lipcap.cli import build_parser, main
from lipcap.errors import LipcapError
from lipcap.outputs import PATH_TYPES, InputPath, LogFile, OutputDir, OutputFile, atomic_dir, atomic_file

# Option names that always name a file or folder (inputs or outputs).
PATH_OPTIONS = {"out", "report", "json", "log", "stats", "screenshot", "calib", "model", "mapping", "masks", "outlines",
                "character", "lip_model", "config", "models", "input", "frames", "recording"}


def _commands(parser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, prefix + (name,))
    if prefix:
        yield prefix, parser


COMMANDS = list(_commands(build_parser()))


def _is_path_option(action, parser_name):
    if action.dest not in PATH_OPTIONS:
        return False
    # bench --frames and synth --frames are counts, not folders.
    return not (action.dest == "frames" and action.type in argtypes.NUMBER_TYPES)


@pytest.mark.parametrize("cmd,parser", COMMANDS, ids=[" ".join(c) for c, _ in COMMANDS])
def test_every_path_option_declares_its_role(cmd, parser):
    for action in parser._actions:
        if _is_path_option(action, cmd):
            assert action.type in PATH_TYPES, (cmd, action.dest, action.type)


def _tree_digest(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _argv(cmd, parser, tmp: Path):
    """A command line with every required argument filled in; inputs are existing files/folders.

    Returns (argv, {dest: (option or None, value)}) for the path arguments."""
    argv, paths = list(cmd), {}
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        if not (action.required or not action.option_strings) and action.type not in PATH_TYPES:
            continue
        if action.dest in ("command", "func") or action.nargs == 0:
            continue
        opt = action.option_strings[-1] if action.option_strings else None
        if action.type is InputPath:
            value = tmp / f"in_{action.dest}"
            value.write_bytes(b"input " + action.dest.encode())
            value = str(value)
        elif action.type in PATH_TYPES:
            if action.dest == "source":
                rec = tmp / "rec"
                rec.mkdir(exist_ok=True)
                (rec / "recording.json").write_text("{}")
                value = f"sim:{rec}"
            else:
                suffix = ".mp4" if action.dest == "out" and "render" in cmd else ""
                value = str(tmp / f"out_{action.dest}{suffix}")
        elif action.choices:
            value = list(action.choices)[0]
        elif action.type in argtypes.NUMBER_TYPES:
            value = "1"
        else:
            value = "x=1"
        if not (action.required or not action.option_strings):
            continue  # optional path options are added by the cases that need them
        argv += [opt, value] if opt else [value]
        paths[action.dest] = (opt, value)
    for group in parser._mutually_exclusive_groups:  # one of them required: an input path if one is
        inputs = [a for a in group._group_actions if a.type is InputPath]
        if group.required and inputs:
            a = inputs[0]
            value = tmp / f"in_{a.dest}"
            value.write_bytes(b"input " + a.dest.encode())
            argv += [a.option_strings[-1], str(value)]
            paths[a.dest] = (a.option_strings[-1], str(value))
    return argv, paths


def _give_input(argv, paths, parser, action, value):
    """Add an optional input to the command line; one it excludes (same mutually exclusive group,
    e.g. --masks for --outlines) is taken out first."""
    for group in parser._mutually_exclusive_groups:
        if action in group._group_actions:
            for other in group._group_actions:
                if other is not action and other.dest in paths:
                    opt, _ = paths.pop(other.dest)
                    i = argv.index(opt)
                    del argv[i : i + 2]
    argv += [action.option_strings[-1], str(value)]
    paths[action.dest] = (action.option_strings[-1], str(value))


def _replace(argv, opt, value, new):
    out = list(argv)
    if opt is None:
        out[out.index(value)] = new
    elif opt in out:
        out[out.index(opt) + 1] = new
    else:
        out += [opt, new]
    return out


def _output_actions(parser):
    return [a for a in parser._actions if a.type in PATH_TYPES and a.type is not InputPath
            and a.dest != "source"]


def _input_actions(parser):
    return [a for a in parser._actions if a.type is InputPath]


CASES = [(cmd, parser, out.dest, inp.dest) for cmd, parser in COMMANDS
         for out in _output_actions(parser) for inp in _input_actions(parser)]


@pytest.mark.parametrize("cmd,parser,out_dest,in_dest", CASES,
                         ids=[f"{' '.join(c)} {o}={i}" for c, _, o, i in CASES])
def test_an_output_that_is_an_input_is_refused_before_any_work(cmd, parser, out_dest, in_dest, tmp_path, capsys):
    argv, paths = _argv(cmd, parser, tmp_path)
    inp = next(a for a in parser._actions if a.dest == in_dest)
    out = next(a for a in parser._actions if a.dest == out_dest)
    if in_dest not in paths:  # an optional input: give it
        value = tmp_path / f"in_{in_dest}"
        value.write_bytes(b"optional input")
        _give_input(argv, paths, parser, inp, value)
    target = paths[in_dest][1]
    out_opt = out.option_strings[-1] if out.option_strings else None
    argv = _replace(argv, out_opt, paths.get(out_dest, (None, None))[1], target) if out_dest in paths \
        else argv + [out_opt, target]
    before = _tree_digest(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "is also the input" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert _tree_digest(tmp_path) == before  # every file byte-identical, nothing new


OUTPUTS = [(cmd, parser, a.dest) for cmd, parser in COMMANDS for a in _output_actions(parser)]


@pytest.mark.parametrize("cmd,parser,out_dest", OUTPUTS, ids=[f"{' '.join(c)} {o}" for c, _, o in OUTPUTS])
def test_an_output_in_a_missing_folder_or_of_the_wrong_kind_is_refused(cmd, parser, out_dest, tmp_path, capsys):
    argv, paths = _argv(cmd, parser, tmp_path)
    out = next(a for a in parser._actions if a.dest == out_dest)
    opt = out.option_strings[-1] if out.option_strings else None
    old = paths.get(out_dest, (None, None))[1]

    def run(value):
        a = _replace(argv, opt, old, value) if out_dest in paths else argv + [opt, value]
        before = _tree_digest(tmp_path)
        rc = main(a)
        err = capsys.readouterr().err
        assert rc == 2 and "Traceback" not in err, err
        assert _tree_digest(tmp_path) == before
        return err

    assert "does not exist" in run(str(tmp_path / "missing" / "x.mp4"))
    wants_file = out.type in (LogFile, OutputFile)
    if wants_file:
        (tmp_path / "a_folder").mkdir(exist_ok=True)
        assert "is a folder" in run(str(tmp_path / "a_folder"))
    elif out.type is OutputDir:
        (tmp_path / "a_file").write_text("mine")
        assert "not a folder" in run(str(tmp_path / "a_file"))


def test_outputs_are_replaced_only_when_complete(tmp_path):
    path = tmp_path / "result.json"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_file(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("failed half-way")
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]
    with atomic_file(path) as tmp:
        tmp.write_text("new")
    assert path.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]
    # A long run's lines are kept apart, never over the earlier output.
    with pytest.raises(KeyboardInterrupt):
        with atomic_file(path, keep_partial=True) as tmp:
            tmp.write_text("line 1\n")
            raise KeyboardInterrupt
    assert path.read_text() == "new" and (tmp_path / "result.json.partial").read_text() == "line 1\n"


def test_a_folder_output_replaces_only_an_earlier_output(tmp_path):
    out = tmp_path / "rec"
    out.mkdir()
    (out / "recording.json").write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_dir(out, looks_like_ours=lambda d: (d / "recording.json").exists()) as tmp:
            (tmp / "recording.json").write_text("half")
            raise RuntimeError
    assert (out / "recording.json").read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["rec"]
    with atomic_dir(out, looks_like_ours=lambda d: (d / "recording.json").exists()) as tmp:
        (tmp / "recording.json").write_text("new")
    assert (out / "recording.json").read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["rec"]
    home = tmp_path / "home"
    home.mkdir()
    (home / "thesis.tex").write_text("years of work")
    with pytest.raises(LipcapError, match="not an earlier output"):
        with atomic_dir(home, looks_like_ours=lambda d: (d / "recording.json").exists()):
            pass
    assert (home / "thesis.tex").read_text() == "years of work"


def test_a_failing_extract_leaves_the_earlier_output(tmp_path, monkeypatch, capsys):
    from lipcap.hil_sim.recording import bundled_recording
    from lipcap.host import extract as extract_mod
    from lipcap.host.calib import LipCalibration

    rec = Path(bundled_recording())
    calib = tmp_path / "calib.json"
    assert main(["synth", "--out", str(tmp_path / "syn"), "--frames", "12"]) == 0
    from lipcap.calibration.dataset import load_labelled
    from lipcap.calibration.thresholds import calibrate_thresholds

    frames = load_labelled(tmp_path / "syn" / "frames", tmp_path / "syn" / "masks")
    calibrate_thresholds(frames).calibration.save(calib)
    out = tmp_path / "contours.jsonl"
    out.write_text("earlier results\n")
    calls = {"n": 0}
    real = extract_mod.Extractor.__call__

    def fail_on_the_fifth(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 5:
            raise LipcapError("simulated failure on frame 5")
        return real(self, *a, **k)

    monkeypatch.setattr(extract_mod.Extractor, "__call__", fail_on_the_fifth)
    assert main(["extract", str(rec / "frames"), "--calib", str(calib), "--out", str(out)]) == 2
    assert "simulated failure" in capsys.readouterr().err
    assert out.read_text() == "earlier results\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calib.json", "contours.jsonl", "syn"]
    assert isinstance(LipCalibration.load(calib), LipCalibration)


def test_render_over_an_existing_video_with_a_bad_line_leaves_it(tmp_path, capsys):
    from lipcap.puppet.character import Character, default_character_path

    dog = Character.load(default_character_path())
    lines = [{"frame": k, "timestamp": k / 15, "found": True,
              "character": [float(v) for v in dog.key_coefficients("open")[:2]]} for k in range(20)]
    lines[10] = {"frame": 10, "timestamp": 10 / 15, "found": True, "character": "not numbers"}
    src = tmp_path / "run.jsonl"
    src.write_text("".join(json.dumps(ln) + "\n" for ln in lines))
    video = tmp_path / "puppet.mp4"
    video.write_bytes(b"the earlier video")
    rc = main(["render", str(src), "--out", str(video), "--size", "160x120"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err, err
    assert video.read_bytes() == b"the earlier video"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["puppet.mp4", "run.jsonl"]


INPUT_COMMANDS = [(cmd, parser) for cmd, parser in COMMANDS if _input_actions(parser)]


@pytest.mark.parametrize("kind", ["missing", "folder", "empty", "junk"])
@pytest.mark.parametrize("cmd,parser", INPUT_COMMANDS, ids=[" ".join(c) for c, _ in INPUT_COMMANDS])
def test_unusable_inputs_give_one_line_and_no_traceback(cmd, parser, kind, tmp_path, capsys):
    """Every input of the command is missing, an empty folder, a 0-byte file or junk bytes: the
    command says so in one line (exit 2), writes nothing and changes nothing."""
    argv, paths = _argv(cmd, parser, tmp_path)
    for action in _input_actions(parser):
        if action.dest in paths:
            path = Path(paths[action.dest][1])
            path.unlink()
        elif any(action in g._group_actions and any(o.dest in paths for o in g._group_actions)
                 for g in parser._mutually_exclusive_groups):
            continue  # excluded by an input already given (--outlines by --masks)
        else:  # an optional input: give it too
            path = tmp_path / f"in_{action.dest}"
            path.unlink(missing_ok=True)
            argv += [action.option_strings[-1], str(path)]
        if kind == "folder":
            path.mkdir()
        elif kind == "empty":
            path.write_bytes(b"")
        elif kind == "junk":
            path.write_bytes(bytes(range(256)) * 4)
    before = _tree_digest(tmp_path)
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, (rc, err)
    assert _tree_digest(tmp_path) == before
