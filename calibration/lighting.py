"""Learn, at calibration, the skin reference and how far lighting adaptation may go.

See :mod:`lipcap.host.lighting` for what happens at run time. Here the labelled
frames are relit by uniform gains (dimmer and brighter, as a projector or a
cloud would) and the calibrated box is scored on them twice: as is, and after
the run-time correction. The range of light in which the corrected box keeps
its IoU (within ``IOU_DROP`` of the unlit frames) bounds the correction gains;
the range of the uncorrected box is kept for information.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Optional, Sequence

import numpy as np

from lipcap.host.lighting import (LightingAdapter, LightingReference, LocalLightingAdapter, apply_gains, band_mask,
                                  cell_centres, fill_cells, quad_basis, skin_band_widths)
from lipcap.host.metrics import mask_iou
from lipcap.host.regions import keep_lip_regions
from lipcap.host.threshold import HSIThresholds, lip_mask

# Light levels tried, each side of 1 in the order they are walked.
DIMMER = (0.9, 0.8, 0.7, 0.6, 0.5, 0.45, 0.4, 0.35, 0.3)
BRIGHTER = (1.1, 1.2, 1.3, 1.45, 1.6, 1.8, 2.0, 2.3, 2.6)
IOU_DROP = 0.05
# The local correction accepts a fit residual up to this many times the calibration's own
# (skin texture and noise), plus a margin in levels for the band's soft edges between cells.
RESIDUAL_FACTOR = 2.0
RESIDUAL_MARGIN = 6.0


def learn_local(crops: Sequence[np.ndarray], masks: Sequence[np.ndarray], reference: LightingReference
                ) -> tuple[tuple[float, ...], float]:
    """The calibration's skin over the ROI and the local correction's residual bound.

    The skin is measured on the local correction's cell grid (outside each frame's dilated
    mouth), its median over the frames fitted per channel with a quadratic in x, y (a smooth
    calibration light; skin texture is left out); the bound is ``RESIDUAL_FACTOR`` times the
    largest fit residual of the calibration frames plus ``RESIDUAL_MARGIN``.

    Returns
    -------
    skin_poly : 18 floats (see :class:`~lipcap.host.lighting.LightingReference`)
    local_residual_max : float, levels
    """
    local = LocalLightingAdapter(reference)
    skins = []
    for c, m in zip(crops, masks):
        d = local.measure(c, m)
        if d is not None:
            skins.append(fill_cells(d + local._skin))
    if not skins:
        return (), 0.0
    skin = np.median(np.stack(skins), axis=0)
    xs, ys = cell_centres(crops[0].shape[:2])
    X, Y = np.meshgrid(xs, ys)
    ok = np.isfinite(skin[..., 0])
    coef, *_ = np.linalg.lstsq(quad_basis(X[ok], Y[ok]), skin[ok].astype(np.float64), rcond=None)
    poly = tuple(round(float(v), 4) for v in coef.T.ravel())
    fitted = replace(reference, skin_poly=poly)
    local = LocalLightingAdapter(fitted)
    residuals = []
    for c, m in zip(crops, masks):
        d = local.measure(c, m)
        if d is not None:
            residuals.append(local.residual(fill_cells(d + local._skin) - local._skin))
    bound = RESIDUAL_FACTOR * max(residuals) + RESIDUAL_MARGIN
    return poly, round(float(bound), 3)


def learn_lighting(crops: Sequence[np.ndarray], masks: Sequence[np.ndarray], thr: HSIThresholds,
                   min_area: int, max_area: Optional[int] = None) -> Optional[LightingReference]:
    """The lighting reference for a calibration, or None when the ROI leaves no skin band.

    Parameters
    ----------
    crops : sequence of (h, w, 3) uint8 BGR
        Calibration frames cropped to the ROI.
    masks : sequence of (h, w) bool
        Their lip masks, cropped alike.
    thr, min_area, max_area
        The calibrated box (or any ``masker(crop) -> bool mask``, e.g. the learnt
        classifier's lookup) and area range.
    """
    masker = thr if callable(thr) else (lambda img: lip_mask(img, thr))
    band = skin_band_widths(crops[0].shape[:2], masks)
    if not any(band):
        return None
    bm = band_mask(crops[0].shape[:2], band)
    skin = np.median(np.concatenate([c[bm] for c in crops]), axis=0)
    skin = tuple(float(max(v, 1.0)) for v in skin)
    wide = LightingReference(skin, band, gain_min=1 / 4, gain_max=4.0)

    def score(light: float, adapt: bool) -> float:
        vals = []
        for c, m in zip(crops, masks):
            lit = apply_gains(c, np.full(3, light)) if light != 1.0 else c
            if adapt:
                lit = LightingAdapter(wide, 0.0)(lit)
            vals.append(mask_iou(keep_lip_regions(masker(lit), min_area, max_area).mask, m))
        return float(np.mean(vals))

    base = score(1.0, False)

    def reach(adapt: bool) -> tuple[float, float]:
        ends = []
        for side in (DIMMER, BRIGHTER):
            last = 1.0
            for light in side:
                if score(light, adapt) < base - IOU_DROP:
                    break
                last = light
            ends.append(last)
        return ends[0], ends[1]

    lo, hi = reach(True)
    ref = LightingReference(skin, band, gain_min=round(1.0 / hi, 4), gain_max=round(1.0 / lo, 4),
                            raw_range=reach(False))
    poly, residual_max = learn_local(crops, masks, ref)
    ref = replace(ref, skin_poly=poly, local_residual_max=residual_max)
    if poly:
        ref = replace(ref, local_mix_max=learn_mix_bound(crops, masks, ref, masker, min_area, max_area, base),
                      local_mix_model="band")
    return ref


# Mixes of light towards a colour tried for the local correction's bound, and the colours.
MIXES = (0.2, 0.3, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7, 0.8)
# A lips' corner lit at full strength is harsher than a band crossing them: the bound marks where
# the lips are being lost rather than the first dent in their IoU.
MIX_IOU_DROP = 0.15
MIX_COLOURS_BGR = ((120.0, 214.0, 255.0), (120.0, 255.0, 110.0), (255.0, 255.0, 255.0))  # yellow, green, white


def half_lit(crop: np.ndarray, mix: float, colour_bgr) -> np.ndarray:
    """``crop`` with its left third mixed towards ``colour_bgr`` by ``mix`` (soft edge a sixth of
    the width; a third, so most of the ROI is unlit as under a band)."""
    h, w = crop.shape[:2]
    x = np.arange(w, dtype=np.float32)
    soft = max(w / 6.0, 1.0)
    m = mix * np.clip((w / 3.0 + 0.5 * soft - x) / soft, 0.0, 1.0)[None, :, None]
    out = crop.astype(np.float32) * (1.0 - m) + m * np.asarray(colour_bgr, np.float32)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def learn_mix_bound(crops, masks, reference: LightingReference, masker, min_area: int, max_area, base: float,
                    ) -> float:
    """The strongest mix (as the local correction's default model, "band", estimates it: 90th
    percentile over the frames) after which the corrected lips are still found with a mean IoU
    within ``MIX_IOU_DROP`` of plain light, a third of the ROI lit by each colour."""
    from lipcap.host.lighting import LightingCorrection

    last = 0.0
    for mix in MIXES:
        ious, estimates = [], []
        for colour in MIX_COLOURS_BGR:
            for c, m in zip(crops, masks):
                corr = LightingCorrection(reference, 0.0)
                corr.local.lip_test = masker
                lit = corr(half_lit(c, mix, colour), None, m)
                estimates.append(corr.fit.max_mix)
                ious.append(mask_iou(keep_lip_regions(masker(lit), min_area, max_area).mask, m))
        if np.mean(ious) < base - MIX_IOU_DROP:
            break
        last = float(np.percentile(estimates, 90))
    return round(min(last, 0.9), 3)
