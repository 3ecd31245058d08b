"""Edge profiles: where the speaker's own outline lies in the image across it, learnt at calibration.

The lip classifier says which pixels have lip colour; a person drawing the
outline puts it at the vermilion border, which on real lips is not where the
lip probability crosses a fixed level: the lower lip's soft edge fades over
its own shadow, the cupid's bow has a pale rim, the corners are shaded
(py-feat clip: per-frame edge biases of ±2 px). An active shape model (Cootes
et al.) learns instead what the image looks like across the outline at each
place round the mouth, and moves a contour to where the image looks so:

1. **Learning** (:func:`fit_profiles`, at calibration). Each calibration
   outline (hand-drawn, or the outline of a painted mask) is resampled to
   ``points`` places: half along the upper lip from the left corner, half back
   along the lower one, evenly by arc length, so a place is the same part of
   the mouth in every frame. At each place the BGR colour is sampled along the
   outward normal at ``-half … +half`` pixels (bilinear); each channel's mean
   over the profile is subtracted (a profile is a colour *change*, not a
   level: the lighting adaptation handles levels). The model keeps, per place,
   the mean profile over the frames, and one variance per sample and channel
   pooled over places and frames (a dozen frames cannot give a covariance per
   place).
2. **Search** (:func:`fit_contour`, each frame, after the column scan, corner
   step and shape fit). At
   each place of the frame's contour the profile is sampled at every shift
   ``-search … +search`` along the normal; the shift whose profile is nearest
   the model's (variance-weighted squared distance) wins, refined to a
   fraction of a pixel by a parabola through its neighbours. A place whose
   best profile is still far from the model's (``gate``) has no say: it takes
   its neighbours' smoothed shift (and stays put where they have no say either).
   The shifts are smoothed round the mouth (a Gaussian of ``smooth`` places: neighbouring
   places of a lip edge move together, a lone pixel does not make a notch),
   spread to every contour point and applied along the points' normals; the
   two halves are resampled by arc length again (point 0 the left corner,
   ``N/2`` the right one). ``iterations`` rounds.

A contour moves at most ``search × iterations`` pixels, so a mask that missed
a lip altogether is not rescued: this refines where the edge lies, it does not
find a lost lip. Calibration keeps the profiles only where they bring its own
frames' contours closer to their outlines, each frame scored with profiles
learnt from the others, by a margin (:mod:`lipcap.calibration.thresholds`): on the sharp
synthetic faces the column scan is already within 0.1 px and they are left out.

The extraction searches the ROI crop (all an OAK sends): beyond its border the
edge pixels repeat, so lips the ROI cuts look unlike the speaker's and are
refused; their mask still touches the border (``at_roi_edge``), which is what a
followed ROI moves towards (:attr:`lipcap.host.extract.Extraction.has_lip_regions`).

Coordinates: ``x`` = column, ``y`` = row, pixel centres at integers; contours
are in the coordinates of the image handed in, in the point order of
:func:`lipcap.host.contour.outer_contour`.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from lipcap.errors import DatasetError, InputArrayError

from . import kernels
from .validate import check_bgr_image

#: Places round the mouth (even), samples each side of the edge, shifts tried each side.
POINTS, HALF, SEARCH = 50, 6, 5


@dataclass(frozen=True)
class EdgeProfiles:
    """A speaker's edge profile model (see the module docstring).

    Attributes
    ----------
    points : int
        Places round the mouth, M (even: M/2 along each lip).
    half : int
        Samples each side of the edge, L (profiles are 2L + 1 long).
    search : int
        Shifts tried each side of the current edge per round, S (pixels).
    mean : tuple of M (2L + 1) 3 floats
        Mean BGR profile per place, each channel's profile mean removed; (M, 2L + 1, 3) flattened.
    inv_var : tuple of (2L + 1) 3 floats
        Inverse pooled variance per sample and channel, (2L + 1, 3) flattened; > 0.
    iterations : int
        Search rounds per frame.
    gate : float
        A place whose best profile lies farther than this from the model's (variance-weighted squared
        distance per sample and channel; about 1 at the calibration's outlines) has no edge like the
        speaker's within reach (an open mouth's thin lip over the cavity, a hand, a profile the
        calibration never showed): its own shift does not count, it moves with its neighbours'
        smoothed shift, or not at all where they too are beyond the gate.
    smooth : float
        Gaussian smoothing of the shifts round the mouth, in places (0: none).
    misfit_max : float
        A frame whose places, after the search, match the model this badly (the median distance,
        in the units of ``gate``) shows lips unlike the speaker's: a lip the mask missed, another
        mouth shape or light than the calibration ever saw. It is reported without lips (held by a
        run) rather than sent as a wrong shape.
    n_frames : int
        Frames the model was learnt from.
    """

    points: int
    half: int
    search: int
    mean: tuple[float, ...]
    inv_var: tuple[float, ...]
    iterations: int = 2
    gate: float = 5.0
    smooth: float = 2.0
    misfit_max: float = 2.0
    n_frames: int = 0

    def __post_init__(self) -> None:
        for name in ("points", "half", "search", "iterations", "n_frames"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{name} must be an integer, got {v!r}")
        if not (isinstance(self.mean, tuple) and isinstance(self.inv_var, tuple)):
            raise ValueError("mean and inv_var must be tuples of floats")
        if self.n_frames < 0:
            raise ValueError(f"n_frames must be >= 0, got {self.n_frames}")
        if self.points < 4 or self.points % 2:
            raise ValueError(f"points must be an even number >= 4, got {self.points}")
        if not (1 <= self.half <= 32 and 1 <= self.search <= 32 and 1 <= self.iterations <= 10):
            raise ValueError(f"need 1 <= half, search <= 32 and 1 <= iterations <= 10, got half {self.half}, "
                             f"search {self.search}, iterations {self.iterations}")
        if not (self.gate > 0 and math.isfinite(self.gate)):
            raise ValueError(f"gate must be a finite number > 0, got {self.gate}")
        if not (self.misfit_max > 0 and math.isfinite(self.misfit_max)):
            raise ValueError(f"misfit_max must be a finite number > 0, got {self.misfit_max}")
        if not (0.0 <= self.smooth <= self.points):
            raise ValueError(f"smooth must be within [0, points], got {self.smooth}")
        t = 2 * self.half + 1
        if len(self.mean) != self.points * t * 3 or len(self.inv_var) != t * 3:
            raise ValueError(f"profile model of {self.points} places and {t}-sample profiles needs "
                             f"{self.points * t * 3} means and {t * 3} inverse variances, got "
                             f"{len(self.mean)} and {len(self.inv_var)}")
        # Checked as the search uses them: float32 (a value finite in float64 may not be there).
        with np.errstate(over="ignore", under="ignore"):
            mean, inv_var = np.asarray(self.mean, np.float32), np.asarray(self.inv_var, np.float32)
        if not np.isfinite(mean).all():
            raise ValueError("profile means must be finite (as float32)")
        if not (np.isfinite(inv_var).all() and (inv_var > 0).all()):
            raise ValueError("inverse variances must be finite and > 0 (as float32)")

    @functools.cached_property
    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(mean (M, 2L+1, 3), inv_var (2L+1, 3))`` as float32 arrays (made once: a frame must not
        pay for turning two thousand floats into an array)."""
        t = 2 * self.half + 1
        mean = np.asarray(self.mean, np.float32).reshape(self.points, t, 3)
        inv_var = np.asarray(self.inv_var, np.float32).reshape(t, 3)
        mean.setflags(write=False)
        inv_var.setflags(write=False)
        return mean, inv_var


def _check_contour(contour: np.ndarray, what: str = "contour") -> np.ndarray:
    c = np.asarray(contour, np.float64)
    if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] < 4 or c.shape[0] % 2 or not np.isfinite(c).all():
        raise InputArrayError(f"{what} must be finite with shape (N, 2), N even and >= 4, got {c.shape}")
    return c


def resample_halves(contour: np.ndarray, n: int) -> np.ndarray:
    """A contour in :func:`~lipcap.host.contour.outer_contour`'s order resampled to ``n`` points
    (even), ``n/2`` evenly by arc length along each half: (n, 2)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 4 or n % 2:
        raise InputArrayError(f"points must be an even number >= 4, got {n!r}")
    c = _check_contour(contour)
    loop = np.vstack([c, c[:1]])
    return kernels.resample_loop(np.ascontiguousarray(loop[:, 0]), np.ascontiguousarray(loop[:, 1]),
                                 c.shape[0] // 2, n // 2)


def outward_normals(contour: np.ndarray) -> np.ndarray:
    """Unit normals of a closed contour (N, 2), pointing out of the mouth: (N, 2).

    The tangent at a point is the chord between its two neighbours; the normal's side is chosen by
    the loop's orientation (signed area), so either direction of travel gives outward normals.
    """
    return kernels.loop_normals(np.ascontiguousarray(contour, np.float64))


def _sample(image: np.ndarray, points: np.ndarray, normals: np.ndarray, first: int, count: int) -> np.ndarray:
    """Bilinear BGR samples at ``points + o × normal`` for ``o = first … first + count - 1``:
    (M, count, 3) float32 (edge pixels repeat beyond the image)."""
    return kernels.normal_samples(image, np.ascontiguousarray(points, np.float64),
                                  np.ascontiguousarray(normals, np.float64), int(first), int(count))


def _centred(profiles: np.ndarray) -> np.ndarray:
    return profiles - profiles.mean(axis=-2, keepdims=True)


def fit_profiles(images: Sequence[np.ndarray], outlines: Sequence[np.ndarray], points: int = POINTS,
                 half: int = HALF, search: int = SEARCH) -> EdgeProfiles:
    """Learn :class:`EdgeProfiles` from calibration images and their lip outlines.

    Parameters
    ----------
    images : sequence of ndarray, each (H, W, 3) uint8 BGR
    outlines : sequence of ndarray, each (N_i, 2) float
        Each image's outer lip outline in its pixel coordinates, in
        :func:`~lipcap.host.contour.outer_contour`'s order (N_i even).
    points, half, search : int
        See :class:`EdgeProfiles`.

    Raises
    ------
    DatasetError
        With fewer than two frames, or as many images as outlines not given.
    InputArrayError
        On a malformed image or outline.
    ValueError
        On ``points``, ``half`` or ``search`` out of :class:`EdgeProfiles`' ranges.
    """
    images, outlines = list(images), list(outlines)
    if len(images) != len(outlines):
        raise DatasetError(f"{len(images)} images but {len(outlines)} outlines to learn edge profiles from")
    if len(images) < 2:
        raise DatasetError(f"edge profiles need at least 2 outlined frames, got {len(images)}")
    samples = []
    for img, outline in zip(images, outlines):
        check_bgr_image(img)
        p = resample_halves(_check_contour(outline, "an outline"), points)
        samples.append(_centred(_sample(img, p, outward_normals(p), -half, 2 * half + 1)))
    x = np.asarray(samples, np.float64)  # (K, M, T, 3)
    mean = x.mean(axis=0)
    var = ((x - mean) ** 2).mean(axis=(0, 1))
    var = var + 1e-3 * float(var.mean()) + 1e-6  # a sample that never varied must not dominate
    return EdgeProfiles(points, half, search, tuple(float(v) for v in mean.ravel()),
                        tuple(float(v) for v in (1.0 / var).ravel()), n_frames=len(images))


def _gaussian_loop(d: np.ndarray, sigma: float) -> np.ndarray:
    """``d`` (M,) smoothed by a Gaussian of ``sigma`` places, round the closed loop."""
    if sigma <= 0:
        return d
    r = min(math.ceil(3 * sigma), d.size // 2)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    return np.convolve(np.concatenate([d[-r:], d, d[:r]]) if r else d, k, mode="valid")


def profile_shifts(image: np.ndarray, contour: np.ndarray, profiles: EdgeProfiles) -> tuple[np.ndarray, np.ndarray]:
    """Best shift along the outward normal at each of the model's places, before smoothing.

    Returns
    -------
    shift : ndarray, shape (M,)
        Pixels, positive outwards, within ``±search``.
    distance : ndarray, shape (M,)
        The best profile's variance-weighted squared distance from the model's, per sample and
        channel (about 1 for a profile like the calibration's).
    """
    mean, inv_var = profiles.arrays
    half, search = profiles.half, profiles.search
    p = resample_halves(contour, profiles.points)
    s = _sample(image, p, outward_normals(p), -half - search, 2 * (half + search) + 1)
    return kernels.profile_search(s, mean, inv_var, search)


@dataclass(frozen=True)
class ProfileFit:
    """Result of :func:`fit_contour`.

    Attributes
    ----------
    contour : ndarray, shape (N, 2), float64
        The refined contour.
    misfit : float
        Median over the places of their best profile's distance in the last round, i.e. at the
        best shifts before they were smoothed and applied (the units of :attr:`EdgeProfiles.gate`;
        about 0.2-0.9 on real held-out frames whose lips the mask found); inf when a round gave
        anything not finite.
    """

    contour: np.ndarray
    misfit: float

    def refused(self, profiles: EdgeProfiles) -> bool:
        """Whether the lips look too unlike the speaker's to be sent (``misfit > misfit_max``)."""
        return not self.misfit <= profiles.misfit_max


def refine_contour(image: np.ndarray, contour: np.ndarray, profiles: EdgeProfiles) -> np.ndarray:
    """The contour of :func:`fit_contour`."""
    return fit_contour(image, contour, profiles).contour


def fit_contour(image: np.ndarray, contour: np.ndarray, profiles: EdgeProfiles) -> ProfileFit:
    """Move a contour to where the image across it looks like the speaker's outline (module docstring).

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR image the contour was found in.
    contour : ndarray, shape (N, 2), float
        ``(x, y)`` in the image's pixels, :func:`~lipcap.host.contour.outer_contour`'s order, N even.
    profiles : EdgeProfiles

    Returns
    -------
    ProfileFit
        The refined contour, same order, each point moved at most ``search × iterations`` pixels,
        and how well it matched (should a round give anything not finite: the contour before that
        round, with an infinite misfit, which a caller refuses).

    Raises
    ------
    InputArrayError
        On a malformed image or contour.
    """
    check_bgr_image(image)
    c = _check_contour(contour)
    n, m = c.shape[0], profiles.points
    # Place j sits at fraction j/M of the loop's point order, point i at i/N.
    at = np.arange(n) * (m / n)
    misfit = math.inf
    for _ in range(profiles.iterations):
        d, distance = profile_shifts(image, c, profiles)
        misfit = float(np.median(distance))
        # Places with no edge like the speaker's within reach do not pull their neighbours: they move with them.
        w = (distance <= profiles.gate).astype(np.float64)
        ws = _gaussian_loop(w, profiles.smooth)
        d = np.where(ws > 0.05, _gaussian_loop(d * w, profiles.smooth) / np.maximum(ws, 1e-9), 0.0)
        d = np.interp(at, np.arange(m + 1), np.append(d, d[0]))
        moved = c + d[:, None] * outward_normals(c)
        if not np.isfinite(moved).all():
            return ProfileFit(c, math.inf)
        # Near a corner the normals of the two lips turn fast: shifts along them can curl the
        # contour over itself, which no lip does (seen from the front each lip runs left to right).
        c = resample_halves(kernels.monotone_halves(moved), n)
    return ProfileFit(c, misfit)
