"""Connected-component labelling with the area threshold (paper section 2.2).

Which regions are kept: **every** 8-connected region whose area (pixel count)
is at least ``min_area`` (and at most ``max_area`` when given). An open
mouth's upper and lower lips are separate regions and both count; small
specks of lip-coloured skin are dropped. When no region passes, the result's
``found`` is False and its mask is empty: a frame without lips is a normal
result, not an error.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lipcap.errors import InputArrayError

from . import kernels
from .validate import check_mask

@dataclass(frozen=True)
class Regions:
    """Result of :func:`keep_lip_regions`.

    Attributes
    ----------
    mask : ndarray, shape (H, W), bool
        Pixels of the kept regions.
    bbox : (x0, y0, x1, y1) or None
        Inclusive pixel bounds of the kept regions; None when none was kept.
    areas : tuple of int
        Areas of the kept regions, largest first.
    n_candidates : int
        Number of regions before the area threshold.
    """

    mask: np.ndarray
    bbox: tuple[int, int, int, int] | None
    areas: tuple[int, ...]
    n_candidates: int

    @property
    def found(self) -> bool:
        return self.bbox is not None


def keep_lip_regions(mask: np.ndarray, min_area: int, max_area: int | None = None) -> Regions:
    """Label 8-connected regions of a candidate mask and keep those large enough.

    Parameters
    ----------
    mask : ndarray, shape (H, W), bool or uint8
        Lip-candidate pixels (non-zero = candidate).
    min_area : int
        Smallest region kept, in pixels (>= 1).
    max_area : int, optional
        Largest region kept, in pixels.

    Returns
    -------
    Regions

    Raises
    ------
    InputArrayError
        If ``mask`` is not a non-empty 2-D bool/uint8 array or the areas are invalid.
    """
    check_mask(mask)
    if min_area < 1:
        raise InputArrayError(f"min_area must be >= 1 pixel, got {min_area}")
    if max_area is not None and max_area < min_area:
        raise InputArrayError(f"max_area ({max_area}) is smaller than min_area ({min_area})")
    m8 = mask.view(np.uint8) if mask.dtype == np.bool_ else (mask != 0).view(np.uint8)
    kept = np.zeros(mask.shape, dtype=bool)
    # Label only the candidates' bounding box (nothing outside it can join a region), then one
    # compiled pass gives every region's area and box: OpenCV's statistics pass costs more
    # than the labelling itself.
    bx, by, bw, bh = cv2.boundingRect(m8)
    if bw == 0:
        return Regions(kept, None, (), 0)
    n, labels = cv2.connectedComponentsWithAlgorithm(m8[by : by + bh, bx : bx + bw], 8, cv2.CV_32S,
                                                     cv2.CCL_BBDT)
    areas, boxes = kernels.region_boxes(labels, n)
    keep = areas >= min_area
    keep[0] = False
    if max_area is not None:
        keep &= areas <= max_area
    ids = np.flatnonzero(keep)
    if ids.size == 0:
        return Regions(kept, None, (), int(n - 1))
    b = boxes[ids]
    x0, y0 = int(b[:, 0].min()), int(b[:, 1].min())
    x1, y1 = int(b[:, 2].max()), int(b[:, 3].max())
    kernels.paint_labels(labels, keep, x0, y0, x1, y1, kept[by : by + bh, bx : bx + bw])
    x0, y0, x1, y1 = x0 + bx, y0 + by, x1 + bx, y1 + by
    return Regions(kept, (x0, y0, x1, y1), tuple(sorted(areas[ids].tolist(), reverse=True)), int(n - 1))
