"""Per-pixel HSI thresholds for lip candidates (paper section 2.2).

Two implementations that give the same mask:

- :func:`threshold_hsi` applies the ranges to an HSI image from
  :func:`lipcap.host.hsi.bgr_to_hsi` (the straightforward reference);
- :func:`lip_mask` is the fast path used at camera rate. It never computes
  H, S or I: every condition is rewritten as a linear inequality in R, G, B
  (plus ``min(R, G, B)``), which is exact because

  * ``I in [a, b]``  ⇔  ``3a <= R+G+B <= 3b``;
  * ``S >= s``       ⇔  ``3 min(R,G,B) <= (1 - s)(R+G+B)`` (likewise ``<=``);
  * the paper's arccos hue equals ``atan2(√3 (G-B), 2R-G-B)``, so a hue range
    is an angular sector of the vector ``(2R-G-B, √3 (G-B))``, tested with
    two cross products.

  Grey and black pixels are handled as :mod:`lipcap.host.hsi` defines them.
  The two masks can differ only where a pixel's H, S or I equals a threshold
  to within floating-point rounding.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .validate import check_bgr_image

SQRT3 = math.sqrt(3.0)


@dataclass(frozen=True)
class HSIThresholds:
    """Ranges (inclusive) that a lip pixel's H, S and I must fall in.

    Attributes
    ----------
    hue_min, hue_max : float
        Degrees in [0, 360]. ``hue_min <= hue_max`` selects
        ``[hue_min, hue_max]``; ``hue_min > hue_max`` wraps through 360°,
        selecting ``[hue_min, 360) ∪ [0, hue_max]`` (red lips sit across 0°).
        ``(0, 360)`` accepts every hue.
    sat_min, sat_max : float
        Saturation range within [0, 1].
    int_min, int_max : float
        Intensity range within [0, 255] (``I = (R+G+B)/3``).
    """

    hue_min: float = 0.0
    hue_max: float = 360.0
    sat_min: float = 0.0
    sat_max: float = 1.0
    int_min: float = 0.0
    int_max: float = 255.0

    def __post_init__(self) -> None:
        for name in ("hue_min", "hue_max"):
            v = getattr(self, name)
            if not (0.0 <= v <= 360.0) or math.isnan(v):
                raise ValueError(f"{name} must be within [0, 360] degrees, got {v}")
        for lo, hi, top in (("sat_min", "sat_max", 1.0), ("int_min", "int_max", 255.0)):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (0.0 <= a <= top and 0.0 <= b <= top):
                raise ValueError(f"{lo}/{hi} must be within [0, {top}], got {a}, {b}")
            if a > b:
                raise ValueError(f"{lo} ({a}) is greater than {hi} ({b})")

    @property
    def hue_is_full(self) -> bool:
        """True when the hue range accepts every angle."""
        return self.hue_min == 0.0 and self.hue_max == 360.0

    def hue_width(self) -> float:
        """Angular width of the hue range in degrees (0 … 360)."""
        if self.hue_is_full:
            return 360.0
        return (self.hue_max - self.hue_min) % 360.0 if self.hue_min != self.hue_max else 0.0

    def hue_contains(self, h: np.ndarray | float) -> np.ndarray:
        """Whether hue(s) ``h`` (degrees in [0, 360)) lie in the hue range."""
        h = np.asarray(h)
        if self.hue_is_full:
            return np.ones(h.shape, dtype=bool)
        if self.hue_min <= self.hue_max:
            return (h >= self.hue_min) & (h <= self.hue_max)
        return (h >= self.hue_min) | (h <= self.hue_max)


def threshold_hsi(hsi: np.ndarray, thr: HSIThresholds) -> np.ndarray:
    """Reference threshold of an HSI image.

    Parameters
    ----------
    hsi : ndarray, shape (H, W, 3), float
        Output of :func:`lipcap.host.hsi.bgr_to_hsi`.
    thr : HSIThresholds

    Returns
    -------
    mask : ndarray, shape (H, W), bool
        True where the pixel is a lip candidate.
    """
    h, s, i = hsi[..., 0], hsi[..., 1], hsi[..., 2]
    return (
        thr.hue_contains(h)
        & (s >= thr.sat_min)
        & (s <= thr.sat_max)
        & (i >= thr.int_min)
        & (i <= thr.int_max)
    )


def _hue_half_planes(thr: HSIThresholds) -> tuple[tuple[float, float], tuple[float, float]]:
    """Coefficients ``(kx, ky)`` of the two cross products ``kx·x + ky·(G-B) >= 0``
    bounding the hue sector, with ``x = 2R-G-B`` (the vector is ``(x, √3 (G-B))``)."""
    a0, a1 = math.radians(thr.hue_min), math.radians(thr.hue_max)
    # cross(u0, v) >= 0: v lies counter-clockwise of the sector's start u0
    k0 = (-math.sin(a0), SQRT3 * math.cos(a0))
    # cross(v, u1) >= 0: v lies clockwise of the sector's end u1
    k1 = (math.sin(a1), -SQRT3 * math.cos(a1))
    return k0, k1


def lip_mask(image: np.ndarray, thr: HSIThresholds) -> np.ndarray:
    """Fast lip-candidate mask of a BGR image (same result as the HSI reference).

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR image.
    thr : HSIThresholds

    Returns
    -------
    mask : ndarray, shape (H, W), bool

    Raises
    ------
    InputArrayError
        If ``image`` is not a non-empty (H, W, 3) uint8 array.
    """
    check_bgr_image(image)
    # cv2.split de-interleaves far faster than strided numpy views.
    b8, g8, r8 = cv2.split(np.ascontiguousarray(image))
    f32 = np.float32
    b, g, r = b8.astype(f32), g8.astype(f32), r8.astype(f32)
    total = b + g + r
    mask = (total >= f32(3.0 * thr.int_min)) & (total <= f32(3.0 * thr.int_max))
    if thr.sat_min > 0.0 or thr.sat_max < 1.0:
        mn3 = np.minimum(np.minimum(b, g), r)
        mn3 *= f32(3.0)
        if thr.sat_min > 0.0:
            mask &= mn3 <= f32(1.0 - thr.sat_min) * total
            if thr.int_min <= 0.0:
                mask &= total > 0  # black has S = 0 by definition
        if thr.sat_max < 1.0:
            mask &= mn3 >= f32(1.0 - thr.sat_max) * total
    if not thr.hue_is_full:
        (kx0, ky0), (kx1, ky1) = _hue_half_planes(thr)
        x = r * f32(3.0) - total
        y = g - b
        p0 = x * f32(kx0) + y * f32(ky0) >= 0
        p1 = x * f32(kx1) + y * f32(ky1) >= 0
        mask &= (p0 & p1) if thr.hue_width() <= 180.0 else (p0 | p1)
        if thr.sat_min <= 0.0 and not bool(thr.hue_contains(0.0)):
            mask &= (x != 0) | (y != 0)  # grey has H = 0 by definition
    return mask


class ThresholdLUT:
    """The same mask as :func:`lip_mask`, by table lookup: 16 MiB, one byte per colour.

    Building evaluates :func:`lip_mask` once on all 2²⁴ colours (under a
    second); afterwards a frame costs a channel pad, a mask and one gather,
    about a third of the arithmetic path. Used at camera rate, where the
    thresholds change rarely.

    Parameters
    ----------
    thr : HSIThresholds
    """

    _CHUNK = 1 << 20  # colours per build step (bounds the temporaries to ~30 MB)

    def __init__(self, thr: HSIThresholds) -> None:
        if not np.little_endian:  # the pixel-as-uint32 code below relies on it
            raise RuntimeError("ThresholdLUT needs a little-endian machine; use lip_mask instead")
        self.thresholds = thr
        table = np.empty(1 << 24, dtype=np.uint8)
        for start in range(0, 1 << 24, self._CHUNK):
            code = np.arange(start, start + self._CHUNK, dtype=np.uint32)
            # Code layout matches a little-endian BGRA pixel read as uint32: B | G<<8 | R<<16.
            bgr = np.stack([code & 0xFF, (code >> 8) & 0xFF, (code >> 16) & 0xFF], axis=-1)
            colours = bgr.astype(np.uint8).reshape(1024, 1024, 3)
            table[start : start + self._CHUNK] = lip_mask(colours, thr).ravel()
        self._table = table

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """Lip-candidate mask of a BGR image.

        Parameters
        ----------
        image : ndarray, shape (H, W, 3), uint8

        Returns
        -------
        mask : ndarray, shape (H, W), bool
        """
        check_bgr_image(image)
        code = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2BGRA).view(np.uint32)[..., 0]
        np.bitwise_and(code, 0xFFFFFF, out=code)
        return np.take(self._table, code).view(np.bool_)
