"""Where rendered frames go: a video file (.mp4) or a folder of numbered PNGs."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from lipcap.errors import ConfigError
from lipcap.outputs import VIDEO_SUFFIXES, pending_frames


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"size must look like 640x480, got {text!r}") from None
    if w < 16 or h < 16 or w > 3840 or h > 2160:
        raise ConfigError(f"size {text!r} is out of range: 16x16 … 3840x2160 (software rendering of "
                          f"larger frames takes minutes)")
    return w, h


STATUS_BAR_PX = 24  # height of the status line drawn along the bottom of each frame


def draw_status(rgb: np.ndarray, text: str, error: bool = False) -> np.ndarray:
    """The status line along the bottom of an RGB frame (returns a BGR copy for writing)."""
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    h, w = bgr.shape[:2]
    cv2.rectangle(bgr, (0, h - STATUS_BAR_PX), (w, h), (40, 40, 40) if not error else (20, 20, 150), -1)
    cv2.putText(bgr, text, (8, h - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return bgr


class FrameSink:
    """Writes BGR frames to ``out``: ``*.mp4`` → a video at ``fps``, anything else → a folder of PNGs."""

    def __init__(self, out: str, fps: float, size: tuple[int, int]) -> None:
        self.path = Path(out)
        self.count = 0
        self._writer = None
        suffix = self.path.suffix.lower()
        if suffix in VIDEO_SUFFIXES and suffix != ".mp4":
            raise ConfigError(f"{self.path}: videos are written as .mp4; give FILE.mp4 or a folder for PNG frames")
        # Written beside the target and put in place by close(): an earlier video or folder stays
        # as it was when this one fails or is interrupted (abort()).
        self._pending = pending_frames(self.path)
        self._target = self._pending.tmp
        if suffix == ".mp4":
            self._writer = cv2.VideoWriter(str(self._target), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
            if not self._writer.isOpened():
                self._pending.abort()
                raise ConfigError(f"{self.path}: cannot write an mp4 video here")

    def write(self, bgr: np.ndarray) -> None:
        if self._writer is not None:
            self._writer.write(bgr)
        elif not cv2.imwrite(str(self._target / f"{self.count:06d}.png"), bgr):
            raise ConfigError(f"{self.path}: cannot write PNG frames here")
        self.count += 1

    def close(self) -> None:
        """Finish and put the video or folder in place."""
        self._finish(keep=True)

    def abort(self) -> None:
        """Discard what was written; an earlier output at the path is left as it was."""
        self._finish(keep=False)

    def _finish(self, keep: bool) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._pending is not None:
            if keep:
                self._pending.commit()
            else:
                self._pending.abort()
            self._pending = None
