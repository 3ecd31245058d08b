"""Follow slow lighting changes (projector light crossing the face) without recalibrating.

Lip thresholds are a box in HSI space learned under one light. A brighter or
dimmer, warmer or cooler light moves every pixel, lips and skin alike, by a
per-channel gain. The skin just around the mouth is a reference that is always
in view: at calibration its colour is recorded (:class:`LightingReference`),
and at run time the gain that brings today's skin back to it is estimated on
each frame, smoothed over time, and applied to the ROI's pixels before the
threshold lookup. Applying gains ``g`` to the pixels and testing the fixed box
is the same as testing the raw pixels against the box moved by ``1/g``: the
thresholds adapt, within the bounds (``gain_min``, ``gain_max``) that
calibration found the adapted box still separates lips from skin.

Coordinates: crops are ROI images ``(h, w, 3)`` uint8 BGR, row 0 at the top.
The *skin band* is the ROI's outer strips, ``band = (left, top, right, bottom)``
pixels wide, which held no lip pixel in any calibration frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import cv2
import numpy as np

from lipcap.errors import InputArrayError

# Gains this close to 1 leave the pixels untouched: re-quantising a frame for a
# 1 % change costs accuracy and buys nothing.
DEADBAND = 0.015


@dataclass(frozen=True)
class LightingReference:
    """The calibration light, as the colour of the skin band, and how far adaptation may go.

    Attributes
    ----------
    skin_bgr : (3,) floats
        Median B, G, R of the skin band over the calibration frames.
    band : (left, top, right, bottom) ints
        Skin band widths in pixels (see the module docstring).
    gain_min, gain_max : float
        Range of per-channel correction gains in which the adapted thresholds
        still found the calibration lips (IoU within 0.05 of unlit); gains
        outside are clipped and the frame is reported as "light out of range".
    raw_range : (low, high) floats
        For information: the light changes (uniform gains) the box alone
        tolerated at calibration, without adaptation.
    """

    skin_bgr: tuple[float, float, float]
    band: tuple[int, int, int, int]
    gain_min: float = 0.5
    gain_max: float = 2.0
    raw_range: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self) -> None:
        if any(not (math.isfinite(v) and 0 < v <= 255) for v in self.skin_bgr):
            raise ValueError(f"skin_bgr must be three values in (0, 255], got {self.skin_bgr}")
        if any(b < 0 for b in self.band) or not any(self.band):
            raise ValueError(f"band widths must be >= 0 and not all 0, got {self.band}")
        if not (0 < self.gain_min <= 1.0 <= self.gain_max):
            raise ValueError(f"need 0 < gain_min <= 1 <= gain_max, got {self.gain_min}, {self.gain_max}")


def band_mask(shape: tuple[int, int], band: Sequence[int]) -> np.ndarray:
    """Boolean (h, w) mask of the skin band strips ``band = (left, top, right, bottom)``."""
    h, w = shape
    left, top, right, bottom = (int(b) for b in band)
    m = np.zeros((h, w), bool)
    m[:, :left] = True
    m[:top, :] = True
    if right:
        m[:, w - right :] = True
    if bottom:
        m[h - bottom :, :] = True
    return m


def apply_gains(crop: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """``crop`` with channel k multiplied by ``gains[k]`` (rounded to nearest, clipped to 0..255).

    Parameters
    ----------
    crop : ndarray, shape (h, w, 3), uint8 BGR
    gains : ndarray, shape (3,)
    """
    return cv2.transform(crop, np.diag(np.asarray(gains, np.float64)))


def channel_medians(pixels: np.ndarray) -> np.ndarray:
    """Per-channel medians of uint8 pixels by counting (no sort), equal to ``np.median(axis=0)``.

    Parameters
    ----------
    pixels : ndarray, shape (n, 3), uint8

    Returns
    -------
    ndarray, shape (3,), float64
    """
    n = pixels.shape[0]
    if n == 0:
        raise InputArrayError("no pixels to take a median of")
    out = np.empty(3)
    for k in range(3):
        c = np.cumsum(np.bincount(pixels[:, k], minlength=256))
        lo, hi = np.searchsorted(c, [(n - 1) // 2 + 1, n // 2 + 1])  # the two middle order statistics
        out[k] = 0.5 * (lo + hi)
    return out


def band_samples(shape: tuple[int, int], band: Sequence[int], target: int = 2000) -> list:
    """Strided slices over the band strips that hold about ``target`` pixels (cheap views).

    The strips do not overlap: left and right span all rows, top and bottom the columns between.
    """
    h, w = shape
    left, top, right, bottom = (int(b) for b in band)
    area = h * (left + right) + (w - left - right) * (top + bottom)
    step = max(1, int(round(math.sqrt(max(area, 1) / target))))
    rows, inner = slice(0, h, step), slice(left, w - right, step)
    parts = [(rows, slice(0, left, step)), (rows, slice(w - right, w, step)) if right else None,
             (slice(0, top, step), inner), (slice(h - bottom, h, step), inner) if bottom else None]
    return [p for p in parts if p is not None]


def skin_band_widths(roi_shape: tuple[int, int], masks: Sequence[np.ndarray], guard: int = 3) -> tuple[int, int, int, int]:
    """Band widths that stay ``guard`` pixels clear of every calibration lip mask.

    Parameters
    ----------
    roi_shape : (h, w)
    masks : sequence of (h, w) bool
        Lip masks cropped to the ROI.
    """
    h, w = roi_shape
    union = np.zeros((h, w), bool)
    for m in masks:
        union |= m
    ys, xs = np.nonzero(union)
    if ys.size == 0:
        return (w // 4, h // 4, w // 4, h // 4)
    return (max(0, int(xs.min()) - guard), max(0, int(ys.min()) - guard),
            max(0, w - 1 - int(xs.max()) - guard), max(0, h - 1 - int(ys.max()) - guard))


class LightingAdapter:
    """Per-frame correction gains from the skin band, smoothed in time and bounded.

    Parameters
    ----------
    reference : LightingReference
    time_constant_s : float
        Exponential smoothing of the gains (in log space); 0 = this frame's
        estimate alone. Frames without a timestamp are not smoothed either.
    """

    def __init__(self, reference: LightingReference, time_constant_s: float = 0.1) -> None:
        if time_constant_s < 0:
            raise ValueError("time_constant_s must be >= 0")
        self.reference = reference
        self.tau = time_constant_s
        self._log_ref = np.log(np.asarray(reference.skin_bgr, np.float64))
        self._lo, self._hi = math.log(reference.gain_min), math.log(reference.gain_max)
        self._state: Optional[np.ndarray] = None
        self._t: Optional[float] = None
        self._band: Optional[list] = None  # strided (rows, cols) slices of the band
        self._band_shape: Optional[tuple[int, int]] = None
        self.gains = np.ones(3)
        self.limited = False  # the light is beyond what calibration showed the box can follow

    def reset(self) -> None:
        self._state = self._t = None
        self.gains = np.ones(3)
        self.limited = False

    def __call__(self, crop: np.ndarray, t: Optional[float] = None) -> np.ndarray:
        """The crop under the calibration light (``crop`` itself when no correction is needed).

        Parameters
        ----------
        crop : ndarray, shape (h, w, 3), uint8 BGR
        t : float, optional
            Frame timestamp, seconds; consecutive frames are smoothed.
        """
        if self._band is None or self._band_shape != crop.shape[:2]:
            # A strided sample of the band: the median of ~2 000 skin pixels is steady to a
            # tenth of a level, and this runs on every frame.
            self._band = band_samples(crop.shape[:2], self.reference.band)
            self._band_shape = crop.shape[:2]
        pixels = np.concatenate([crop[r, c].reshape(-1, 3) for r, c in self._band])
        if pixels.size == 0:
            raise InputArrayError("the skin band holds no pixel: is the crop the calibration's ROI?")
        est = self._log_ref - np.log(np.maximum(channel_medians(pixels), 1.0))
        if self._state is None or t is None or self._t is None or t <= self._t or self.tau == 0:
            self._state = est
        else:
            a = 1.0 - math.exp(-(t - self._t) / self.tau)
            self._state = self._state + a * (est - self._state)
        self._t = t
        self.limited = bool(np.any(self._state < self._lo) or np.any(self._state > self._hi))
        self.gains = np.exp(np.clip(self._state, self._lo, self._hi))
        if np.all(np.abs(self.gains - 1.0) < DEADBAND):
            return crop
        return apply_gains(crop, self.gains)
