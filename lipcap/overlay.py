"""Draw extracted (and true) contours on frames, for videos and contact sheets."""
from __future__ import annotations

import cv2
import numpy as np

EXTRACTED = (255, 200, 0)  # BGR: cyan-blue
TRUTH = (0, 220, 0)  # BGR: green


def draw_contour(image: np.ndarray, contour: np.ndarray, colour, scale: int = 1, closed: bool = True) -> None:
    """Draw an (N, 2) pixel-coordinate contour (pixel centres at integers) into ``image``
    that is ``scale`` times the contour's frame, anti-aliased, with sub-pixel placement."""
    shift = 4
    # Pixel centre (x, y) of the original frame maps to (x + 0.5) * scale - 0.5 in the enlarged one.
    pts = np.round(((np.asarray(contour) + 0.5) * scale - 0.5) * (1 << shift)).astype(np.int32)
    cv2.polylines(image, [pts.reshape(-1, 1, 2)], closed, colour, 1, cv2.LINE_AA, shift=shift)


def overlay(image: np.ndarray, contour: np.ndarray | None, truth: np.ndarray | None = None,
            scale: int = 2, label: str | None = None) -> np.ndarray:
    """An enlarged copy of a BGR frame with the contour (and the truth) drawn."""
    big = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    if truth is not None:
        draw_contour(big, truth, TRUTH, scale)
    if contour is not None:
        draw_contour(big, contour, EXTRACTED, scale)
        cv2.circle(big, tuple(int(v) for v in (contour[0] + 0.5) * scale), 3, (0, 0, 255), -1)
    if label:
        cv2.putText(big, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return big
