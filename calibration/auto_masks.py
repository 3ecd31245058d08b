"""Lip masks without a painter: classical segmentation seeded by the head rig's geometry.

The rig frames the mouth, so the frame's border is skin and the lips lie near
the middle. Lips are redder and bluer than the skin around them (the premise
of pseudo-hue and of Hsu et al.'s MouthMap: high Cr, low Cb). Steps, per set
of frames of one speaker (the colour models are pooled over the frames):

1. **Skin reference**: the median CIE L*a*b* colour of a band along the frame
   border (``border_frac`` of the shorter side).
2. **Seed**: "lip-ness" ``(a* - a*_skin) - (b* - b*_skin)``; Otsu's threshold
   of it over the central ellipse, pixels no darker than ``dark_frac`` of the
   skin's L* (the mouth cavity and shadows are not lip), and the connected
   region nearest the centre.
3. **Colour models**: a Gaussian over (L*, a*, b*) for the seed's pixels and
   one for the skin (pixels away from the seed); a few rounds of
   classification by likelihood ratio, each refitting both models. A pixel
   is lip only within the lip model's 99.5 % ellipsoid: teeth take the lips'
   chroma through 4:2:0 subsampling, but not their lightness.
4. **GrabCut** (:func:`cv2.grabCut`) per frame, initialised with that mask
   (its eroded core sure lip, the border and far pixels sure skin), which
   snaps the outline to the colour edges; then the central region again.

A frame's confidence is how clearly its lips stand out from its skin in
chroma: the Mahalanobis separation ``d'`` of the two pixel sets' (a*, b*)
under their pooled covariance, mapped linearly from 0 at ``d' = 1.5`` to 1 at
``d' = 3``. Sets of frames where the lips do not stand out (a covered lens, a
grey image, a frame with no mouth) are refused with :class:`NoLipsError`.

Measured (``lipcap bench automasks``): IoU against the true masks of the
bundled synthetic recording and the hand-drawn masks of the real py-feat clip.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from lipcap.errors import DatasetError, InputArrayError

from .thresholds import LabelledFrame

# chi-square 99.5 % quantile, 3 degrees of freedom: the lip model's ellipsoid.
_CHI2_3_995 = 12.84
# Frames whose masks are less sure than this are left out of a calibration (auto_labelled).
MIN_CONFIDENCE = 0.5


class NoLipsError(DatasetError):
    """No lip-coloured region unlike the skin was found (covered lens, grey image, no mouth)."""


@dataclass(frozen=True)
class AutoMaskConfig:
    """Settings of :func:`auto_lip_masks`; the defaults suit a head-rig mouth view."""

    border_frac: float = 0.10  # border band taken as skin, fraction of the shorter side
    centre_frac: float = 0.35  # semi-axes of the central ellipse, fraction of width/height
    dark_frac: float = 0.45  # pixels darker than this fraction of the skin's L* are never lip
    rounds: int = 3  # likelihood-ratio rounds
    grabcut_iters: int = 3  # 0: no GrabCut
    min_separation: float = 1.5  # d' below this: confidence 0
    full_separation: float = 3.0  # d' at or above this: confidence 1
    min_chroma_step: float = 2.5  # lips must differ from skin by this much in (a*, b*) (L*a*b* units)


@dataclass(frozen=True)
class AutoMasks:
    """Result of :func:`auto_lip_masks`.

    Attributes
    ----------
    masks : tuple of ndarray, each (H, W) bool
        Lip pixels (teeth and mouth cavity excluded) of each frame.
    confidence : tuple of float
        Per frame in [0, 1] (see the module docstring); 0 where no lips were found.
    separation : tuple of float
        Per frame ``d'`` of lip vs skin chroma (0 where no lips were found).
    lip_lab, skin_lab : ndarray, shape (3,)
        Mean L*a*b* (L* 0-100) of the pooled lip and skin models.
    """

    masks: tuple[np.ndarray, ...]
    confidence: tuple[float, ...]
    separation: tuple[float, ...]
    lip_lab: np.ndarray
    skin_lab: np.ndarray


def _lab(image: np.ndarray) -> np.ndarray:
    # Float L*a*b*: 8-bit a*/b* are quantised to whole units, about the lips' own spread.
    lab = cv2.cvtColor(image.astype(np.float32) / 255.0, cv2.COLOR_BGR2LAB)
    lab[..., 1:] = cv2.GaussianBlur(lab[..., 1:], (0, 0), 1.0)
    return lab


def _border(shape: tuple[int, int], frac: float) -> np.ndarray:
    h, w = shape
    bw = max(2, int(round(min(h, w) * frac)))
    m = np.zeros(shape, bool)
    m[:bw], m[-bw:], m[:, :bw], m[:, -bw:] = True, True, True, True
    return m


def _ellipse_radius(shape: tuple[int, int], frac: float) -> np.ndarray:
    """Squared normalised distance from the frame centre: <= 1 inside the central ellipse."""
    h, w = shape
    yy, xx = np.mgrid[:h, :w]
    return ((xx - (w - 1) / 2) / (w * frac)) ** 2 + ((yy - (h - 1) / 2) / (h * frac)) ** 2


def _otsu(values: np.ndarray) -> float:
    lo, hi = np.quantile(values, [0.001, 0.999])
    if hi <= lo:
        return float(hi)
    hist, edges = np.histogram(np.clip(values, lo, hi), 256, (lo, hi))
    centres = (edges[:-1] + edges[1:]) / 2
    w0 = np.cumsum(hist).astype(np.float64)
    m0 = np.cumsum(hist * centres)
    w1 = w0[-1] - w0
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (m0[-1] * w0 / w0[-1] - m0) ** 2 / (w0 * w1)
    return float(centres[int(np.nanargmax(between[:-1]))])


def _central_region(mask: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """The connected region with the most area near the centre, plus any other large central region
    (upper and lower lip may part at the corners)."""
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    areas = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    h, w = mask.shape
    r = np.array([radius[min(int(round(cy)), h - 1), min(int(round(cx)), w - 1)] for cx, cy in centroids[1:]])
    best = int(np.argmax(areas * np.exp(-r)))
    keep = np.zeros(n, bool)
    keep[1 + best] = True
    keep[1:] |= (areas >= 0.25 * areas[best]) & (r <= 1.0)
    return keep[labels]


def _gauss(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return x.mean(0), np.cov(x.T) + np.eye(x.shape[1]) * 1e-2


def _mahalanobis2(x: np.ndarray, mu: np.ndarray, cov: np.ndarray) -> np.ndarray:
    d = x - mu
    return np.einsum("ij,jk,ik->i", d, np.linalg.inv(cov), d)


def _log_likelihood(x, mu, cov):
    return -0.5 * _mahalanobis2(x, mu, cov) - 0.5 * np.log(np.linalg.det(cov))


def _separation(lip: np.ndarray, skin: np.ndarray) -> float:
    """Mahalanobis distance of the two sets' means under their pooled covariance."""
    if len(lip) < 3 or len(skin) < 3:
        return 0.0
    mu_l, c_l = _gauss(lip)
    mu_s, c_s = _gauss(skin)
    d = mu_l - mu_s
    return float(np.sqrt(d @ np.linalg.inv((c_l + c_s) / 2) @ d))


def _away_from(mask: np.ndarray, px: int) -> np.ndarray:
    return ~cv2.dilate(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)).astype(bool)


def _grabcut(image: np.ndarray, mask: np.ndarray, border: np.ndarray, iters: int) -> np.ndarray:
    gc = np.full(mask.shape, cv2.GC_PR_BGD, np.uint8)
    gc[mask] = cv2.GC_PR_FGD
    gc[cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)] = cv2.GC_FGD
    gc[_away_from(mask, 4) | border] = cv2.GC_BGD
    if not (gc == cv2.GC_FGD).any():
        return mask
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    # GrabCut's k-means draws on OpenCV's random state (one per thread): seeded here, the same frames
    # give the same mask whatever ran before (unseeded, up to 133 px differed between two calls).
    # The calling thread's OpenCV random state is left at this seed (nothing else in lipcap draws on it).
    cv2.setRNGSeed(0)
    cv2.grabCut(image, gc, None, bgd, fgd, iters, cv2.GC_INIT_WITH_MASK)
    return (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)


def auto_lip_masks(images: Sequence[np.ndarray], config: AutoMaskConfig = AutoMaskConfig()) -> AutoMasks:
    """Lip masks of head-rig frames of one speaker, with no masks given.

    Parameters
    ----------
    images : sequence of ndarray, each (H, W, 3) uint8 BGR
        Frames of one size, the mouth roughly in the middle, skin along the border.
    config : AutoMaskConfig

    Returns
    -------
    AutoMasks
        Masks in the frames' pixel grid (``x`` = column, ``y`` = row).

    Raises
    ------
    InputArrayError
        If there are no frames, or they are not BGR uint8 of one size.
    NoLipsError
        If no lip-coloured region unlike the skin exists in any frame (names why).
    """
    if not images:
        raise InputArrayError("no frames to find lips in")
    shape = images[0].shape[:2]
    for k, img in enumerate(images):
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise InputArrayError(f"frame {k}: expected (H, W, 3) uint8 BGR, got {img.dtype} {img.shape}")
        if img.shape[:2] != shape:
            raise InputArrayError(f"frame {k} is {img.shape[1]}x{img.shape[0]}, frame 0 {shape[1]}x{shape[0]}")
    if min(shape) < 24:
        raise InputArrayError(f"frames of {shape[1]}x{shape[0]} are too small to find lips in")
    labs = [_lab(img) for img in images]
    border = _border(shape, config.border_frac)
    radius = _ellipse_radius(shape, config.centre_frac)
    skin_ref = np.median(np.concatenate([lab[border] for lab in labs]), axis=0)
    bright = [lab[..., 0] > config.dark_frac * skin_ref[0] for lab in labs]

    # 2. Seed from lip-ness, Otsu over the centre of every frame.
    lipness = [(lab[..., 1] - skin_ref[1]) - (lab[..., 2] - skin_ref[2]) for lab in labs]
    centre = radius <= 1.0
    pooled = np.concatenate([v[centre & b] for v, b in zip(lipness, bright)])
    if pooled.size < 50:
        raise NoLipsError("the middle of the frames is dark: no lips can be seen (is the lens covered?)")
    t = _otsu(pooled)
    masks = [_central_region((v > t) & b, radius) for v, b in zip(lipness, bright)]

    # 3. Gaussian colour models, refitted a few rounds.
    for _ in range(config.rounds):
        lip_x = [lab[m] for lab, m in zip(labs, masks) if m.any()]
        if not lip_x:
            break
        lip_mu, lip_cov = _gauss(np.concatenate(lip_x))
        skin_mu, skin_cov = _gauss(np.concatenate([lab[_away_from(m, 2) & b]
                                                   for lab, m, b in zip(labs, masks, bright)]))
        prior = float(np.clip(np.mean([m.mean() for m in masks]), 1e-3, 0.5))
        new = []
        for lab, b in zip(labs, bright):
            x = lab.reshape(-1, 3)
            llr = _log_likelihood(x, lip_mu, lip_cov) - _log_likelihood(x, skin_mu, skin_cov)
            lip = ((llr + np.log(prior / (1 - prior)) > 0)
                   & (_mahalanobis2(x, lip_mu, lip_cov) < _CHI2_3_995)).reshape(shape) & b
            lip = cv2.morphologyEx(lip.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
            new.append(_central_region(lip, radius))
        masks = new

    # 4. GrabCut to the colour edges.
    if config.grabcut_iters > 0:
        masks = [_central_region(_grabcut(img, m, border, config.grabcut_iters), radius) if m.any() else m
                 for img, m in zip(images, masks)]

    seps, confs = [], []
    span = config.full_separation - config.min_separation
    for lab, m, b in zip(labs, masks, bright):
        lip_ab = lab[m][:, 1:]
        skin_ab = lab[_away_from(m, 2) & b][:, 1:]
        sep = _separation(lip_ab, skin_ab) if m.sum() >= 20 else 0.0
        step = float(np.linalg.norm(lip_ab.mean(0) - skin_ab.mean(0))) if m.sum() >= 20 else 0.0
        if step < config.min_chroma_step:
            sep = min(sep, config.min_separation)  # a difference within sensor noise is no lip
        seps.append(sep)
        confs.append(float(np.clip((sep - config.min_separation) / span, 0.0, 1.0)))
    if max(confs) <= 0.0:
        best = max(seps)
        raise NoLipsError(
            "no lip-coloured region unlike the skin in any frame (best separation d' = "
            f"{best:.2f}, {config.min_separation} needed): a covered lens, a grey image, or the mouth "
            "not in the middle of the frame? Paint masks and use --masks instead.")
    lip_all = np.concatenate([lab[m] for lab, m in zip(labs, masks) if m.any()])
    skin_all = np.concatenate([lab[_away_from(m, 2) & b] for lab, m, b in zip(labs, masks, bright)])
    return AutoMasks(tuple(masks), tuple(confs), tuple(seps), lip_all.mean(0), skin_all.mean(0))


def evenly_spaced(n_items: int, n_wanted: int) -> list[int]:
    """Indices of ``n_wanted`` items spread evenly over ``n_items`` (all when there are fewer)."""
    if n_items <= n_wanted:
        return list(range(n_items))
    return sorted({int(round(k * (n_items - 1) / (n_wanted - 1))) for k in range(n_wanted)}) if n_wanted > 1 else [0]


def auto_labelled(names, images, notes=None):
    """Frames with automatic masks: (kept :class:`~.thresholds.LabelledFrame` s, AutoMasks of all
    given frames).

    Frames whose confidence is below :data:`MIN_CONFIDENCE` are left out (each named in ``notes``).
    Raises :class:`~lipcap.calibration.auto_masks.NoLipsError` when none is left.
    """
    found = auto_lip_masks(images)
    kept = [LabelledFrame(n, img, m) for n, img, m, c in zip(names, images, found.masks, found.confidence)
            if c >= MIN_CONFIDENCE]
    dropped = [f"{n} ({c:.2f})" for n, c in zip(names, found.confidence) if c < MIN_CONFIDENCE]
    if notes is not None and dropped:
        notes.append(f"left out, confidence below {MIN_CONFIDENCE}: " + ", ".join(dropped))
    if not kept:
        raise NoLipsError(f"no frame's lips were found with confidence ≥ {MIN_CONFIDENCE} "
                          f"(best {max(found.confidence):.2f}); paint masks and use --masks")
    return kept, found
