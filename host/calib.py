"""The threshold calibration file: what ``lipcap calibrate thresholds`` writes.

A JSON object::

    {"format": "lipcap.threshold-calibration", "version": 1,
     "thresholds": {"hue_min": …, "hue_max": …, "sat_min": …, "sat_max": …,
                    "int_min": …, "int_max": …},
     "min_area": 150, "max_area": null,
     "lighting": {"skin_bgr": [B, G, R], "band": [l, t, r, b],
                  "gain_min": 0.5, "gain_max": 2.0, "raw_range": [0.8, 1.3]},
     "classifier": {"kind": "lab-gmm", "lip": {…}, "other": {…}, "prior": …,
                    "threshold": 0.5, "smooth_sigma": 1.0},   # or null: the HSI box
     "profiles": {"points": 50, "half": 6, "search": 5, "mean": […], "inv_var": […], …},  # or null
     "shape_prior": {"points": 50, "mean": […], "components": […], "std": […], …},  # or null
     "roi": {"x": …, "y": …, "w": …, "h": …},   # input-frame pixels
     "frame_size": [W, H],
     "mean_iou": 0.91, "n_frames": 15, "source": "…", "lipcap_version": "0.1.0"}

Unknown keys are refused (a typo must not be silently ignored); another
``format`` or ``version`` is a :class:`~lipcap.errors.FileFormatError`.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from typing import Optional

from lipcap import __version__
from lipcap.errors import ConfigError, FileFormatError
from lipcap.typedconfig import from_dict, to_dict
from lipcap.versioned_json import atomic_write, read_versioned

from .classifier import ColourClassifier
from .edge_profiles import EdgeProfiles
from .lighting import LightingReference
from .shape_prior import ShapePrior
from .threshold import HSIThresholds

FORMAT = "lipcap.threshold-calibration"
VERSION = 1


@dataclass(frozen=True)
class Roi:
    """Region of interest ``(x, y, w, h)`` in input-frame pixels."""

    x: int
    y: int
    w: int
    h: int

    def __post_init__(self) -> None:
        if self.x < 0 or self.y < 0 or self.w <= 0 or self.h <= 0:
            raise ValueError(f"ROI must have x, y >= 0 and w, h > 0, got {self}")

    def fits(self, width: int, height: int) -> bool:
        return self.x + self.w <= width and self.y + self.h <= height


@dataclass(frozen=True)
class LipCalibration:
    """Everything the extraction chain needs, tuned on labelled sample frames.

    Attributes
    ----------
    thresholds : HSIThresholds
    min_area, max_area : int, int or None
        Area range (pixels) of the lip regions kept (see :mod:`lipcap.host.regions`).
    roi : Roi
        Where the mouth is in the input frame; extraction looks only there.
    frame_size : (W, H)
        Size of the frames the calibration was made on.
    lighting : LightingReference or None
        Skin colour under the calibration light and the bounds of lighting
        adaptation (:mod:`lipcap.host.lighting`); None in files written before
        adaptation existed, which then run without it.
    classifier : ColourClassifier or None
        The learnt lip colour classifier (:mod:`lipcap.host.classifier`) used in
        place of the HSI box; None: the paper's HSI box (``--classifier hsi-box``,
        and every file written before the classifier existed).
    profiles : EdgeProfiles or None
        What the image looks like across the speaker's outline (:mod:`lipcap.host.edge_profiles`):
        each contour is moved to where it looks so. None: contours as the column scan gives them
        (the HSI box, calibrations where the profiles did not help, files from before).
    shape_prior : ShapePrior or None
        The calibration outlines' shapes up to a similarity (:mod:`lipcap.host.shape_prior`): edge
        columns no such shape explains (a spike of the mask into the chin) take the fitted shape's
        edge. None: the HSI box, fewer than 4 outlined frames, a prior that made the calibration's
        own contours worse, files from before.
    """

    thresholds: HSIThresholds
    min_area: int
    roi: Roi
    frame_size: tuple[int, int]
    max_area: Optional[int] = None
    lighting: Optional[LightingReference] = None
    classifier: Optional[ColourClassifier] = None
    profiles: Optional[EdgeProfiles] = None
    shape_prior: Optional[ShapePrior] = None
    mean_iou: Optional[float] = None
    n_frames: int = 0
    source: str = ""
    lipcap_version: str = __version__
    format: str = FORMAT
    version: int = VERSION

    def __post_init__(self) -> None:
        if self.min_area < 1:
            raise ValueError(f"min_area must be >= 1, got {self.min_area}")
        w, h = self.frame_size
        if w <= 0 or h <= 0:
            raise ValueError(f"frame_size must be positive, got {self.frame_size}")
        if not self.roi.fits(w, h):
            raise ValueError(f"ROI {self.roi} does not fit in the {w}x{h} frame")
        if self.mean_iou is not None and not math.isfinite(self.mean_iou):
            raise ValueError("mean_iou must be finite")

    def save(self, path: str | os.PathLike) -> None:
        """Write the calibration as JSON (atomically: a crash leaves the old file)."""
        atomic_write(path, json.dumps(to_dict(self), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> "LipCalibration":
        """Read a calibration file, checking its format and version first.

        Raises
        ------
        FileFormatError
            If the file is missing, not JSON, of another format or version,
            or its contents are invalid.
        """
        data = read_versioned(path, FORMAT, VERSION, "calibration file",
                              fix="re-run 'lipcap calibrate thresholds'")
        try:
            return from_dict(cls, data, where=str(path))
        except ConfigError as exc:
            raise FileFormatError(str(exc)) from None
