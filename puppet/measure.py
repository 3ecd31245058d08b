"""Measure the puppet in rendered pixels (for tests and the hardware-in-the-loop checks)."""
from __future__ import annotations

import numpy as np

from .dog import MOUTH, TONGUE


def mouth_opening_px(rgb: np.ndarray, band: int = 5) -> float:
    """Height in pixels of the open mouth (inside colour: cavity or tongue) at the image's centre.

    Parameters
    ----------
    rgb : ndarray, shape (H, W, 3), uint8
        A rendered frame of the dog, RGB, top row first.
    band : int
        Columns either side of the centre averaged.
    """
    h, w = rgb.shape[:2]
    cols = rgb[:, w // 2 - band : w // 2 + band + 1].astype(np.float32)
    inside = np.zeros(cols.shape[:2], bool)
    for colour in (MOUTH, TONGUE):
        ref = np.asarray(colour, np.float32) * 255
        inside |= np.linalg.norm(cols - ref, axis=2) < 40
    return float(inside.sum(axis=0).mean())


def frame_opening_px(path) -> float:
    """:func:`mouth_opening_px` of a frame the display wrote (BGR PNG, status line along the bottom)."""
    import cv2

    from .output import STATUS_BAR_PX

    bgr = cv2.imread(str(path))
    if bgr is None:
        raise FileNotFoundError(f"{path}: not a readable image")
    return mouth_opening_px(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)[:-STATUS_BAR_PX])
