"""A lip colour classifier learnt at calibration: lip probability per colour, by table lookup.

The paper's HSI box accepts a cuboid of hue, saturation and intensity. Real
lips and the skin around them overlap in every single channel and differ in
a direction of colour space the box cannot follow, so on real faces the box
both leaks into skin and eats into lip (mask IoU 0.80-0.89 on the py-feat
clip). This classifier models the colours instead:

- colours in float CIE L*a*b* (OpenCV's definition, L* 0-100), where lips
  differ from skin mainly in a* (redness) and from teeth and the mouth
  cavity in L*;
- a Gaussian mixture for lip pixels and one for everything else in the ROI
  (skin, shadows, teeth, cavity), fitted by EM on the calibration frames;
- the posterior ``P(lip | colour)`` with the calibration's lip fraction as
  prior, computed once for all 2^24 colours into a 16 MiB table of bytes
  (0-255). At run time a frame costs the same gather as the HSI table, then
  an optional light blur of the probabilities (neighbouring pixels agree, a
  lone pixel does not make a notch) and a comparison with the threshold.

Colours: BGR uint8, table index ``B | G << 8 | R << 16`` (a little-endian BGRA
pixel read as uint32).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np

from lipcap.canonical import digest
from lipcap.errors import DatasetError

from . import kernels
from .validate import check_bgr_image

KINDS = ("hsi-box", "lab-gmm")
EDGE_PLANES = ("probability", "luma")
CORNERS = ("mask", "valley")
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class GaussianMixture:
    """A mixture of full-covariance Gaussians in L*a*b*.

    Attributes
    ----------
    weights : tuple of K floats
        Mixing weights, summing to 1.
    means : tuple of K (L*, a*, b*) triples
    covariances : tuple of K 3×3 matrices (row tuples)
        Symmetric positive definite.
    """

    weights: tuple[float, ...]
    means: tuple[tuple[float, float, float], ...]
    covariances: tuple[tuple[tuple[float, float, float], tuple[float, float, float],
                             tuple[float, float, float]], ...]

    def __post_init__(self) -> None:
        k = len(self.weights)
        if k == 0 or len(self.means) != k or len(self.covariances) != k:
            raise ValueError(f"a mixture needs as many means and covariances as weights, got "
                             f"{k}, {len(self.means)}, {len(self.covariances)}")
        w = np.asarray(self.weights)
        if not (np.all(np.isfinite(w)) and np.all(w >= 0) and abs(w.sum() - 1.0) < 1e-6):
            raise ValueError(f"mixture weights must be >= 0 and sum to 1, got {self.weights}")
        for c in self.covariances:
            m = np.asarray(c, dtype=np.float64)
            if not np.all(np.isfinite(m)) or not np.allclose(m, m.T, atol=1e-9):
                raise ValueError("each covariance must be a finite symmetric 3×3 matrix")
            if np.linalg.eigvalsh(m).min() <= 0:
                raise ValueError("each covariance must be positive definite")

    def mahalanobis2(self, x: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance of colours ``x`` (M, 3) to the nearest component; (M,)."""
        out = np.full(len(x), np.inf)
        for mu, cov in zip(self.means, self.covariances):
            z = np.linalg.inv(np.linalg.cholesky(np.asarray(cov))) @ (x - np.asarray(mu)).T
            np.minimum(out, (z * z).sum(axis=0), out=out)
        return out

    def log_density(self, x: np.ndarray) -> np.ndarray:
        """Log probability density of colours ``x`` (M, 3) in L*a*b*; returns (M,)."""
        parts = []
        for w, mu, cov in zip(self.weights, self.means, self.covariances):
            parts.append(math.log(max(w, 1e-300)) + _log_gauss(x, np.asarray(mu), np.asarray(cov)))
        return _logsumexp(np.stack(parts))


@dataclass(frozen=True)
class ColourClassifier:
    """Lip vs other colour models and how their posterior becomes a mask.

    Attributes
    ----------
    kind : str
        ``"lab-gmm"`` (the only learnt kind; ``"hsi-box"`` is the absence of a classifier).
    lip, other : GaussianMixture
        Colour models of lip pixels and of every other ROI pixel.
    prior : float
        Fraction of lip pixels in the calibration ROIs, in (0, 1).
    threshold : float
        A pixel is lip when its (smoothed) posterior is at least this, in (0, 1).
    smooth_sigma : float
        Gaussian blur of the posterior map before the threshold, pixels (0: none).
    edge_plane : str
        Where the contour's sub-pixel edges are found: ``"probability"`` (the
        posterior map: real lips, whose luma edge has shadows of its own) or
        ``"luma"`` (sharp edges whose chroma is blurred by 4:2:0 subsampling);
        calibration picks the one that reproduces its masks' outlines better.
    gate : float or None
        A colour is lip only within this squared Mahalanobis distance of a lip
        component (e.g. 12.84: the 99.5 % ellipsoid of a 3-D Gaussian); None:
        no gate. Off by default: the lip model of a dozen frames is tighter than
        the next frames' lips.
    corners : str
        Where the contour's mouth corners are put: ``"mask"`` (the lip mask's last columns,
        as files written before this choice existed say by omission) or ``"valley"`` (the end
        of the dark line between the lips where it reaches beyond the mask:
        :mod:`lipcap.host.corners`; what calibration writes).
    """

    lip: GaussianMixture
    other: GaussianMixture
    prior: float
    threshold: float = 0.5
    smooth_sigma: float = 0.0
    edge_plane: str = "probability"
    gate: Optional[float] = None
    kind: str = "lab-gmm"
    corners: str = "mask"

    def __post_init__(self) -> None:
        if self.kind != "lab-gmm":
            raise ValueError(f"classifier kind must be 'lab-gmm', got {self.kind!r}")
        if not 0.0 < self.prior < 1.0:
            raise ValueError(f"prior must be in (0, 1), got {self.prior}")
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(f"threshold must be in (0, 1), got {self.threshold}")
        if self.gate is not None and not self.gate > 0:
            raise ValueError(f"gate must be > 0, got {self.gate}")
        if self.edge_plane not in EDGE_PLANES:
            raise ValueError(f"edge_plane must be one of {', '.join(EDGE_PLANES)}, got {self.edge_plane!r}")
        if self.corners not in CORNERS:
            raise ValueError(f"corners must be one of {', '.join(CORNERS)}, got {self.corners!r}")
        if not (0.0 <= self.smooth_sigma <= 5.0):
            raise ValueError(f"smooth_sigma must be within [0, 5] pixels, got {self.smooth_sigma}")

    def posterior(self, lab: np.ndarray) -> np.ndarray:
        """``P(lip | colour)`` of L*a*b* colours ``(M, 3)``; returns (M,) in [0, 1].

        Zero outside every lip component's ``gate`` ellipsoid when there is a gate.
        """
        llr = self.lip.log_density(lab) - self.other.log_density(lab)
        llr += math.log(self.prior / (1.0 - self.prior))
        p = 1.0 / (1.0 + np.exp(-np.clip(llr, -50.0, 50.0)))
        if self.gate is not None:
            p[self.lip.mahalanobis2(lab) > self.gate] = 0.0
        return p

    def identity(self) -> str:
        """Stable digest of what the posterior depends on (the table cache's key: the threshold,
        smoothing, edge plane and corners do not change the table)."""
        from lipcap.typedconfig import to_dict  # the ground module; imported here to keep this one light

        d = to_dict(self)
        return digest("lipcap.colour-classifier/1", {k: d[k] for k in ("lip", "other", "prior", "gate", "kind")})


def bgr_to_lab(bgr: np.ndarray) -> np.ndarray:
    """Float CIE L*a*b* (L* 0-100) of BGR uint8 colours of any shape (..., 3)."""
    shape = bgr.shape
    flat = np.ascontiguousarray(bgr.reshape(-1, 1, 3))
    return cv2.cvtColor(flat.astype(np.float32) * np.float32(1 / 255), cv2.COLOR_BGR2LAB).reshape(shape)


def _log_gauss(x: np.ndarray, mu: np.ndarray, cov: np.ndarray) -> np.ndarray:
    chol = np.linalg.cholesky(cov)
    z = np.linalg.inv(chol) @ (x - mu).T  # (3, M): whitened colours
    log_det = 2.0 * np.log(np.diag(chol)).sum()
    return -0.5 * ((z * z).sum(axis=0) + log_det + 3 * _LOG_2PI)


def _logsumexp(a: np.ndarray) -> np.ndarray:
    top = a.max(axis=0)
    return top + np.log(np.exp(a - top).sum(axis=0))


def fit_mixture(x: np.ndarray, k: int, seed: int = 0, iters: int = 60, reg: float = 0.05) -> GaussianMixture:
    """Fit a ``k``-component Gaussian mixture to colours ``x`` (M, 3) by EM.

    Deterministic for a given ``seed`` (k-means++ start). ``reg`` (L*a*b² units)
    is added to every covariance's diagonal: the sensor's quantisation floor,
    which keeps a component on a flat patch of colour from collapsing.

    Raises
    ------
    DatasetError
        With fewer than ``10 k`` samples.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) < 10 * k:
        raise DatasetError(f"too few colour samples to model ({len(x)}, need >= {10 * k})")
    rng = np.random.default_rng(seed)
    centres = [x[rng.integers(len(x))]]
    for _ in range(1, k):  # k-means++: far colours are likelier starts
        d2 = np.min([((x - c) ** 2).sum(1) for c in centres], axis=0)
        centres.append(x[rng.choice(len(x), p=d2 / d2.sum())] if d2.sum() > 0 else x[rng.integers(len(x))])
    mu = np.array(centres)
    resp = np.eye(k)[np.argmin(((x[:, None] - mu[None]) ** 2).sum(2), axis=1)]
    eye = np.eye(3) * reg
    prev = -np.inf
    for _ in range(iters):
        nk = resp.sum(0) + 1e-9
        w = nk / nk.sum()
        mu = (resp.T @ x) / nk[:, None]
        cov = np.empty((k, 3, 3))
        for j in range(k):
            d = x - mu[j]
            cov[j] = (resp[:, j, None] * d).T @ d / nk[j] + eye
        logp = np.stack([np.log(w[j]) + _log_gauss(x, mu[j], cov[j]) for j in range(k)])
        total = _logsumexp(logp)
        resp = np.exp(logp - total).T
        ll = float(total.mean())
        if ll - prev < 1e-6:
            break
        prev = ll
    cov = 0.5 * (cov + cov.transpose(0, 2, 1))
    return GaussianMixture(tuple(float(v) for v in w / w.sum()),
                           tuple(tuple(float(v) for v in m) for m in mu),
                           tuple(tuple(tuple(float(v) for v in row) for row in c) for c in cov))


_GRID = 65  # colour levels per channel where the posterior is evaluated (every ~4th level)


def _upsample(grid: np.ndarray, axis: int) -> np.ndarray:
    """Linear interpolation of ``grid`` along ``axis`` from ``_GRID`` levels spanning 0-255 to all 256."""
    pos = np.arange(256) * ((_GRID - 1) / 255.0)
    i0 = np.minimum(pos.astype(np.int64), _GRID - 2)
    f = (pos - i0).astype(np.float32)
    shape = [1, 1, 1]
    shape[axis] = 256
    f = f.reshape(shape)
    return np.take(grid, i0, axis=axis) * (1 - f) + np.take(grid, i0 + 1, axis=axis) * f


_REFINE = 8  # cells whose corners differ by more than this (of 255) are evaluated colour by colour


def _exact(clf: ColourClassifier, bgr: np.ndarray) -> np.ndarray:
    return np.round(clf.posterior(bgr_to_lab(bgr).astype(np.float64)) * 255.0).astype(np.uint8)


_TABLES: dict[str, np.ndarray] = {}  # identity → table, the newest few (16 MiB each)


def _table(clf: ColourClassifier) -> np.ndarray:
    key = clf.identity()
    if key not in _TABLES:
        while len(_TABLES) >= 4:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[key] = _build_table(clf)
    return _TABLES[key]


def _build_table(clf: ColourClassifier) -> np.ndarray:
    """The 2^24 table of ``round(255 P(lip))``, index ``B | G << 8 | R << 16``.

    The posterior is evaluated on a 65³ grid of colours and interpolated
    (trilinear) to every colour; grid cells where it changes steeply (the
    decision boundary of tight colour models) are then evaluated colour by
    colour. About a second instead of the ~10 s of 2^24 evaluations.
    """
    levels = np.round(np.linspace(0.0, 255.0, _GRID)).astype(np.int64)
    r, g, b = np.meshgrid(levels, levels, levels, indexing="ij")
    bgr = np.stack([b, g, r], axis=-1).reshape(-1, 3).astype(np.uint8)
    p = clf.posterior(bgr_to_lab(bgr).astype(np.float64)).astype(np.float32).reshape(_GRID, _GRID, _GRID)
    # Levels are rounded to integers on the grid; the interpolation treats them as evenly spaced.
    table = np.round(_upsample(_upsample(_upsample(p, 2), 1), 0).reshape(-1) * np.float32(255.0))
    table = table.astype(np.uint8)
    corners = np.stack([p[i : _GRID - 1 + i, j : _GRID - 1 + j, k : _GRID - 1 + k]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    steep = np.argwhere((corners.max(0) - corners.min(0)) * 255.0 > _REFINE)  # (M, 3) cell (r, g, b)
    if steep.size:
        off = np.arange(5)
        lo, hi = levels[steep], levels[steep + 1]  # cell spans [lo, hi) (the last one includes 255)
        hi = np.where(hi == 255, 256, hi)
        cr, cg, cb = (lo[:, a, None] + off[None, :] for a in range(3))
        okr, okg, okb = (c < hi[:, a, None] for a, c in enumerate((cr, cg, cb)))
        keep = okr[:, :, None, None] & okg[:, None, :, None] & okb[:, None, None, :]
        shape = keep.shape
        code = ((np.broadcast_to(cr[:, :, None, None], shape) << 16)
                | (np.broadcast_to(cg[:, None, :, None], shape) << 8)
                | np.broadcast_to(cb[:, None, None, :], shape))[keep]
        code = np.unique(code)
        colours = np.stack([code & 0xFF, (code >> 8) & 0xFF, code >> 16], axis=-1).astype(np.uint8)
        for start in range(0, len(code), 1 << 20):
            table[code[start : start + (1 << 20)]] = _exact(clf, colours[start : start + (1 << 20)])
    table.setflags(write=False)
    return table


class ProbabilityLUT:
    """Lip mask (and probability map) of BGR crops through a classifier's 2^24 table.

    The table is built once per classifier and process (a few seconds) and shared
    by every lookup made with that classifier.

    Parameters
    ----------
    clf : ColourClassifier
    """

    def __init__(self, clf: ColourClassifier) -> None:
        self.classifier = clf
        self._table = _table(clf)
        self.cut = int(math.ceil(clf.threshold * 255.0 - 1e-9))  # lip where probability ×255 >= cut

    def probability(self, image: np.ndarray) -> np.ndarray:
        """Lip probability ×255 of each pixel, (H, W) uint8, smoothed as the classifier says."""
        check_bgr_image(image)
        p = kernels.lookup_bgr(image, self._table, np.empty(image.shape[:2], np.uint8), 256)[0]
        if self.classifier.smooth_sigma > 0:
            p = cv2.GaussianBlur(p, (0, 0), self.classifier.smooth_sigma)
        return p

    def plane_and_candidates(self, image: np.ndarray, reach: int) -> tuple[np.ndarray, np.ndarray]:
        """The lip-candidate mask, (H, W) bool, equal to ``probability(image) >= cut``, and the
        probability plane, (H, W) uint8, equal to :meth:`probability` within ``reach`` pixels of
        every candidate (elsewhere unsmoothed and below the cut).

        The smoothing is a weighted mean, so a pixel whose neighbourhood holds no unsmoothed
        value at or above the cut stays below it: only the box round those values, grown by
        the kernel, needs smoothing. On a rig view that box is the mouth, a fraction of the ROI.
        """
        check_bgr_image(image)
        p, (x, y, x1, y1) = kernels.lookup_bgr(image, self._table, np.empty(image.shape[:2], np.uint8),
                                               self.cut)
        sigma = self.classifier.smooth_sigma
        if sigma > 0:
            w, h = x1 - x + 1, y1 - y + 1
            if x1 >= x:
                r = (int(round(sigma * 6 + 1)) | 1) // 2  # radius of OpenCV's 8-bit kernel: cvRound(6σ + 1) | 1 taps
                hh, ww = p.shape
                grow = r + reach  # exact out to here …
                ix0, iy0 = max(x - grow, 0), max(y - grow, 0)
                ix1, iy1 = min(x + w + grow, ww), min(y + h + grow, hh)
                wx0, wy0 = max(ix0 - r, 0), max(iy0 - r, 0)  # … when smoothed with r more round it
                wx1, wy1 = min(ix1 + r, ww), min(iy1 + r, hh)
                if (wx1 - wx0) * (wy1 - wy0) > 0.6 * p.size:
                    p = cv2.GaussianBlur(p, (0, 0), sigma)
                else:
                    part = cv2.GaussianBlur(p[wy0:wy1, wx0:wx1], (0, 0), sigma,
                                            borderType=cv2.BORDER_REFLECT_101 | cv2.BORDER_ISOLATED)
                    p[iy0:iy1, ix0:ix1] = part[iy0 - wy0 : iy1 - wy0, ix0 - wx0 : ix1 - wx0]
        return p, p >= self.cut

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """Lip-candidate mask, (H, W) bool."""
        return self.probability(image) >= self.cut


#: A vertical run of mask pixels at most this tall is a thin lip: all of it is learnt from (see
#: :func:`fit_classifier`). In pixels, not a share of the mouth, like the 1 px erosion it spares:
#: a run of n pixels keeps n - 2 of them. Chosen before measuring, as the height of a thin upper
#: lip in a 320×240 view; 6-10 px all help the FG-NET stills (``lipcap footage evaluate``).
THIN_LIP_PX = 6


def thin_runs(mask: np.ndarray, max_height: int) -> np.ndarray:
    """Pixels of a mask's vertical runs at most ``max_height`` pixels tall.

    Parameters
    ----------
    mask : ndarray, shape (H, W), bool
    max_height : int
        0: none.

    Returns
    -------
    ndarray, shape (H, W), bool
        ``True`` where a pixel of ``mask`` belongs to a run of consecutive mask pixels down
        its column (row index increasing) of ``max_height`` or fewer.
    """
    m = np.asarray(mask, dtype=bool)
    h = m.shape[0]
    above, below = np.zeros(m.shape, np.int32), np.zeros(m.shape, np.int32)
    run = np.zeros(m.shape[1], np.int32)
    for y in range(h):  # run length so far from the top (a row at a time, all columns at once)
        run = np.where(m[y], run + 1, 0)
        above[y] = run
    run[:] = 0
    for y in range(h - 1, -1, -1):
        run = np.where(m[y], run + 1, 0)
        below[y] = run
    return m & (above + below - 1 <= max_height)


def fit_classifier(images, masks, k_lip: int = 1, k_other: int = 4, max_samples: int = 20000,
                   seed: int = 0, smooth_sigma: float = 1.0, thin_lip_px: int = THIN_LIP_PX) -> ColourClassifier:
    """Learn a :class:`ColourClassifier` from ROI crops and their lip masks.

    Parameters
    ----------
    images : sequence of ndarray, each (h, w, 3) uint8 BGR
        Calibration crops (ROI pixels only: the "other" model is what surrounds the lips there).
    masks : sequence of ndarray, each (h, w) bool
        Lip pixels of each crop.
    k_lip, k_other : int
        Mixture components: lips (lit and shaded), other (skin, shadow, teeth, cavity).
    max_samples : int
        Colours drawn (seeded) from each class for EM.
    smooth_sigma : float
        Stored blur of the posterior map (pixels).
    thin_lip_px : int
        Where a column's lip pixels form a run this tall or less, the whole run is lip samples.

    The pixels one step from the mask's edge are left out of both classes: they mix lip and
    skin, and belong to neither model. Except where the lip is thin (``thin_lip_px``): a 2-4 px
    upper lip is nearly all edge, and without its edge pixels the lip model learns only the
    lower lip's colour and calls a pale upper lip skin (FG-NET stills: the contour then
    follows the teeth).

    Raises
    ------
    DatasetError
        If either class has too few pixels.
    """
    rng = np.random.default_rng(seed)
    kernel = np.ones((3, 3), np.uint8)
    lip, other = [], []
    for img, m in zip(images, masks):
        m8 = m.astype(np.uint8)
        lab = bgr_to_lab(img).reshape(-1, 3)
        keep = cv2.erode(m8, kernel).astype(bool)
        if thin_lip_px > 0:
            keep |= thin_runs(m, thin_lip_px)
        lip.append(lab[keep.ravel()])
        other.append(lab[~cv2.dilate(m8, kernel).ravel().astype(bool)])
    lip_x, other_x = np.concatenate(lip), np.concatenate(other)
    if len(lip_x) < 100 or len(other_x) < 100:
        raise DatasetError(f"too few pixels to learn lip colours from ({len(lip_x)} lip, {len(other_x)} other; "
                           "need 100 of each): are the masks empty or the ROI all lip?")
    prior = len(lip_x) / (len(lip_x) + len(other_x))

    def draw(x):
        return x if len(x) <= max_samples else x[rng.choice(len(x), max_samples, replace=False)]

    return ColourClassifier(fit_mixture(draw(lip_x), k_lip, seed), fit_mixture(draw(other_x), k_other, seed + 1),
                            prior=float(prior), smooth_sigma=float(smooth_sigma))
