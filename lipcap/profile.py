"""One speaker profile: a versioned folder that ``lipcap run/extract --profile`` and the demo read.

Layout (``profile.json`` names the format and version and every file)::

    PROFILE/
      profile.json     format lipcap.profile v1: speaker, character (name + identity), lip-model
                       identity, the files, the enrolment report (figures) and where the session is
      calib.json       thresholds, ROI, lighting          (lipcap calibrate thresholds)
      lip_model.npz    lip PCA                            (lipcap calibrate shape)
      mapping.json     E_map onto the character           (lipcap calibrate mapping)
      masks/           the automatic masks enrolment used (fix one and recalibrate with --masks)
      enrolment.png    coefficients over the session, steps shaded, key frames marked
      key_frames.png   the frames that stand for each key shape, with their contours

The three model files are the same as the separate ``--calib/--model/--mapping`` files, so a
profile can be taken apart or assembled by hand.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import FileFormatError
from .versioned_json import read_versioned

FORMAT, VERSION = "lipcap.profile", 1
FILES = {"calib": "calib.json", "model": "lip_model.npz", "mapping": "mapping.json"}


@dataclass(frozen=True)
class Profile:
    path: Path
    meta: dict[str, Any]

    @property
    def calib(self) -> Path:
        return self.path / FILES["calib"]

    @property
    def model(self) -> Path:
        return self.path / FILES["model"]

    @property
    def mapping(self) -> Path:
        return self.path / FILES["mapping"]


def is_profile(folder: Path) -> bool:
    return (Path(folder) / "profile.json").is_file()


def load_profile(path: str | os.PathLike) -> Profile:
    """Open a profile folder and check it is whole and consistent.

    Raises
    ------
    FileFormatError
        If it is not a profile of this version, a file is missing, or the mapping was fitted to
        another lip model than the one beside it.
    """
    path = Path(path)
    if not path.is_dir():
        raise FileFormatError(f"{path}: not a speaker profile (profiles are folders made by 'lipcap enroll')")
    meta = read_versioned(path / "profile.json", FORMAT, VERSION, "speaker profile",
                          fix="enrol the speaker again with this lipcap ('lipcap enroll')")
    prof = Profile(path, meta)
    for key, name in FILES.items():
        if not (path / name).is_file():
            raise FileFormatError(f"{path}: profile lacks {name}; enrol again or copy it back")
    from lipcap.host.mapping import Mapping
    from lipcap.host.shape_model import LipShapeModel

    model_id = LipShapeModel.load(prof.model).identity()
    mapped_to = Mapping.load(prof.mapping).meta.get("lip_model")
    if mapped_to != model_id or meta.get("lip_model") != model_id:
        raise FileFormatError(f"{path}: the mapping or profile.json belongs to another lip model than "
                              f"{FILES['model']} (files mixed from two enrolments?); enrol again")
    return prof


def write_profile_json(folder: Path, **fields: Any) -> None:
    (folder / "profile.json").write_text(json.dumps({"format": FORMAT, "version": VERSION, **fields},
                                                    indent=2) + "\n")


def apply_profile(args, required: tuple[str, ...] = ("calib",)) -> None:
    """Fill ``args.calib/model/mapping`` from ``args.profile`` where they were not given (files given
    explicitly win over the profile's).

    Raises
    ------
    ConfigError
        If an option in ``required`` is given neither directly nor by a profile.
    """
    from .errors import ConfigError

    if getattr(args, "profile", None):
        prof = load_profile(args.profile)
        for n in FILES:
            if hasattr(args, n) and getattr(args, n) is None:
                setattr(args, n, str(getattr(prof, n)))
    missing = [n for n in required if getattr(args, n) is None]
    if missing:
        raise ConfigError("give --profile PROFILE (from 'lipcap enroll') or "
                          + " and ".join(f"--{n}" for n in missing))


def describe(prof: Profile) -> str:
    """What ``lipcap profile show`` prints."""
    m = prof.meta
    r = m.get("enrolment", {})
    ch = m.get("character", {})
    lines = [f"speaker profile {prof.path}  (lipcap {m.get('lipcap_version')}, made {m.get('created')})",
             f"  speaker: {m.get('speaker') or '-'}",
             f"  character: {ch.get('name')}  identity {ch.get('identity')}",
             f"  lip model: {m.get('lip_model')}",
             f"  session: {m.get('session')}  ({r.get('frames')} frames at {r.get('fps')} fps)"]
    if r:
        ev = ", ".join(f"{100 * v:.1f} %" for v in r.get("lip_model_explained_variance", []))
        lines += [f"  automatic masks: {r.get('mask_frames_used')}/{r.get('mask_frames')} frames used, lowest "
                  f"confidence {r.get('mask_confidence_min')}; thresholds reproduce them with mean IoU "
                  f"{r.get('calibration_mean_iou')}",
                  f"  lips found in {100 * r.get('lips_found_share', 0):.1f} % of the session",
                  f"  lip model explains {ev}",
                  "  key frames: " + "; ".join(f"{k} {v}" for k, v in r.get("key_frames", {}).items()),
                  f"  mapping residual per key (SD): {r.get('mapping_key_residual_sd')}"]
        for note in r.get("mask_notes", []):
            lines.append(f"  note: {note}")
    return "\n".join(lines)
