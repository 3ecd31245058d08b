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

from .validate import check_mask

_MANY_REGIONS = 32  # above this many regions, count areas in one vectorised pass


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
    n, labels = cv2.connectedComponentsWithAlgorithm(m8, 8, cv2.CV_32S, cv2.CCL_BBDT)
    # Counting every region's pixels (OpenCV's statistics pass) costs more than
    # the labelling itself; instead only regions whose bounding box could hold
    # min_area pixels are counted, inside that box. The boxes come from the
    # regions' outer borders (RETR_CCOMP also reports regions inside holes).
    if n - 1 > _MANY_REGIONS:
        return _keep_by_statistics(m8, n, min_area, max_area)
    contours, hierarchy = cv2.findContours(m8, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    kept = np.zeros(mask.shape, dtype=bool)
    kept_areas = []
    x0 = y0 = 1 << 30
    x1 = y1 = -1
    for contour, link in zip(contours, hierarchy[0] if hierarchy is not None else ()):
        if link[3] != -1:  # the border of a hole
            continue
        x, y, w, h = cv2.boundingRect(contour)
        if w * h < min_area:
            continue
        px, py = contour[0, 0]
        box = labels[y : y + h, x : x + w]
        part = box == labels[py, px]
        area = int(np.count_nonzero(part))
        if area < min_area or (max_area is not None and area > max_area):
            continue
        kept[y : y + h, x : x + w] |= part
        kept_areas.append(area)
        x0, y0, x1, y1 = min(x0, x), min(y0, y), max(x1, x + w - 1), max(y1, y + h - 1)
    if not kept_areas:
        return Regions(kept, None, (), int(n - 1))
    return Regions(kept, (x0, y0, x1, y1), tuple(sorted(kept_areas, reverse=True)), int(n - 1))


def _keep_by_statistics(m8, n, min_area, max_area) -> Regions:
    """Area filter from OpenCV's per-region statistics: vectorised, for masks
    with many specks where a loop over the regions would be slow."""
    _, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
        m8, 8, cv2.CV_32S, cv2.CCL_BBDT
    )
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = areas >= min_area
    if max_area is not None:
        keep &= areas <= max_area
    ids = np.flatnonzero(keep) + 1
    kept = np.zeros(m8.shape, dtype=bool)
    if ids.size == 0:
        return Regions(kept, None, (), int(n - 1))
    s = stats[ids]
    x0 = int(s[:, cv2.CC_STAT_LEFT].min())
    y0 = int(s[:, cv2.CC_STAT_TOP].min())
    x1 = int((s[:, cv2.CC_STAT_LEFT] + s[:, cv2.CC_STAT_WIDTH]).max() - 1)
    y1 = int((s[:, cv2.CC_STAT_TOP] + s[:, cv2.CC_STAT_HEIGHT]).max() - 1)
    lut = np.zeros(n, dtype=bool)
    lut[ids] = True
    kept[y0 : y1 + 1, x0 : x1 + 1] = lut[labels[y0 : y1 + 1, x0 : x1 + 1]]
    kept_areas = tuple(sorted((int(a) for a in areas[ids - 1]), reverse=True))
    return Regions(kept, (x0, y0, x1, y1), kept_areas, int(n - 1))
