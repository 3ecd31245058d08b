"""Choose HSI thresholds, the area threshold and the ROI from labelled masks.

The paper tunes its thresholds by hand on sample images; this does it from
binary lip masks:

1. **ROI**: the union of all masks' bounding boxes plus a margin, clipped to
   the frame (widths and heights rounded to even, which the OAK's NV12 path
   prefers).
2. **HSI box**: every ROI pixel of every frame is converted to HSI
   (:func:`lipcap.host.hsi.bgr_to_hsi`) and binned (hue 2°, saturation 1/64,
   intensity 2 levels) separately for lip and non-lip pixels. With summed-area
   tables over the bins (the hue axis repeated once so ranges may wrap
   through 360°), the pooled IoU of any box is a handful of lookups, so a
   coordinate ascent over the six box edges evaluates every position of one
   edge at once. Several starts (percentile boxes of the lip pixels) are
   tried; the best box wins. The pixels are binned under a few brightness
   gains (``AUGMENT_GAINS``) as well as as-is: the IoU optimum on a dozen
   frames otherwise leans on intensity, which the next lighting change breaks.
3. **Area threshold**: with that box, each frame is labelled; ``min_area`` is
   put in the middle (geometric) of the range of values that give the best
   mean per-frame IoU, so specks are dropped with the widest safety margin.
4. **Classifier** (``classifier="lab-gmm"``, the default): Gaussian mixtures
   of the lip (``LIP_COMPONENTS``) and the other ROI colours in L*a*b*
   (:func:`lipcap.host.classifier.fit_classifier`), whose posterior replaces
   the box at run time; its threshold is the one of 0.15-0.65 that best
   reproduces the masks (mean IoU), then the area threshold is chosen anew
   with it. ``"hsi-box"`` keeps the paper's box alone.
5. **Lighting**: the skin colour around the mouth and the range of light the
   run-time adaptation can follow (:mod:`lipcap.calibration.lighting`).
6. **Shape prior** (with the classifier, 4 or more outlined frames): the
   outlines' shapes up to a similarity (:mod:`lipcap.host.shape_prior`),
   kept unless it moves the frames' own contours away from their outlines,
   each frame constrained by a prior of the other frames.
7. **Edge profiles** (with the classifier): what the image looks like across
   each frame's outline (:mod:`lipcap.host.edge_profiles`), kept when they
   bring the frames' own contours closer to their outlines, each frame's
   contour refined with profiles learnt from the other frames.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional, Sequence

import cv2
import numpy as np

from lipcap.errors import DatasetError
from lipcap.host.calib import LipCalibration, Roi
from lipcap.host.classifier import KINDS, ProbabilityLUT, fit_classifier
from lipcap.host.hsi import bgr_to_hsi
from lipcap.host.contour import outer_contour
from lipcap.host.edge_profiles import fit_profiles, refine_contour
from lipcap.host.extract import extract_contour
from lipcap.host.metrics import contour_error, mask_iou
from lipcap.host.regions import keep_lip_regions
from lipcap.host.shape_prior import fit_shape_prior
from lipcap.host.threshold import HSIThresholds, lip_mask

from .lighting import learn_lighting

HUE_BINS = 180  # 2° each
SAT_BINS = 64
INT_BINS = 128  # 2 intensity levels each
# The samples are also binned under these brightness gains, so the box must
# hold under lighting a little brighter or darker than the samples showed.
AUGMENT_GAINS = (0.85, 1.0, 1.15)


@dataclass(frozen=True)
class LabelledFrame:
    """A sample frame and its lip mask. ``image`` (H, W, 3) uint8 BGR, ``mask`` (H, W) bool;
    ``outline`` (N, 2) float, optional: the outer lip outline the mask was drawn from, frame pixels,
    in :func:`~lipcap.host.contour.outer_contour`'s order (a hand-drawn outline is finer than its
    rasterised mask; without one the mask's own outline stands in)."""

    name: str
    image: np.ndarray
    mask: np.ndarray
    outline: Optional[np.ndarray] = None


@dataclass(frozen=True)
class CalibrationResult:
    calibration: LipCalibration
    per_frame_iou: tuple[float, ...]
    pooled_pixel_iou: float
    #: The frames' contours against their outlines without and with edge profiles learnt from the
    #: other frames (mean px); None when not tried (the HSI box, fewer than 3 frames with lips).
    profiles_error_px: Optional[tuple[float, float]] = None
    #: The same without and with a shape prior learnt from the other frames' outlines; None when
    #: not tried (the HSI box, fewer than 4 frames with lips and an outline).
    shape_prior_error_px: Optional[tuple[float, float]] = None


def choose_roi(masks: Sequence[np.ndarray], margin: int) -> Roi:
    """Union of the masks' bounding boxes grown by ``margin``, clipped, even-sized, at an even
    origin: the OAK's ImageManip crops NV12, whose chroma is 2×2, so the device (and the
    simulated graph, which crops the same way) needs both even."""
    h, w = masks[0].shape
    ys, xs = [], []
    for m in masks:
        yy, xx = np.nonzero(m)
        ys += [yy.min(), yy.max()]
        xs += [xx.min(), xx.max()]
    x0, x1 = max(min(xs) - margin, 0), min(max(xs) + margin, w - 1)
    y0, y1 = max(min(ys) - margin, 0), min(max(ys) + margin, h - 1)
    x0, y0 = x0 - x0 % 2, y0 - y0 % 2  # one more pixel of margin rather than an odd origin
    rw, rh = x1 - x0 + 1, y1 - y0 + 1
    # Even sizes: shrink by one pixel only if growing would leave the frame.
    if rw % 2:
        rw = rw + 1 if x0 + rw < w else rw - 1
    if rh % 2:
        rh = rh + 1 if y0 + rh < h else rh - 1
    return Roi(int(x0), int(y0), int(rw), int(rh))


def _add_pixels(img: np.ndarray, m: np.ndarray, lip: np.ndarray, other: np.ndarray) -> None:
    hsi = bgr_to_hsi(img).reshape(-1, 3)
    hb = np.minimum((hsi[:, 0] / (360.0 / HUE_BINS)).astype(int), HUE_BINS - 1)
    sb = np.minimum((hsi[:, 1] * SAT_BINS).astype(int), SAT_BINS - 1)
    ib = np.minimum((hsi[:, 2] / (256.0 / INT_BINS)).astype(int), INT_BINS - 1)
    flat = (hb * SAT_BINS + sb) * INT_BINS + ib
    lip += np.bincount(flat[m], minlength=lip.size).reshape(lip.shape)
    other += np.bincount(flat[~m], minlength=lip.size).reshape(lip.shape)


def _histograms(frames: Sequence[LabelledFrame], roi: Roi) -> tuple[np.ndarray, np.ndarray]:
    lip = np.zeros((HUE_BINS, SAT_BINS, INT_BINS), dtype=np.float64)
    other = np.zeros_like(lip)
    for f in frames:
        img = f.image[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w]
        m = f.mask[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w].ravel()
        for gain in AUGMENT_GAINS:
            lit = img if gain == 1.0 else np.clip(img * gain + 0.5, 0, 255).astype(np.uint8)
            _add_pixels(lit, m, lip, other)
    return lip, other


def _summed_area(hist: np.ndarray) -> np.ndarray:
    """Zero-padded 3-D cumulative sum; the hue axis is repeated to allow wrapping ranges."""
    doubled = np.concatenate([hist, hist], axis=0)
    c = doubled.cumsum(0).cumsum(1).cumsum(2)
    return np.pad(c, ((1, 0), (1, 0), (1, 0)))


def _box(c: np.ndarray, h0, h1, s0, s1, i0, i1) -> np.ndarray:
    return (
        c[h1, s1, i1] - c[h0, s1, i1] - c[h1, s0, i1] - c[h1, s1, i0]
        + c[h0, s0, i1] + c[h0, s1, i0] + c[h1, s0, i0] - c[h0, s0, i0]
    )


def _ascend(c_lip, c_other, total_lip, start):
    """Coordinate ascent of pooled IoU over (h0, hue width, s0, s1, i0, i1) in bins."""
    p = list(start)
    limits = [(0, HUE_BINS - 1), (1, HUE_BINS), (0, SAT_BINS - 1), (1, SAT_BINS),
              (0, INT_BINS - 1), (1, INT_BINS)]

    def iou(h0, hw, s0, s1, i0, i1):
        h1 = h0 + hw
        tp = _box(c_lip, h0, h1, s0, s1, i0, i1)
        fp = _box(c_other, h0, h1, s0, s1, i0, i1)
        return tp / (total_lip + fp)

    best = float(iou(*p))
    for _ in range(30):
        improved = False
        for k, (lo, hi) in enumerate(limits):
            cand = np.arange(lo, hi + 1)
            args = [np.full(cand.shape, v) for v in p]
            args[k] = cand
            h0, hw, s0, s1, i0, i1 = args
            valid = (s0 < s1) & (i0 < i1)
            vals = np.where(valid, iou(h0, hw, np.minimum(s0, s1), np.maximum(s0, s1),
                                       np.minimum(i0, i1), np.maximum(i0, i1)), -1.0)
            j = int(np.argmax(vals))
            if vals[j] > best + 1e-12:
                best = float(vals[j])
                p[k] = int(cand[j])
                improved = True
        if not improved:
            break
    return best, p


def _start_boxes(lip_hist: np.ndarray) -> list[list[int]]:
    """Percentile boxes of the lip pixels' H, S, I distributions, as bin indices."""
    hue = lip_hist.sum(axis=(1, 2))
    sat = lip_hist.sum(axis=(0, 2))
    inten = lip_hist.sum(axis=(0, 1))
    # Circular hue: start the cumulative count at the emptiest bin.
    gap = int(np.argmin(np.convolve(np.concatenate([hue, hue[:8]]), np.ones(9), "valid")[:HUE_BINS]))
    order = (np.arange(HUE_BINS) + gap + 4) % HUE_BINS
    boxes = []
    for q in (0.01, 0.05, 0.15):
        def pct(hist, lo_q, hi_q):
            cdf = np.cumsum(hist) / max(hist.sum(), 1)
            return int(np.searchsorted(cdf, lo_q)), int(np.searchsorted(cdf, hi_q)) + 1

        a, b = pct(hue[order], q, 1 - q)
        h0 = int(order[min(a, HUE_BINS - 1)])
        hw = int(max(b - a, 1))
        s0, s1 = pct(sat, q, 1 - q)
        i0, i1 = pct(inten, q, 1 - q)
        boxes.append([h0, min(hw, HUE_BINS), s0, min(max(s1, s0 + 1), SAT_BINS),
                      i0, min(max(i1, i0 + 1), INT_BINS)])
    return boxes


def _box_to_thresholds(p: Sequence[int]) -> HSIThresholds:
    h0, hw, s0, s1, i0, i1 = p
    step_h, step_i = 360.0 / HUE_BINS, 256.0 / INT_BINS
    if hw >= HUE_BINS:
        hue_min, hue_max = 0.0, 360.0
    else:
        hue_min = (h0 * step_h) % 360.0
        # Inclusive upper edge just below the next bin.
        hue_max = ((h0 + hw) * step_h - 1e-6) % 360.0
    # Intensities are multiples of 1/3: put the upper edge between two of them.
    return HSIThresholds(
        hue_min=hue_min,
        hue_max=hue_max,
        sat_min=s0 / SAT_BINS,
        sat_max=min(s1 / SAT_BINS, 1.0) if s1 < SAT_BINS else 1.0,
        int_min=i0 * step_i,
        int_max=min(i1 * step_i - 1.0 / 6.0, 255.0) if i1 < INT_BINS else 255.0,
    )



def _choose_min_area(frames, roi, masker) -> tuple[int, list[float]]:
    crops = [(f.image[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w],
              f.mask[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w]) for f in frames]
    per_frame = []
    for img, m in crops:
        cand = masker(img).view(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(cand, connectivity=8)
        per_frame.append((labels, stats[1:, cv2.CC_STAT_AREA], m))
    all_areas = np.unique(np.concatenate([a for _, a, _ in per_frame] + [np.array([1])]))
    candidates = np.unique(np.concatenate([[1], all_areas + 1]))
    candidates = candidates[candidates <= max(int(all_areas.max()), 1)]
    scores = []
    for ma in candidates:
        vals = []
        for labels, areas, m in per_frame:
            keep = np.concatenate([[False], areas >= ma])
            vals.append(mask_iou(keep[labels], m))
        scores.append(float(np.mean(vals)))
    scores = np.asarray(scores)
    good = np.flatnonzero(scores >= scores.max() - 1e-3)
    # The plateau of best values is [candidates[good[0]], next candidate after good[-1]).
    lo = int(candidates[good[0]])
    hi_idx = good[-1] + 1
    hi = int(candidates[hi_idx]) - 1 if hi_idx < candidates.size else int(all_areas.max())
    min_area = max(1, int(round(math.sqrt(max(lo, 1) * max(hi, lo)))))
    final = []
    for labels, areas, m in per_frame:
        keep = np.concatenate([[False], areas >= min_area])
        final.append(mask_iou(keep[labels], m))
    return min_area, final


# Posterior thresholds tried for the classifier. Low ones are for lips barely redder than the skin
# round them: every calibration on the FG-NET stills (a man's pale lips) picks 0.25, which
# reproduces their masks best; their held-out error moved 5.3 -> 4.5 % or 5.6 -> 5.5 % of the lip
# width depending on a 0.02-px change to one training outline (that set's figures are that
# fragile). The py-feat clip picks 0.3-0.6 (held out within 0.02 points of before), the synthetic
# faces 0.45-0.6 (unchanged).
CLASSIFIER_THRESHOLDS = (0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65)
# Lip colour components. Three (lit, shaded, the upper lip's highlighted border) fit real lips
# better (held out against the annotators' consensus: py-feat closed 1.54 -> 1.43 %, smile 1.32 ->
# 1.27 %, FG-NET stills 4.50 -> 3.95 % of the lip width; synthetic blue p95 0.112 -> 0.092 px), but
# under the moving white band with the local correction, skin at the band's edges, once corrected,
# is taken as lip (bench lighting, local band: p95 0.10 -> 10.3 px; two components 5.5 px). One,
# until the correction's edges are clean enough for a tighter lip model.
LIP_COMPONENTS = 1


def _fit_classifier(crops, masks, min_area, max_area):
    """The classifier with, of :data:`CLASSIFIER_THRESHOLDS`, the threshold whose masks agree best
    (mean IoU) with the labelled ones, and the edge plane whose contours follow the labelled
    outlines closer (the outline of a mask is its contour with the mask itself as the edge plane)."""
    clf = fit_classifier(crops, masks, k_lip=LIP_COMPONENTS)
    probs = [ProbabilityLUT(clf).probability(c) for c in crops]
    scores = [np.mean([mask_iou(p >= int(np.ceil(t * 255 - 1e-9)), m) for p, m in zip(probs, masks)])
              for t in CLASSIFIER_THRESHOLDS]
    clf = replace(clf, threshold=CLASSIFIER_THRESHOLDS[int(np.argmax(scores))])
    lut = ProbabilityLUT(clf)
    errors = {"probability": [], "luma": []}
    for crop, m, p in zip(crops, masks, probs):
        reference = outer_contour(crop, m, plane=m.astype(np.float32) * 255)
        regions = keep_lip_regions(p >= lut.cut, min_area, max_area)
        if reference is None or not regions.found:
            continue
        for name, plane in (("probability", p), ("luma", None)):
            c = outer_contour(crop, regions.mask, bbox=regions.bbox, plane=plane)
            if c is not None:
                errors[name].append(contour_error(c, reference))
    if errors["luma"] and errors["probability"]:
        clf = replace(clf, edge_plane=min(errors, key=lambda k: float(np.mean(errors[k]))))
    # Corners at the end of the valley between the lips (host/corners.py), not chosen by these
    # masks: painted or automatic, they end where the lit lip ends, which is what it corrects.
    return replace(clf, corners="valley")


# Edge profiles are kept when they bring the frames' contours this much closer to their outlines
# (fraction, px), each frame's contour refined with profiles from the others. Real lips gain 0.1-0.3 px
# (py-feat clip: 9-25 %); the sharp synthetic faces, whose column scan is already within ~0.1 px
# of their edges, change by under 0.01 px either way, which a mask's outline (~0.15 px from the true
# edge) cannot tell apart: without this margin they flipped between on and off.
PROFILE_MIN_GAIN = (0.05, 0.05)


def _check_outline(name: str, outline) -> None:
    """A frame's outline must be finite (x, y) points in :func:`outer_contour`'s order: an even number,
    point 0 the left corner (smallest x), point N/2 the right one, the upper lip first. An outline
    starting elsewhere would teach the edge profiles the wrong places, silently."""
    o = np.asarray(outline)
    if o.ndim != 2 or o.shape[1] != 2 or o.shape[0] < 4 or o.shape[0] % 2 or not np.isfinite(o).all():
        raise DatasetError(f"{name}: its outline must be finite (x, y) points, an even number >= 4, "
                           f"got shape {o.shape}")
    half = o.shape[0] // 2
    if (o[0, 0] > o[:, 0].min() + 0.5 or o[half, 0] < o[:, 0].max() - 0.5
            or o[1:half, 1].mean() >= o[half + 1 :, 1].mean()):
        raise DatasetError(f"{name}: its outline must start at the left mouth corner, run along the upper lip "
                           "to the right corner (point N/2) and back along the lower lip")


def _outline_in(f: LabelledFrame, roi: Roi, crop: np.ndarray, mask: np.ndarray) -> Optional[np.ndarray]:
    """A frame's outline in ROI coordinates: its own, else its mask's (None: the mask spans < 2 columns)."""
    if f.outline is not None:
        return np.asarray(f.outline, np.float64) - (roi.x, roi.y)
    return outer_contour(crop, mask, plane=mask.astype(np.float32) * 255)


def _choose_profiles(calib: LipCalibration, crops, outlines):
    """Edge profiles from every frame when, each frame's contour refined with profiles learnt from
    the others, they bring the contours closer to the outlines; (profiles or None, (mean error
    without, with) px or None when fewer than 3 frames have lips and an outline)."""
    pairs = []
    lut = ProbabilityLUT(calib.classifier)  # built (or found) once, not per frame
    for crop, o in zip(crops, outlines):
        res = extract_contour(crop, calib, roi_applied=True, masker=lut, profiles=None)
        if o is not None and res.found:
            pairs.append((crop, o, res.contour - (calib.roi.x, calib.roi.y)))
    if len(pairs) < 3:
        return None, None
    plain, refined = [], []
    for i, (crop, o, c) in enumerate(pairs):
        others = [p for j, p in enumerate(pairs) if j != i]
        prof = fit_profiles([p[0] for p in others], [p[1] for p in others])
        plain.append(contour_error(c, o))
        refined.append(contour_error(refine_contour(crop, c, prof), o))
    errors = (float(np.mean(plain)), float(np.mean(refined)))
    if not errors[1] <= min(errors[0] * (1 - PROFILE_MIN_GAIN[0]), errors[0] - PROFILE_MIN_GAIN[1]):
        return None, errors
    return fit_profiles([p[0] for p in pairs], [p[1] for p in pairs]), errors


# A shape prior is there for the frames calibration did not see (a mask leaking into the chin); on
# the calibration's own frames it mostly changes nothing. It is left out only when it makes their
# contours worse by more than this (fraction, px), each frame fitted with a prior of the others.
PRIOR_MAX_LOSS = (0.02, 0.01)
PRIOR_MIN_FRAMES = 4  # three to learn from (one shape direction) when each frame is left out


def _choose_shape_prior(calib: LipCalibration, crops, outlines):
    """A shape prior from every outline unless, each frame's contour constrained by a prior of the
    others' outlines, it moves the contours away from their outlines; (prior or None, (mean error
    without, with) px or None when fewer than PRIOR_MIN_FRAMES frames have lips and an outline)."""
    pairs = []
    lut = ProbabilityLUT(calib.classifier)
    for crop, o in zip(crops, outlines):
        if o is None:
            continue
        res = extract_contour(crop, calib, roi_applied=True, masker=lut, profiles=None, shape_prior=None)
        if res.found:
            pairs.append((crop, o, res.contour))
    if len(pairs) < PRIOR_MIN_FRAMES:
        return None, None
    plain, fitted = [], []
    off = np.array([calib.roi.x, calib.roi.y], np.float64)
    for i, (crop, o, c) in enumerate(pairs):
        prior = fit_shape_prior([p[1] for j, p in enumerate(pairs) if j != i])
        res = extract_contour(crop, calib, roi_applied=True, masker=lut, profiles=None, shape_prior=prior)
        plain.append(contour_error(c - off, o))
        fitted.append(contour_error(res.contour - off, o) if res.found else math.inf)
    errors = (float(np.mean(plain)), float(np.mean(fitted)))
    if not errors[1] <= max(errors[0] * (1 + PRIOR_MAX_LOSS[0]), errors[0] + PRIOR_MAX_LOSS[1]):
        return None, errors
    return fit_shape_prior([p[1] for p in pairs]), errors


def _box_min_area(frames, roi, thr) -> int:
    """The area threshold the HSI box would get: a first guess for the classifier's own choice."""
    return _choose_min_area(frames, roi, lambda img: lip_mask(img, thr))[0]


def calibrate_thresholds(
    frames: Sequence[LabelledFrame], margin: int = 16, source: str = "", classifier: str = "lab-gmm"
) -> CalibrationResult:
    """Fit a :class:`~lipcap.host.calib.LipCalibration` to labelled frames.

    Parameters
    ----------
    frames : sequence of LabelledFrame
        All of one size; every mask must hold lip pixels.
    margin : int
        ROI margin around the masks' union, pixels.
    source : str
        Recorded in the calibration (where the samples came from).
    classifier : {"lab-gmm", "hsi-box"}
        The learnt colour classifier (default), or the paper's HSI box alone.

    Raises
    ------
    DatasetError
        On no frames, mixed sizes, a mask that does not match its image, or an
        empty mask (each names the frame).
    """
    if classifier not in KINDS:
        raise DatasetError(f"unknown classifier {classifier!r}; choose one of {', '.join(KINDS)}")
    if not frames:
        raise DatasetError("no labelled frames to calibrate on")
    h, w = frames[0].image.shape[:2]
    for f in frames:
        if f.image.shape[:2] != (h, w):
            raise DatasetError(f"{f.name}: image is {f.image.shape[1]}x{f.image.shape[0]}, "
                               f"the first frame is {w}x{h}; all frames must have one size")
        if f.mask.shape != (h, w):
            raise DatasetError(f"{f.name}: mask is {f.mask.shape[1]}x{f.mask.shape[0]}, "
                               f"its image is {w}x{h}")
        if not f.mask.any():
            raise DatasetError(f"{f.name}: mask has no lip pixels (white = lip)")
        if f.outline is not None:
            _check_outline(f.name, f.outline)
    roi = choose_roi([f.mask for f in frames], margin)
    lip_h, other_h = _histograms(frames, roi)
    c_lip, c_other = _summed_area(lip_h), _summed_area(other_h)
    total = float(lip_h.sum())
    best_iou, best_box = -1.0, None
    for start in _start_boxes(lip_h):
        val, box = _ascend(c_lip, c_other, total, start)
        if val > best_iou:
            best_iou, best_box = val, box
    thr = _box_to_thresholds(best_box)
    crops = [f.image[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w] for f in frames]
    masks = [f.mask[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w] for f in frames]
    clf = _fit_classifier(crops, masks, _box_min_area(frames, roi, thr), None) if classifier == "lab-gmm" else None
    masker = ProbabilityLUT(clf) if clf is not None else (lambda img: lip_mask(img, thr))
    min_area, per_frame = _choose_min_area(frames, roi, masker)
    lighting = learn_lighting(crops, masks, masker if clf is not None else thr, min_area)
    calib = LipCalibration(
        thresholds=thr,
        min_area=min_area,
        roi=roi,
        frame_size=(w, h),
        lighting=lighting,
        classifier=clf,
        mean_iou=float(np.mean(per_frame)),
        n_frames=len(frames),
        source=source,
    )
    profile_errors = prior_errors = None
    if clf is not None:
        outlines = [_outline_in(f, roi, c, m) for f, c, m in zip(frames, crops, masks)]
        # The prior first: at run time it shapes the contour the profiles then refine.
        prior, prior_errors = _choose_shape_prior(calib, crops, outlines)
        calib = replace(calib, shape_prior=prior)
        profiles, profile_errors = _choose_profiles(calib, crops, outlines)
        calib = replace(calib, profiles=profiles)
    return CalibrationResult(calib, tuple(per_frame), float(best_iou), profile_errors, prior_errors)
