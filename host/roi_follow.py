"""Follow the mouth when the head rig slips: move the ROI, not the calibration.

The calibrated ROI is where the mouth was during calibration. Over hours on the
head the rig slides, and the lips reach the ROI's border: the contour there is
the ROI's edge, not the lip's (:attr:`Extraction.at_roi_edge`). :class:`RoiFollower`
then shifts the ROI (same size) towards the kept lip regions, a few pixels per
frame, inside the frame. It moves only while the lips touch the border, so an
opening mouth (whose bounding box grows downwards) does not drag it around.

This works where the host crops the ROI from the whole frame (the simulated
device, video files); on an OAK the crop runs on the device and would need a
runtime ImageManip configuration, which is not built.

Coordinates: ROIs and frame sizes in input-frame pixels, ``x`` = column, ``y`` = row.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .calib import Roi


@dataclass
class RoiFollower:
    """The current ROI, moved towards the lips while they touch its border.

    Parameters
    ----------
    roi : Roi
        Start: the calibration's ROI.
    frame_size : (W, H)
        The ROI stays inside the frame.
    max_step_px : int
        Largest move per frame along each axis.
    """

    roi: Roi
    frame_size: tuple[int, int]
    max_step_px: int = 4
    moves: int = 0  # frames on which the ROI moved

    def __post_init__(self) -> None:
        if self.max_step_px < 1:
            raise ValueError("max_step_px must be >= 1")
        self.home = self.roi

    def update(self, found: bool, at_edge: bool, mask: np.ndarray) -> Roi:
        """The ROI for the next frame, after one whose kept lip regions are ``mask`` (h, w) bool
        in the current ROI's coordinates."""
        if not (found and at_edge):
            return self.roi
        ys, xs = np.nonzero(mask)
        if xs.size == 0:
            return self.roi
        r = self.roi
        # Centre of the lips' bounding box vs the ROI's centre, in pixels.
        dx = 0.5 * (xs.min() + xs.max()) - 0.5 * (r.w - 1)
        dy = 0.5 * (ys.min() + ys.max()) - 0.5 * (r.h - 1)
        step = np.clip(np.round([dx, dy]), -self.max_step_px, self.max_step_px).astype(int)
        # Where the lips touch a border but are centred (a mouth wider than the ROI), push outwards.
        if step[0] == 0 and (xs.min() == 0) != (xs.max() == r.w - 1):
            step[0] = -1 if xs.min() == 0 else 1
        if step[1] == 0 and (ys.min() == 0) != (ys.max() == r.h - 1):
            step[1] = -1 if ys.min() == 0 else 1
        w, h = self.frame_size
        x = int(np.clip(r.x + step[0], 0, w - r.w))
        y = int(np.clip(r.y + step[1], 0, h - r.h))
        if (x, y) != (r.x, r.y):
            self.roi = Roi(x, y, r.w, r.h)
            self.moves += 1
        return self.roi

    @property
    def offset(self) -> tuple[int, int]:
        """How far the ROI has moved from the calibration's, (dx, dy) pixels."""
        return self.roi.x - self.home.x, self.roi.y - self.home.y
