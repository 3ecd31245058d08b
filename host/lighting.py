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
import warnings
from dataclasses import dataclass
from typing import Optional, Sequence

import cv2
import numpy as np

from lipcap.errors import InputArrayError

from . import band_kernels as kernels
from .kernels import strided_medians
from .band_light import across_profile, band_weights, light_direction, scan_direction, upsample_cells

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
    skin_poly : 18 floats, or empty
        The calibration's skin over the ROI for the local correction: per channel B, G, R
        the coefficients of ``1, x, y, x², xy, y²`` (x, y normalised to [-1, 1] over the
        ROI). Empty (files written before the local correction): uniform ``skin_bgr``.
    local_residual_max : float
        Largest fit residual of the local correction (90th percentile of the skin samples'
        distance from the fitted field, levels) it accepts; beyond it the light has edges
        sharper than its grid and the frame is flagged uncorrectable. 0: not checked.
    local_mix_max : float
        Strongest mix of light towards a colour (the local correction's estimate with its
        default model at calibration, a lower bound) after which the corrected lips were still
        found at calibration (mean IoU within 0.15 of plain light, on its frames a third lit
        towards yellow, green and white); beyond it the frame is flagged uncorrectable. 0: not
        checked (older files). Files written before the band model hold the offset model's
        bound (~0.55 on the synthetic speaker, against ~0.8 now): recalibrate.
    local_mix_model : str
        The local model whose estimate ``local_mix_max`` is ("band"); empty in files written
        before the band model, whose bound is the offset model's estimate: the band model does
        not compare its own estimate with that bound (it warns once: recalibrate).
    """

    skin_bgr: tuple[float, float, float]
    band: tuple[int, int, int, int]
    gain_min: float = 0.5
    gain_max: float = 2.0
    raw_range: tuple[float, float] = (1.0, 1.0)
    skin_poly: tuple[float, ...] = ()
    local_residual_max: float = 0.0
    local_mix_max: float = 0.0
    local_mix_model: str = ""

    def __post_init__(self) -> None:
        if any(not (math.isfinite(v) and 0 < v <= 255) for v in self.skin_bgr):
            raise ValueError(f"skin_bgr must be three values in (0, 255], got {self.skin_bgr}")
        if any(b < 0 for b in self.band) or not any(self.band):
            raise ValueError(f"band widths must be >= 0 and not all 0, got {self.band}")
        if self.skin_poly and (len(self.skin_poly) != 18 or not all(math.isfinite(v) for v in self.skin_poly)):
            raise ValueError(f"skin_poly must be 18 finite numbers (or empty), got {len(self.skin_poly)}")
        if not (math.isfinite(self.local_residual_max) and self.local_residual_max >= 0):
            raise ValueError(f"local_residual_max must be >= 0, got {self.local_residual_max}")
        if not 0.0 <= self.local_mix_max < 1.0:
            raise ValueError(f"local_mix_max must be in [0, 1), got {self.local_mix_max}")
        if self.local_mix_model not in ("", *LOCAL_MODELS):
            raise ValueError(f"local_mix_model must be one of {', '.join(LOCAL_MODELS)} (or empty), "
                             f"got {self.local_mix_model!r}")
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
        self._log_ref = [math.log(float(v)) for v in reference.skin_bgr]
        self._lo, self._hi = math.log(reference.gain_min), math.log(reference.gain_max)
        self._state: Optional[list] = None  # log gains B, G, R, smoothed
        self._t: Optional[float] = None
        self._band: Optional[np.ndarray] = None  # (P, 6) strided boxes of the band (kernels.strided_medians)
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
            shape = crop.shape[:2]
            self._band = np.array([[*r.indices(shape[0]), *c.indices(shape[1])]
                                   for r, c in band_samples(shape, self.reference.band)], np.int64).reshape(-1, 6)
            self._band_shape = shape
        medians, n = strided_medians(crop, self._band)  # counting, no gather or sort
        if n == 0:
            raise InputArrayError("the skin band holds no pixel: is the crop the calibration's ROI?")
        # Three numbers: plain floats, not array calls (this runs on every frame).
        est = [ref - math.log(max(float(m), 1.0)) for ref, m in zip(self._log_ref, medians)]
        if self._state is None or t is None or self._t is None or t <= self._t or self.tau == 0:
            state = est
        else:
            a = 1.0 - math.exp(-(t - self._t) / self.tau)
            state = [s + a * (e - s) for s, e in zip(self._state, est)]
        self._state, self._t = state, t
        lo, hi = self._lo, self._hi
        self.limited = any(v < lo or v > hi for v in state)
        gains = [math.exp(min(max(v, lo), hi)) for v in state]
        self.gains = np.array(gains)
        if all(abs(g - 1.0) < DEADBAND for g in gains):
            return crop
        return apply_gains(crop, self.gains)


# --- Lighting that varies across the ROI ---------------------------------------------------------
#
# A projector band lights one mouth corner and not the other: no single gain brings both back.
# The local correction measures the skin colour on a coarse grid of cells over the ROI (skin =
# pixels outside the previous frame's dilated mouth, or the band strips) and compares it with the
# calibration's skin there. Models of the change (``model``):
#
# - "band" (default, lipcap.host.band_light): light mixed towards ONE colour C for the whole frame
#   by a weight w(x, y) over the frame's uniform light g, out = (1 - w)·g⊙in + w·C (the fault's
#   own model, and a projector's): C and g (6 unknowns) and w per cell fitted over the skin cells
#   by least squares, C averaged over the frames that showed the band; w per skin sample, its
#   profile across the light's direction for every pixel (mouth included); undone exactly,
#   in = (out - w·C) / (1 - w), which restores the lips' contrast.
# - "offset": the skin's change per cell (mouth cells filled from their neighbours) subtracted.
# - "gain": a per-channel gain per cell.
# - "mix": w per cell from the change alone (C per cell unknown: w the smallest weight that makes
#   C displayable), then the same inverse per cell: noise in a cell's change becomes its C.

#: Side of a grid cell, pixels (a band edge ~25 px wide is followed within ~2 levels).
CELL_PX = 12
#: Samples per cell side (cells are sampled on a stride of CELL_PX / CELL_SAMPLES).
CELL_SAMPLES = 4
#: A cell needs this share of its samples on skin to be measured.
CELL_MIN_SHARE = 0.3
#: The local field is used only where it departs from the calibration skin by more than this
#: (levels, after the global gains), the skin's own variation included.
LOCAL_DEADBAND = 14.0
#: Pixels around the previous frame's mouth left out of the skin samples.
MOUTH_GUARD_PX = 6
LOCAL_MODELS = ("band", "offset", "gain", "mix")
#: The "band" model's light colour is averaged over the frames that showed it (time constant, s),
#: and forgotten after this long without a band.
BAND_COLOUR_TAU_S = 1.0
BAND_MEMORY_S = 30.0
#: Weight (per cell) of what the band's profile does not explain taken as the skin's own scatter.
REST_SHRINK = 0.02
#: Weights below this leave a pixel as it is (0.005 moves a pixel by a level at most).
UNMIX_FLOOR = 0.005


def quad_basis(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Quadratic monomials ``1, x, y, x², xy, y²`` of normalised coordinates, shape (..., 6)."""
    return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1)


def cell_centres(shape: tuple[int, int], cell: int = CELL_PX) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``(xs, ys)`` of the grid cells covering an ``(h, w)`` crop, normalised to [-1, 1]."""
    h, w = shape
    cx, cy = -(-w // cell), -(-h // cell)
    xs = (np.arange(cx) * cell + 0.5 * (cell - 1)) / max(w - 1, 1) * 2 - 1
    ys = (np.arange(cy) * cell + 0.5 * (cell - 1)) / max(h - 1, 1) * 2 - 1
    return xs, ys


def cell_means(sub: np.ndarray, skin: np.ndarray, cells: tuple[int, int],
               samples: int = CELL_SAMPLES) -> np.ndarray:
    """Mean colour of the skin samples in each grid cell.

    Parameters
    ----------
    sub : ndarray, shape (sh, sw, 3), uint8 BGR
        The crop sampled on the cell grid's stride (``crop[s//2::s, s//2::s]``).
    skin : ndarray, shape (sh, sw), bool
        Which samples are skin.
    cells : (cy, cx)
        The grid, with ``cy * samples >= sh`` and ``cx * samples >= sw``.
    samples : int
        Samples per cell side.

    Returns
    -------
    ndarray, shape (cy, cx, 3), float32
        Per-cell mean B, G, R of the skin samples; NaN where fewer than
        ``CELL_MIN_SHARE`` of the cell's samples are skin.
    """
    sh, sw = sub.shape[:2]
    cy, cx = cells
    ok = np.zeros((cy * samples, cx * samples), np.float32)
    ok[:sh, :sw] = skin
    vals = np.zeros((cy * samples, cx * samples, 3), np.float32)
    vals[:sh, :sw] = sub
    vals *= ok[..., None]
    # Box sums over each cell (INTER_AREA averages whole cells exactly at an integer ratio).
    total = cv2.resize(vals, (cx, cy), interpolation=cv2.INTER_AREA)
    share = cv2.resize(ok, (cx, cy), interpolation=cv2.INTER_AREA)
    out = total / np.maximum(share, 1e-6)[..., None]
    out[share < CELL_MIN_SHARE] = np.nan
    return out


def cell_average(values: np.ndarray, ok: np.ndarray, cells: tuple[int, int],
                 samples: int = CELL_SAMPLES) -> np.ndarray:
    """Mean of a per-sample quantity over each cell's ``ok`` samples (as :func:`cell_means`).

    Parameters
    ----------
    values : ndarray, shape (sh, sw), float
    ok : ndarray, shape (sh, sw), bool
    cells : (cy, cx)

    Returns
    -------
    ndarray, shape (cy, cx), float32; NaN where under ``CELL_MIN_SHARE`` of a cell's samples are ok.
    """
    sh, sw = values.shape
    cy, cx = cells
    k = np.zeros((cy * samples, cx * samples), np.float32)
    k[:sh, :sw] = ok
    v = np.zeros((cy * samples, cx * samples), np.float32)
    v[:sh, :sw] = values
    v *= k
    total = cv2.resize(v, (cx, cy), interpolation=cv2.INTER_AREA)
    share = cv2.resize(k, (cx, cy), interpolation=cv2.INTER_AREA)
    out = total / np.maximum(share, 1e-6)
    out[share < CELL_MIN_SHARE] = np.nan
    return out


def fill_cells(values: np.ndarray) -> np.ndarray:
    """NaN cells filled from their measured neighbours (normalised Gaussian convolution, widening).

    Parameters
    ----------
    values : ndarray, shape (cy, cx, k), float32, NaN where unmeasured (k channels, 1 … 4)

    Returns
    -------
    ndarray, shape (cy, cx, k), float32 (measured cells unchanged)
    """
    known = np.isfinite(values[..., 0])
    if known.all() or not known.any():
        return values
    out = values.copy()
    num = np.where(known[..., None], values, 0).astype(np.float32)
    den = known.astype(np.float32)
    for sigma in (1.0, 2.0, 4.0, 8.0):
        n = cv2.GaussianBlur(num, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE).reshape(num.shape)
        d = cv2.GaussianBlur(den, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
        hole = ~np.isfinite(out[..., 0]) & (d > 1e-3)
        out[hole] = n[hole] / d[hole][:, None]
        if np.isfinite(out[..., 0]).all():
            break
    return out


def mix_weight(d: np.ndarray, skin: np.ndarray, noise: float = 6.0) -> np.ndarray:
    """The smallest weight ``w`` (cy, cx) by which mixing the skin towards a displayable colour
    gives the change ``d`` (cy, cx, 3): a lower bound of the light's mix, exact for light with a
    channel at full scale (saturated or white) and for dimming.

    The weight comes from the change less ``noise`` levels (the skin's own variation: a few levels
    in a channel with little headroom, skin R ~180, would otherwise read as a strong mix).
    """
    shrunk = np.sign(d) * np.maximum(np.abs(d) - noise, 0.0)
    up = shrunk / np.maximum(255.0 - skin, 1.0)  # towards a brighter colour: C reaches 255 in some channel
    down = -shrunk / np.maximum(skin, 1.0)  # towards a darker one: C reaches 0
    return np.clip(np.maximum(up, down).max(axis=-1), 0.0, 0.95)


def mix_correction(d: np.ndarray, skin: np.ndarray, model: str = "mix",
                   noise: float = 6.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-cell gain ``G`` and offset ``B`` with ``in = G·out + B``, from the skin's change ``d``.

    Parameters
    ----------
    d : ndarray, shape (cy, cx, 3)
        Today's skin minus the calibration's, per cell (B, G, R levels).
    skin : ndarray, shape (cy, cx, 3)
        The calibration's skin colour per cell.
    model : "mix", "gain" or "offset"
        ``mix``: light mixed towards a colour by the smallest weight that makes the colour
        displayable (see the section comment); ``gain``: a per-channel gain; ``offset``: an
        added colour.
    noise : float
        Levels of ``d`` taken as the skin's own variation when the mix weight is estimated.

    Returns
    -------
    G : ndarray, shape (cy, cx, 3), or None for ``offset`` (a gain of 1)
    B : ndarray, shape (cy, cx, 3)
    w : ndarray, shape (cy, cx)
        The light's mix weight as :func:`mix_weight` estimates it (for every model).
    """
    if model not in LOCAL_MODELS:
        raise ValueError(f"model must be one of {LOCAL_MODELS}, got {model!r}")
    w = mix_weight(d, skin, noise)
    if model == "offset":
        return None, -d, w
    if model == "gain":
        g = skin / np.maximum(skin + d, 1.0)
        return g, np.zeros_like(d), w
    g = 1.0 / (1.0 - w)
    return np.repeat(g[..., None], 3, axis=-1), -(w[..., None] * skin + d) * g[..., None], w


@dataclass(frozen=True)
class LocalFit:
    """What the local correction found on one frame (for the extraction's flags and statistics).

    Attributes
    ----------
    active : bool
        The light varied across the ROI beyond the deadband and the crop was corrected.
    uncorrectable : bool
        The light varies across the ROI in a way the correction cannot undo: skin the grid
        cannot follow (a light edge sharper than a cell: fit residual beyond the calibrated
        bound), or a mix beyond the calibrated gain bound.
    peak : float
        Largest variation of the skin's change across the ROI (max - min over cells, the
        largest over B, G, R), levels.
    max_mix : float
        Largest mix weight of the correction.
    residual : float
        90th percentile of the skin samples' distance from the fitted field, levels.
    """

    active: bool = False
    uncorrectable: bool = False
    peak: float = 0.0
    max_mix: float = 0.0
    residual: float = 0.0


class LocalLightingAdapter:
    """Per-frame correction of light that varies across the ROI (see the section comment).

    Parameters
    ----------
    reference : LightingReference
        ``skin_poly`` (the calibration's skin over the ROI) is used when present, else the
        uniform ``skin_bgr``; ``gain_max`` bounds the correction's gain, ``local_residual_max``
        its fit residual.
    model : "band" (default), "offset", "gain" or "mix"
        See the section comment; ``model`` may be changed between frames (``reset()`` after).
    time_constant_s : float
        Exponential smoothing of the per-cell skin change for the offset, gain and mix models
        (0: none). The band moves: a long time constant makes the correction lag it. (The band
        model smooths only the light's colour, ``colour_time_constant_s``.)
    deadband : float
        Levels of skin change below which the crop is left to the global gains.
    """

    def __init__(self, reference: LightingReference, model: str = "band", time_constant_s: float = 0.0,
                 deadband: float = LOCAL_DEADBAND) -> None:
        if model not in LOCAL_MODELS:
            raise ValueError(f"model must be one of {LOCAL_MODELS}, got {model!r}")
        if time_constant_s < 0:
            raise ValueError("time_constant_s must be >= 0")
        self.reference, self.model, self.tau, self.deadband = reference, model, time_constant_s, deadband
        self._warned_bound = False
        # ``lip_test(pixels) -> bool mask``: the extraction's classifier. Samples it calls lip are
        # never taken for skin, whatever the previous frame's mask said (a mouth that moved).
        self.lip_test = None
        self.gains_hint: Optional[np.ndarray] = None  # B, G, R gains the samples are tested under
        self._shape: Optional[tuple[int, int]] = None
        self._d: Optional[np.ndarray] = None
        self._t: Optional[float] = None
        self.colour_time_constant_s = BAND_COLOUR_TAU_S
        self._colour: Optional[tuple[np.ndarray, float]] = None  # the "band" model's colour, weighted sums
        self._g: Optional[np.ndarray] = None
        self.fit = LocalFit()

    def reset(self) -> None:
        self._d = self._t = self._colour = self._g = None
        self.fit = LocalFit()

    def _setup(self, shape: tuple[int, int]) -> None:
        self._shape = shape
        s = CELL_PX // CELL_SAMPLES
        self._skin = reference_skin(self.reference, shape)
        self._cells = self._skin.shape[:2]
        self._strips = band_mask(shape, self.reference.band)[s // 2 :: s, s // 2 :: s]
        h, w = shape
        ys, xs = np.mgrid[s // 2 : h : s, s // 2 : w : s].astype(np.float32)
        self._sample_x, self._sample_y = xs, ys
        self._sample_skin = reference_skin_at(self.reference, shape, xs, ys)
        cy, cx = self._cells
        gy, gx = np.mgrid[0:cy, 0:cx].astype(np.float32) * CELL_PX + 0.5 * (CELL_PX - 1)
        self._cell_x, self._cell_y = gx, gy

    def skin_samples(self, lips: Optional[np.ndarray], seen: Optional[np.ndarray] = None) -> np.ndarray:
        """Which samples of the cell grid are skin: outside the dilated mouth (the lip samples of
        the previous frame's mask and those ``seen`` as lip in this one, with the samples between
        the lips: teeth and mouth cavity), or the band strips when neither shows lips."""
        s = CELL_PX // CELL_SAMPLES
        m = lips[s // 2 :: s, s // 2 :: s] if lips is not None and lips.shape == self._shape else None
        if seen is not None:
            m = seen if m is None else (m | seen)
        if m is None or not m.any():
            return self._strips
        # The mouth: every sample between the top and bottom lip pixel of its column.
        mouth = np.logical_or.accumulate(m, axis=0) & np.logical_or.accumulate(m[::-1], axis=0)[::-1]
        r = -(-MOUTH_GUARD_PX // s)
        mouth = cv2.dilate(mouth.view(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)).view(bool)
        return ~mouth

    def measure(self, crop: np.ndarray, lips: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
        """The skin's change from the calibration per cell, shape (cy, cx, 3), B, G, R levels (NaN
        in cells with too little skin); None when hardly any skin is in view."""
        if self._shape != crop.shape[:2]:
            self._setup(crop.shape[:2])
            self.reset()
        s = CELL_PX // CELL_SAMPLES
        self._sub = sub = np.ascontiguousarray(crop[s // 2 :: s, s // 2 :: s])
        seen = None
        if self.lip_test is not None:
            g = self.gains_hint
            seen = self.lip_test(apply_gains(sub, g) if g is not None and np.any(np.abs(g - 1.0) >= DEADBAND)
                                 else sub)
        self._skin_ok = self.skin_samples(lips, seen)
        med = cell_means(self._sub, self._skin_ok, self._cells)
        if np.isfinite(med[..., 0]).mean() < 0.2:  # hardly any skin in view to measure the light on
            return None
        return med - self._skin  # NaN where a cell holds too little skin (see __call__)

    def residual(self, d: np.ndarray) -> float:
        """Mean distance (levels, mean over B, G, R) of the last measured skin samples from the
        field ``skin + d`` interpolated between cell centres."""
        cy, cx = self._cells
        sub = self._sub
        at = cv2.resize(np.ascontiguousarray(self._skin + d, np.float32), (cx * CELL_SAMPLES, cy * CELL_SAMPLES),
                        interpolation=cv2.INTER_LINEAR)[: sub.shape[0], : sub.shape[1]]
        ok = self._skin_ok.view(np.uint8)
        if not ok.any():
            return float("inf")
        return float(sum(cv2.mean(cv2.absdiff(sub.astype(np.float32), at), mask=ok)[:3]) / 3.0)

    def __call__(self, crop: np.ndarray, t: Optional[float] = None, lips: Optional[np.ndarray] = None) -> np.ndarray:
        """The crop with the light's variation across it undone (``crop`` itself when the light is
        uniform over the ROI: that is the global gains' job).

        Parameters
        ----------
        crop : ndarray, shape (h, w, 3), uint8 BGR
        t : float, optional
            Frame timestamp, seconds (smoothing).
        lips : ndarray, shape (h, w), bool, optional
            The previous frame's lip mask in this crop's coordinates.
        """
        d = self.measure(crop, lips)
        if d is None:  # no skin to measure on (the lips fill the ROI): the global gains alone, as before
            self.fit = LocalFit()
            self._d = None
            return crop
        # Variation across the ROI, per channel, of the change averaged over 3x3 cells (skin
        # texture averages out, a band does not); a uniform change is left to the global gains.
        known = np.isfinite(d[..., 0]).astype(np.float32)
        num = cv2.blur(np.where(known[..., None] > 0, d, 0), (3, 3), borderType=cv2.BORDER_REPLICATE)
        den = cv2.blur(known, (3, 3), borderType=cv2.BORDER_REPLICATE)
        seen = den > 0.3
        smooth = num / np.maximum(den, 1e-6)[..., None]
        flat = smooth[seen]
        spread = float((flat.max(axis=0) - flat.min(axis=0)).max())
        if spread < self.deadband:
            self.fit = LocalFit(peak=spread)
            self._d = None  # the smoothing restarts when the light next varies
            return crop
        if self.model == "band":
            return self._band(crop, d, seen, spread, t)
        d = fill_cells(d + self._skin) - self._skin  # cells of the mouth from the skin around them
        if self._d is not None and t is not None and self._t is not None and t > self._t and self.tau > 0:
            d = self._d + (1.0 - math.exp(-(t - self._t) / self.tau)) * (d - self._d)
        self._d, self._t = d, t
        G, B, w = mix_correction(d, self._skin, self.model)
        # The light's strength judged on the 3x3-averaged change of measured cells (a cell with a
        # few teeth or lip pixels taken for skin must not decide it), less its median over the ROI
        # (a uniform change, e.g. the sequence's own light drift, is the gains' part, not the band's).
        varying = smooth - np.median(flat, axis=0)
        max_mix = float(mix_weight(varying, self._skin)[seen].max())
        residual = self.residual(d)
        ref = self.reference
        uncorrectable = ((self._mix_bound() > 0 and max_mix > self._mix_bound())
                         or (self.model == "mix" and max_mix > 1.0 - 1.0 / ref.gain_max)  # its gain 1/(1-w)
                         or (ref.local_residual_max > 0 and residual > ref.local_residual_max))
        self.fit = LocalFit(True, bool(uncorrectable), spread, max_mix, residual)
        return apply_field(crop, G, B)

    def _mix_bound(self) -> float:
        """The calibrated mix bound if it was measured the way this model measures the mix: the
        band model's own estimate, or the older cell estimate the other models share (files
        written before the band model, ``local_mix_model`` empty); else 0 (not checked)."""
        ref = self.reference
        made_by = ref.local_mix_model or "offset"
        if (made_by == "band") == (self.model == "band"):
            return ref.local_mix_max
        if ref.local_mix_max > 0 and not self._warned_bound:
            warnings.warn(f"the calibration's light-mix bound was measured with the {made_by!r} model, "
                          f"not {self.model!r}: it is not checked (recalibrate, or correct with the {made_by!r} model)",
                          stacklevel=3)
            self._warned_bound = True
        return 0.0

    def _band(self, crop: np.ndarray, d: np.ndarray, seen: np.ndarray, spread: float,
              t: Optional[float]) -> np.ndarray:
        """The "band" model (:mod:`lipcap.host.band_light`): one colour of light for the frame and
        the uniform gains fitted over the measured cells, the mix weight per skin sample, its
        profile across the light's direction for every pixel, undone exactly,
        ``(out - w·C) / (1 - w)``: the crop under the frame's uniform light, which the global
        gains then take back."""
        known = np.isfinite(d[..., 0])
        s = self._skin[known].astype(np.float64)
        m = d[known] + s
        # The colour is the light's, not the frame's: averaged over the frames in which the band
        # was seen, each by how much it tells (sum of w² |C - g·s|²: hardly at all at the ROI's edge).
        state = self._colour
        recent = state is not None and t is not None and self._t is not None and 0 < t - self._t < BAND_MEMORY_S
        none = np.zeros(3)
        g, C, w = kernels.fit_band(m, s, none, none, False, 4, 0.95)  # band_light.fit_band_light, compiled
        if recent:  # from the colour seen before too: the better fit of the two
            fit = kernels.fit_band(m, s, state[0] / state[1], self._g, True, 4, 0.95)
            if kernels.misfit(m, s, *fit) < kernels.misfit(m, s, g, C, w):
                g, C, w = fit
        info = float(np.sum(w * w * np.sum((C - g * s) ** 2, axis=1)))
        if recent and self.colour_time_constant_s > 0:
            keep = math.exp(-(t - self._t) / self.colour_time_constant_s)
            num, den = keep * state[0] + info * C, keep * state[1] + info
            if den > 0:
                C = num / den
                w = band_weights(m, s, g, C)
            self._colour = (num, den)
        else:
            self._colour = (info * C, info) if info > 0 else None
        self._g, self._t = g, t
        wf = np.full(self._cells, np.nan, np.float32)
        wf[known] = w
        # Strength judged on the 3x3 average of measured cells (one cell with teeth taken for skin
        # must not decide it).
        kn = known.astype(np.float32)
        wm = cv2.blur(np.where(known, wf, 0), (3, 3), borderType=cv2.BORDER_REPLICATE)
        wm = wm / np.maximum(cv2.blur(kn, (3, 3), borderType=cv2.BORDER_REPLICATE), 1e-6)
        max_mix = float(wm[seen].max())
        unmixed, w_cells = self._band_unmix(crop, wf, g, C)
        self.weights = w_cells
        Cf = np.asarray(C, np.float32)
        field = (1.0 - w_cells)[..., None] * (np.asarray(g, np.float32) * self._skin) + w_cells[..., None] * Cf
        residual = self.residual(field - self._skin)
        ref = self.reference
        uncorrectable = ((self._mix_bound() > 0 and max_mix > self._mix_bound())
                         or max_mix > 1.0 - 1.0 / ref.gain_max  # the inverse's gain 1/(1-w)
                         or (ref.local_residual_max > 0 and residual > ref.local_residual_max))
        self.fit = LocalFit(True, bool(uncorrectable), spread, max_mix, residual)
        return unmixed

    def _band_unmix(self, crop: np.ndarray, wf: np.ndarray, g: np.ndarray, C: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The crop unmixed with the weight of every pixel, and the weight of every cell (cy, cx),
        from the measured cells' weights ``wf`` (NaN in the mouth) and the skin samples of the last
        measurement."""
        ok = self._skin_ok
        a = light_direction(wf)
        # Each skin sample's own weight, and the band's profile across its direction: sharper than
        # the cells (a sample every 3 px), and the same along the band, so it reaches into the mouth.
        # Unclipped below (to -1): the profile and the cells average them, and clipping the noise
        # at 0 would leave a weight of ~0.01 everywhere outside the band.
        ws = kernels.sample_weights(self._sub, self._sample_skin, g, C, -1.0, 0.95)  # band_light.band_weights
        if a is None:  # e.g. only the border strips measured (no lips found yet): from the samples
            a = scan_direction(self._sample_x[ok], self._sample_y[ok], ws[ok], float(CELL_PX // CELL_SAMPLES))
        profile = None
        if a is not None:
            ca, sa = math.cos(a), math.sin(a)
            us = self._sample_x * ca + self._sample_y * sa
            profile = across_profile(us[ok], ws[ok], float(CELL_PX // CELL_SAMPLES))
        if profile is None:  # no clear direction (or hardly any skin): the cells, filled smoothly
            w_cells = kernels.membrane_fill(wf)  # band_light.harmonic_fill, iterated
            w_px = upsample_cells(w_cells, self._shape, CELL_PX)
            out = kernels.unmix_pixels(np.ascontiguousarray(crop), np.ascontiguousarray(w_px), C, 0.95, UNMIX_FLOOR)
            return out, w_cells  # band_light.unmix, compiled (contiguous arrays: a view would cost 3x)
        along = np.interp(us, *profile).astype(np.float32)
        # What the profile does not explain (light that is not a straight band), per cell, filled
        # smoothly over the mouth.
        rest = kernels.membrane_fill(cell_average(ws - along, ok, self._cells))
        # Less the skin's own scatter about the profile (a few hundredths on a straight band):
        # it would only add noise where there is no light (and work: rows without it are unmixed
        # only where the profile is lit).
        rest = (np.sign(rest) * np.maximum(np.abs(rest) - REST_SHRINK, 0.0)).astype(np.float32)
        w_cells = np.clip(np.interp(self._cell_x * ca + self._cell_y * sa, *profile) + rest, 0.0, 0.95)
        if ca < 0:  # the same direction the other way round: u must grow along a row for the kernel
            ca, sa, profile = -ca, -sa, (-profile[0][::-1], profile[1][::-1])
        # band_light.unmix with np.interp(u of each pixel, *profile) + rest, compiled
        out = kernels.unmix_band(np.ascontiguousarray(crop), np.ascontiguousarray(upsample_cells(rest, self._shape, CELL_PX)),
                                 np.ascontiguousarray(profile[0]), np.ascontiguousarray(profile[1]), ca, sa, C, 0.95, UNMIX_FLOOR)
        return out, w_cells.astype(np.float32)


def reference_skin_at(reference: LightingReference, shape: tuple[int, int], xs: np.ndarray,
                      ys: np.ndarray) -> np.ndarray:
    """The calibration's skin colour at pixel positions ``xs``, ``ys`` (any shape, same) of an
    ``(h, w)`` crop, shape ``xs.shape + (3,)``, float32."""
    h, w = shape
    if not reference.skin_poly:
        return np.broadcast_to(np.asarray(reference.skin_bgr, np.float32), xs.shape + (3,)).copy()
    coef = np.asarray(reference.skin_poly, np.float64).reshape(3, 6)
    x = np.asarray(xs, np.float64) / max(w - 1, 1) * 2 - 1
    y = np.asarray(ys, np.float64) / max(h - 1, 1) * 2 - 1
    return (quad_basis(x, y) @ coef.T).astype(np.float32)


def reference_skin(reference: LightingReference, shape: tuple[int, int]) -> np.ndarray:
    """The calibration's skin colour on the cell grid of an ``(h, w)`` crop, shape (cy, cx, 3)."""
    xs, ys = cell_centres(shape)
    if reference.skin_poly:
        coef = np.asarray(reference.skin_poly, np.float64).reshape(3, 6)
        X, Y = np.meshgrid(xs, ys)
        return (quad_basis(X, Y) @ coef.T).astype(np.float32)
    return np.broadcast_to(np.asarray(reference.skin_bgr, np.float32), (len(ys), len(xs), 3)).copy()


def apply_field(crop: np.ndarray, G: np.ndarray | None, B: np.ndarray, cell: int = CELL_PX) -> np.ndarray:
    """``crop · G + B`` with the per-cell fields interpolated bilinearly between cell centres.

    Parameters
    ----------
    crop : ndarray, shape (h, w, 3), uint8 BGR
    G : ndarray, shape (ceil(h/cell), ceil(w/cell), 3), or None (1: an offset alone)
    B : ndarray, shape (ceil(h/cell), ceil(w/cell), 3)
        Gain and offset at each cell's centre.

    Returns
    -------
    ndarray, shape (h, w, 3), uint8 (rounded, clipped)
    """
    h, w = crop.shape[:2]
    cy, cx = B.shape[:2]
    size = (cx * cell, cy * cell)  # cv2.resize puts source sample j at the centre of output cell j
    b = cv2.resize(np.ascontiguousarray(B, np.float32), size, interpolation=cv2.INTER_LINEAR)[:h, :w]
    if G is None:
        return cv2.add(crop, b, dtype=cv2.CV_8U)  # saturating, rounded
    g = cv2.resize(np.ascontiguousarray(G, np.float32), size, interpolation=cv2.INTER_LINEAR)[:h, :w]
    out = cv2.multiply(crop, g, dtype=cv2.CV_32F)
    return cv2.add(out, b, dtype=cv2.CV_8U)


class LightingCorrection:
    """The lighting step of the extraction: the local correction where the light varies across
    the ROI, then the global gains (on a uniform light they alone act, as before the local step).

    Parameters
    ----------
    reference : LightingReference
    time_constant_s : float
        Smoothing of the global gains (see :class:`LightingAdapter`).
    local : bool
        Correct light that varies across the ROI (:class:`LocalLightingAdapter`).
    model, local_time_constant_s
        See :class:`LocalLightingAdapter`.
    """

    def __init__(self, reference: LightingReference, time_constant_s: float = 0.1, local: bool = True,
                 model: str = "band", local_time_constant_s: float = 0.0) -> None:
        self.reference = reference
        self.global_gains = LightingAdapter(reference, time_constant_s)
        self.local = LocalLightingAdapter(reference, model, local_time_constant_s) if local else None

    @property
    def gains(self) -> np.ndarray:
        return self.global_gains.gains

    @property
    def limited(self) -> bool:
        return self.global_gains.limited

    @property
    def fit(self) -> LocalFit:
        return self.local.fit if self.local is not None else LocalFit()

    def reset(self) -> None:
        self.global_gains.reset()
        if self.local is not None:
            self.local.reset()

    def __call__(self, crop: np.ndarray, t: Optional[float] = None, lips: Optional[np.ndarray] = None) -> np.ndarray:
        """The crop under the calibration light; see :meth:`LocalLightingAdapter.__call__`."""
        if self.local is not None:
            # Local first: gains estimated on strips the band lights would skew the whole ROI
            # (measured: green band p95 1.2 px local-first, 5.4 px gains-first). The classifier
            # test of the skin samples sees them under the last frame's gains.
            self.local.gains_hint = self.global_gains.gains
            crop = self.local(crop, t, lips)  # crop itself unless the light varies across the ROI
        return self.global_gains(crop, t)
