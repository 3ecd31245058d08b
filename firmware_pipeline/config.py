"""Typed configuration of the DepthAI graph, as JSON (unknown keys refused)::

    {"format": "lipcap.pipeline", "version": 1,
     "camera_socket": "CAM_A", "sensor_size": [640, 400], "fps": 15.0,
     "roi": {"x": 160, "y": 80, "w": 320, "h": 240},
     "output_size": [320, 240], "frame_type": "BGR888i"}

The ROI is in sensor pixels; ImageManip crops it and resizes it to
``output_size``. Sizes must be even (NV12 and the OAK's ImageManip work on
2×2 blocks). Frame types: BGR888i (default, what the host vision steps
read), RGB888i, NV12, GRAY8. Planar types (BGR888p, RGB888p) are refused:
depthai 3.12.0 corrupts planar→planar channel swaps on the host (heap
corruption with a resize).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from lipcap.typedconfig import from_dict, to_dict
from lipcap.versioned_json import read_versioned

FORMAT = "lipcap.pipeline"
VERSION = 1
FRAME_TYPES = ("BGR888i", "RGB888i", "NV12", "GRAY8")
BROKEN_TYPES = ("BGR888p", "RGB888p")
SOCKETS = ("CAM_A", "CAM_B", "CAM_C", "CAM_D")


@dataclass(frozen=True)
class CropRoi:
    """Region of the sensor image kept, in sensor pixels."""

    x: int
    y: int
    w: int
    h: int


@dataclass(frozen=True)
class PipelineConfig:
    camera_socket: str = "CAM_A"
    sensor_size: tuple[int, int] = (640, 400)
    fps: float = 15.0
    roi: CropRoi = field(default_factory=lambda: CropRoi(160, 80, 320, 240))
    output_size: tuple[int, int] = (320, 240)
    frame_type: str = "BGR888i"
    format: str = FORMAT
    version: int = VERSION

    def __post_init__(self) -> None:
        if self.camera_socket not in SOCKETS:
            raise ValueError(f"camera_socket must be one of {', '.join(SOCKETS)}, got {self.camera_socket!r}")
        sw, sh = self.sensor_size
        ow, oh = self.output_size
        r = self.roi
        for name, (w, h) in (("sensor_size", (sw, sh)), ("output_size", (ow, oh)), ("roi", (r.w, r.h))):
            if w <= 0 or h <= 0:
                raise ValueError(f"{name} must be positive, got {w}x{h}")
            if w % 2 or h % 2:
                raise ValueError(f"{name} {w}x{h} must be even in both directions (NV12 / ImageManip)")
        if r.x < 0 or r.y < 0 or r.x + r.w > sw or r.y + r.h > sh:
            raise ValueError(f"ROI x={r.x} y={r.y} {r.w}x{r.h} lies outside the {sw}x{sh} sensor image")
        if r.x % 2 or r.y % 2:
            raise ValueError(f"ROI origin ({r.x}, {r.y}) must be even (NV12 chroma is 2x2)")
        if not 0 < self.fps <= 240:
            raise ValueError(f"fps must be in (0, 240], got {self.fps}")
        if self.frame_type in BROKEN_TYPES:
            raise ValueError(f"frame type {self.frame_type} is refused: planar channel swaps are broken in "
                             "depthai 3.12.0 on the host; use BGR888i")
        if self.frame_type not in FRAME_TYPES:
            raise ValueError(f"frame_type must be one of {', '.join(FRAME_TYPES)}, got {self.frame_type!r}")

    @classmethod
    def cropping(cls, frame_size: tuple[int, int], roi: tuple[int, int, int, int], fps: float = 15.0,
                 frame_type: str = "BGR888i") -> "PipelineConfig":
        """Whole frames of ``frame_size`` in, the ROI ``(x, y, w, h)`` cropped by the ImageManip out at
        its own size: the graph ``lipcap run`` builds from a calibration (raises ValueError for an
        ROI the ImageManip cannot crop, e.g. an odd origin)."""
        x, y, w, h = roi
        return cls(sensor_size=tuple(frame_size), fps=fps, roi=CropRoi(x, y, w, h), output_size=(w, h),
                   frame_type=frame_type)

    @classmethod
    def full_frame(cls, size: tuple[int, int], fps: float, frame_type: str = "BGR888i") -> "PipelineConfig":
        """No crop: the ROI is the whole (even-sized) frame and the output is the same size."""
        w, h = size[0] - size[0] % 2, size[1] - size[1] % 2
        return cls(sensor_size=(w, h), fps=fps, roi=CropRoi(0, 0, w, h), output_size=(w, h),
                   frame_type=frame_type)

    def save(self, path: str | os.PathLike) -> None:
        Path(path).write_text(json.dumps(to_dict(self), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> "PipelineConfig":
        """Read a pipeline configuration (format/version checked, unknown keys refused).

        Raises
        ------
        FileFormatError, ConfigError
        """
        data = read_versioned(path, FORMAT, VERSION, "pipeline configuration")
        return from_dict(cls, data, where=str(path))
