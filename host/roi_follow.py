"""Follow the mouth when the head rig slips: move the ROI, not the calibration.

The calibrated ROI is where the mouth was during calibration. Over hours on the
head the rig slides, and the lips reach the ROI's border: the contour there is
the ROI's edge, not the lip's (:attr:`Extraction.at_roi_edge`). :class:`RoiFollower`
then shifts the ROI (same size) towards the kept lip regions, a few pixels per
frame, inside the frame. It moves only while the lips touch the border, so an
opening mouth (whose bounding box grows downwards) does not drag it around.

Where the host crops the ROI from the whole frame (video files, ``lipcap extract``) the
next frame is simply cut at the new ROI. Where the graph crops (an OAK, and the simulated
device in ``lipcap run``) the new ROI goes to the ImageManip as a runtime configuration and
each frame says where its crop started (:attr:`lipcap.hil_sim.sim_device.DeviceFrame.crop_origin`):
frames already on their way keep their old crop, so each step is taken from the ROI the frame
was cut with (``update(..., roi=)``), not from the last one asked for; the graph crops on even
pixels (``multiple=2``).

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
        Largest move per frame along each axis (at least ``multiple``).
    multiple : int
        The ROI's origin stays on multiples of this (2 where an ImageManip crops NV12): the lips'
        offset is rounded to a multiple (an offset under half of one does not move it, so the ROI
        does not rock between two positions), and the push outwards of a mouth wider than the ROI
        is one multiple.
    """

    roi: Roi
    frame_size: tuple[int, int]
    max_step_px: int = 4
    moves: int = 0  # frames on which the ROI moved
    multiple: int = 1

    def __post_init__(self) -> None:
        if self.max_step_px < max(1, self.multiple):
            raise ValueError(f"max_step_px must be >= 1 and >= multiple, got {self.max_step_px}")
        if self.multiple < 1 or self.roi.x % self.multiple or self.roi.y % self.multiple:
            raise ValueError(f"the ROI's origin must be a multiple of {self.multiple}, got {self.roi}")
        self.home = self.roi

    def update(self, found: bool, at_edge: bool, mask: np.ndarray, roi: Roi | None = None) -> Roi:
        """The ROI for the next frame, after one whose kept lip regions are ``mask`` (h, w) bool
        in the coordinates of ``roi`` (default: the current ROI; a graph's frame gives the one it
        was cut with)."""
        if not (found and at_edge):
            return self.roi
        ys, xs = np.nonzero(mask)
        if xs.size == 0:
            return self.roi
        r = self.roi if roi is None else roi
        # Centre of the lips' bounding box vs the ROI's centre, in pixels.
        dx = 0.5 * (xs.min() + xs.max()) - 0.5 * (r.w - 1)
        dy = 0.5 * (ys.min() + ys.max()) - 0.5 * (r.h - 1)
        q = self.multiple
        step = np.clip(np.round(np.array([dx, dy]) / q) * q, -self.max_step_px, self.max_step_px).astype(int)
        step -= step % q * np.sign(step)  # clipped to max_step_px: back onto a multiple (towards 0)
        # Where the lips touch a border but are centred (a mouth wider than the ROI), push outwards.
        if step[0] == 0 and (xs.min() == 0) != (xs.max() == r.w - 1):
            step[0] = -q if xs.min() == 0 else q
        if step[1] == 0 and (ys.min() == 0) != (ys.max() == r.h - 1):
            step[1] = -q if ys.min() == 0 else q
        w, h = self.frame_size
        # From the frame's ROI where it moves; an axis it does not move keeps the ROI asked for
        # (a frame cut before that move must not undo it). On multiples of q, inside the frame.
        x = self.roi.x if step[0] == 0 else int(np.clip((r.x + step[0]) // q * q, 0, (w - r.w) // q * q))
        y = self.roi.y if step[1] == 0 else int(np.clip((r.y + step[1]) // q * q, 0, (h - r.h) // q * q))
        if (x, y) != (self.roi.x, self.roi.y):
            self.roi = Roi(x, y, r.w, r.h)
            self.moves += 1
        return self.roi

    @property
    def offset(self) -> tuple[int, int]:
        """How far the ROI has moved from the calibration's, (dx, dy) pixels."""
        return self.roi.x - self.home.x, self.roi.y - self.home.y
