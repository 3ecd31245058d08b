"""Inputs and outputs of the command line: checked before any work, written so nothing is lost.

Every option or argument that names a file lipcap reads or writes is declared with one of the
argparse types below (``type=InputPath``, ``type=OutputFile`` …). Before a command runs,
:func:`check_paths` looks at all of them at once and refuses, with a message naming the
option:

- an output that is also an input of the same command (after resolving links): writing it
  would destroy what is being read;
- an output file that names a folder, or whose folder does not exist; an output folder that is
  a file, or whose parent folder does not exist.

Outputs are then written beside their final name and renamed into place only when complete
(:func:`atomic_file`, :func:`atomic_dir`), so a failing or interrupted command leaves the old
file or folder as it was. Logs that are read while they grow (``--log``) are written in place.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from lipcap.errors import ConfigError


class _Role(str):
    """A path given on the command line, typed by what the command does with it (the class is
    the argparse ``type``, e.g. ``add_argument("--out", type=OutputFile)``)."""

    role = ""


class InputPath(_Role):
    """A file or folder the command reads."""

    role = "input"


class OutputFile(_Role):
    """A file the command writes (replaced only when complete)."""

    role = "output file"


class OutputDir(_Role):
    """A folder the command writes (replaced only when complete)."""

    role = "output folder"


class OutputFileOrDir(_Role):
    """A video file (by its suffix) or else a folder of frames."""

    role = "output"


class LogFile(_Role):
    """A file written as things happen (read while it grows), not replaced atomically."""

    role = "log file"


def source_input(text: str) -> str:
    """``--source``: ``sim:REC`` names an input folder; ``oak[:ID]`` does not."""
    return InputPath(text) if text.startswith("sim:") else text


PATH_TYPES = (InputPath, OutputFile, OutputDir, OutputFileOrDir, LogFile, source_input)
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov")


def chosen_actions(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[argparse.Action]:
    """The actions of the (sub)command that ``args`` was parsed for, outermost first."""
    actions = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            name = getattr(args, action.dest, None)
            if name in action.choices:
                actions += chosen_actions(action.choices[name], args)
        else:
            actions.append(action)
    return actions


def _label(action: argparse.Action) -> str:
    return action.option_strings[-1] if action.option_strings else action.dest.upper()


def _values(value) -> list:
    return list(value) if isinstance(value, (list, tuple)) else [value]


def check_paths(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse bad output paths before any work (see the module docstring).

    Raises
    ------
    ConfigError
        Naming the option and the path, and what to do.
    """
    inputs: dict[Path, str] = {}
    outputs: list[tuple[str, _Role]] = []
    for action in chosen_actions(parser, args):
        for value in _values(getattr(args, action.dest, None)):
            if isinstance(value, InputPath):
                path = value[4:] if value.startswith("sim:") else value
                inputs.setdefault(Path(path).resolve(), _label(action))
            elif isinstance(value, _Role):
                outputs.append((_label(action), value))
    for label, value in outputs:
        path = Path(value)
        resolved = path.resolve()
        if resolved in inputs:
            raise ConfigError(f"{label} {value} is also the input of {inputs[resolved]}: writing it would "
                              f"destroy what is read; choose another name (nothing was written)")
        kind = value.role
        if isinstance(value, OutputFileOrDir):
            kind = "output file" if path.suffix.lower() in VIDEO_SUFFIXES else "output folder"
        if kind in ("output file", "log file") and path.is_dir():
            raise ConfigError(f"{label} {value} is a folder; give a file name (nothing was written)")
        if kind == "output folder" and path.exists() and not path.is_dir():
            raise ConfigError(f"{label} {value} is a file, not a folder; give a folder name (nothing was written)")
        if not resolved.parent.is_dir():
            raise ConfigError(f"{label} {value}: the folder {path.parent} does not exist; create it first "
                              f"(nothing was written)")


def _temp_name(path: Path, tag: str) -> Path:
    # Same folder (so the rename is atomic) and same suffix (writers choose formats by it).
    return path.with_name(f".{path.stem}.{tag}-{os.getpid()}{path.suffix}")


class PendingFile:
    """A file being written at :attr:`tmp` beside ``path``: :meth:`commit` puts it in place,
    :meth:`abort` removes it (or, with ``keep_partial``, keeps it as ``path.partial``: a long
    run's lines are worth keeping) and leaves ``path`` as it was."""

    def __init__(self, path: str | os.PathLike, keep_partial: bool = False) -> None:
        self.path, self.keep_partial = Path(path), keep_partial
        self.tmp = _temp_name(self.path, "writing")

    def commit(self) -> None:
        if self.tmp.exists():
            os.replace(self.tmp, self.path)

    def abort(self) -> None:
        if not self.tmp.exists():
            return
        if self.keep_partial and self.tmp.stat().st_size > 0:
            partial = self.path.with_name(self.path.name + ".partial")
            os.replace(self.tmp, partial)
            print(f"lipcap: {self.path} was not completed; what was written is in {partial}", file=sys.stderr)
        else:
            self.tmp.unlink()


@contextmanager
def _until_done(pending: "PendingFile | PendingDir") -> Iterator[Path]:
    """Yield where to write; commit on success, abort on an exception or Ctrl-C."""
    try:
        yield pending.tmp
    except BaseException:
        pending.abort()
        raise
    pending.commit()


def atomic_file(path: str | os.PathLike, keep_partial: bool = False):
    """Context manager: a temporary path beside ``path`` that replaces ``path`` on success (see
    :class:`PendingFile`; on an exception or Ctrl-C ``path`` is left as it was)."""
    return _until_done(PendingFile(path, keep_partial))


def is_recording(folder: Path) -> bool:
    """A lipcap recording (``recording.json`` beside ``frames/``)."""
    return (folder / "recording.json").is_file()


def only_frames(folder: Path) -> bool:
    """A folder of frames a display or render wrote (PNG files only)."""
    return all(p.suffix.lower() == ".png" and p.is_file() for p in folder.iterdir())


class PendingDir:
    """A folder being written at :attr:`tmp` beside ``path``: :meth:`commit` replaces ``path``
    with it (the old folder is removed only then), :meth:`abort` removes it.

    A folder that exists, is not empty and is not what ``looks_like_ours`` recognises (an
    earlier output of the same command) is refused: replacing it would delete files lipcap did
    not write.

    Raises
    ------
    ConfigError
        Before anything is written, for a non-empty folder that is not an earlier output.
    """

    def __init__(self, path: str | os.PathLike, looks_like_ours: Callable[[Path], bool]) -> None:
        self.path = Path(path)
        if self.path.is_dir() and any(self.path.iterdir()) and not looks_like_ours(self.path):
            raise ConfigError(f"{self.path} exists and holds files that are not an earlier output of this "
                              f"command; give a new or empty folder (nothing was written)")
        self.tmp = _temp_name(self.path, "writing")
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        self.tmp.mkdir()

    def commit(self) -> None:
        old = _temp_name(self.path, "old")
        if self.path.exists():
            os.replace(self.path, old)
        os.replace(self.tmp, self.path)
        shutil.rmtree(old, ignore_errors=True)

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)


def atomic_dir(path: str | os.PathLike, looks_like_ours: Callable[[Path], bool]):
    """Context manager: a fresh temporary folder beside ``path`` that replaces the folder ``path``
    on success (see :class:`PendingDir`; on an exception or Ctrl-C the old folder stays)."""
    return _until_done(PendingDir(path, looks_like_ours))


def pending_frames(path: str | os.PathLike) -> PendingFile | PendingDir:
    """Where frames go: a video file (by its suffix) or else a folder of PNG frames."""
    if Path(path).suffix.lower() in VIDEO_SUFFIXES:
        return PendingFile(path)
    return PendingDir(path, looks_like_ours=only_frames)
