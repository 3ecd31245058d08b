"""Recording folders: what the simulated device replays (format version 1).

Layout (documented for users in ``hil_sim/RECORDING.md``)::

    REC/
      recording.json      {"format": "lipcap.recording", "version": 1, "fps": 15.0,
                           "frame_size": [W, H], "roi": null or {"x", "y", "w", "h"},
                           "frame_type": "BGR888i", "source": "synthetic", ...}
      frames/000000.png   one image per frame, sorted by name
      masks/000000.png    optional: true lip masks (white = lip), same stems
      keys/open.png …     optional: the speaker's key shapes open, closed, clenched, e
      video.avi + .mcap   optional instead of frames/: DepthAI RecordVideo output ("depthai" in the metadata)
      truth.jsonl         optional: one line per frame, {"frame", "file", "outline": [[x, y], ...],
                           "opening": px}, the true outer contour (input-frame pixels)
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lipcap.errors import FileFormatError
from lipcap.versioned_json import read_versioned

FORMAT = "lipcap.recording"
VERSION = 1


@dataclass(frozen=True)
class Recording:
    """An opened recording folder."""

    path: Path
    meta: dict[str, Any]

    @property
    def frames_dir(self) -> Path:
        return self.path / "frames"

    @property
    def masks_dir(self) -> Path:
        return self.path / "masks"

    @property
    def keys_dir(self) -> Path:
        return self.path / "keys"

    @property
    def fps(self) -> float:
        return float(self.meta["fps"])

    def truth(self) -> list[dict[str, Any]]:
        """The true contours, one dict per frame (``outline`` as an (M, 2) array).

        Raises
        ------
        FileFormatError
            If the recording has no truth.jsonl or a line is damaged.
        """
        path = self.path / "truth.jsonl"
        if not path.is_file():
            raise FileFormatError(f"{path}: this recording has no ground truth")
        out = []
        for n, line in enumerate(path.read_text().splitlines(), 1):
            try:
                rec = json.loads(line)
                rec["outline"] = np.asarray(rec["outline"], dtype=np.float64)
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                raise FileFormatError(f"{path}:{n}: damaged truth line ({exc})") from None
            out.append(rec)
        return out


def open_recording(path: str | os.PathLike) -> Recording:
    """Open a recording folder, checking its metadata.

    Raises
    ------
    FileFormatError
        If ``recording.json`` is missing, damaged, or of another format or version.
    """
    path = Path(path)
    meta_path = path / "recording.json"
    if not meta_path.is_file():
        raise FileFormatError(f"{path}: not a lipcap recording (no recording.json)")
    meta = read_versioned(meta_path, FORMAT, VERSION, "recording")
    for key in ("fps", "frame_size"):
        if key not in meta:
            raise FileFormatError(f"{meta_path}: metadata lacks {key!r}")
    fps, size = meta["fps"], meta["frame_size"]
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= 1000:
        raise FileFormatError(f"{meta_path}: fps must be a number in (0, 1000], got {fps!r}")
    if (not isinstance(size, list) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v <= 16384 for v in size)):
        raise FileFormatError(f"{meta_path}: frame_size must be [width, height] in pixels, got {size!r}")
    return Recording(path, meta)


def write_metadata(path: str | os.PathLike, fps: float, frame_size: tuple[int, int], **extra: Any) -> None:
    """Write ``recording.json`` for a recording folder."""
    meta = {"format": FORMAT, "version": VERSION, "fps": float(fps),
            "frame_size": [int(frame_size[0]), int(frame_size[1])], "roi": None,
            "frame_type": "BGR888i", **extra}
    Path(path, "recording.json").write_text(json.dumps(meta, indent=2) + "\n")


def bundled_recording() -> Path:
    """The synthetic recording shipped with lipcap (natural lips, 320x240, 15 fps)."""
    return Path(__file__).resolve().parent / "recordings" / "synthetic-natural"
