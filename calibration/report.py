"""A contact sheet of calibration frames: true mask (green) vs calibrated mask (red)."""
from __future__ import annotations

import os
from typing import Sequence

import cv2
import numpy as np

from lipcap.host.calib import LipCalibration
from lipcap.host.regions import keep_lip_regions
from lipcap.host.threshold import lip_mask

from .thresholds import LabelledFrame


def _outline(canvas: np.ndarray, mask: np.ndarray, colour: tuple[int, int, int], scale: int) -> None:
    big = cv2.resize(mask.astype(np.uint8), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(big, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(canvas, contours, -1, colour, 1, cv2.LINE_AA)


def calibration_sheet(
    frames: Sequence[LabelledFrame],
    calib: LipCalibration,
    ious: Sequence[float],
    path: str | os.PathLike,
    columns: int = 4,
    max_frames: int = 16,
    mask_label: str = "hand-made mask",
    confidence: dict[str, float] | None = None,
) -> None:
    """Write a PNG: each frame's ROI, enlarged, with both mask outlines, its IoU and (for automatic
    masks) the mask's confidence."""
    roi = calib.roi
    scale = max(1, int(round(240 / max(roi.h, 1))))
    tiles = []
    for f, v in list(zip(frames, ious))[:max_frames]:
        crop = f.image[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w]
        truth = f.mask[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w]
        found = keep_lip_regions(lip_mask(crop, calib.thresholds), calib.min_area, calib.max_area).mask
        tile = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        _outline(tile, truth, (0, 220, 0), scale)
        _outline(tile, found, (0, 0, 255), scale)
        text = f"{f.name}  IoU {v:.3f}"
        if confidence is not None and f.name in confidence:
            text += f"  conf {confidence[f.name]:.2f}"
        cv2.putText(tile, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    blank = np.zeros_like(tiles[0])
    while len(tiles) % columns:
        tiles.append(blank)
    rows = [np.hstack(tiles[i : i + columns]) for i in range(0, len(tiles), columns)]
    sheet = np.vstack(rows)
    legend = np.full((28, sheet.shape[1], 3), 32, np.uint8)
    cv2.putText(legend, f"green: {mask_label}   red: calibrated thresholds + area filter",
                (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    if not cv2.imwrite(str(path), np.vstack([legend, sheet])):
        raise OSError(f"could not write {path}")
