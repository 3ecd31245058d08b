"""A lip shape prior learnt from the calibration outlines: spikes the speaker's mouths cannot make are cut.

Before a speaker is enrolled there is no shape model (:mod:`lipcap.host.shape_model`, fitted on
hundreds of the speaker's own contours, in pixels). Calibration has a handful of outlines (clicked
or the outlines of painted masks), too few for a model in pixels once the head turns or the rig
sits a little nearer: shapes are compared up to a **similarity** (shift, rotation, scale) instead,
as an active shape model does (Cootes et al.):

1. **Learning** (:func:`fit_shape_prior`). Each outline is resampled to ``points`` places (half
   along each lip, :func:`lipcap.host.edge_profiles.resample_halves`), centred on its centroid and
   scaled to unit size (root of the summed squared coordinates); the shapes are rotated onto their
   mean in turn until the mean settles (generalised Procrustes analysis). The aligned shapes are
   projected into the tangent plane at the mean and centred there; the prior keeps the mean and
   their first principal directions (orthogonal to the mean: shape, not size) with their standard
   deviations.
2. **Fitting** (:func:`constrain_with_prior`, each frame, after the column scan and the corner
   step). The prior's shape is fitted to the measured edges robustly (:func:`fit_shape`): each
   place of the current fit looks straight up or down to the measured edge in its column (so a
   spike pulls only the places over its columns), the similarity and the shape coefficients
   (free, or held within ``±clip_sd`` standard deviations) are fitted to those targets by weighted least
   squares, and places beyond ``max(floor, k × 1.4826 × MAD)`` of the fit have no weight in the
   next round (the floor shrinking from 8 px by 0.6 a round to ``min_outlier_px``). Then, as in
   :func:`lipcap.host.shape_fit.constrain_edges`, every edge column whose vertical residual from
   the fitted shape's edge exceeds ``max(min_outlier_px, k × 1.4826 × MAD)`` takes that edge, in
   one pass (a replaced edge that would cross the other lip's is held at it), unless more than
   ``MAX_PULLED_IN`` of the columns would be: that is a mouth shape beyond the outlines' range,
   not a spike, and it is left as measured. (Up to ``MAX_REPLACED`` may be replaced, inward
   moves still at most ``MAX_PULLED_IN``, where the fit is a bridged one, below, or every run of
   outward moves begins or ends at a step of the measured edge: a lip the mask missed starts with
   a step and is restored by moving edges outward — the classifier's usual failure on real lips,
   a thin upper lip over a grin's dark corners. A smooth mouth beyond the outlines has no step.)
   Where an edge **jumps** (more than ``JUMP_PX`` between neighbouring columns: a lip the mask
   missed, or a leak into the chin, starts there), the robust fit can settle between the two
   sides. So each run of columns between jumps (at most ``MAX_BRIDGED`` of them; the ends run to
   the corners; none of an edge with more than ``MAX_STEPS`` steps) is also tried as the outlier: bridged by a straight line and the prior fitted to
   that; the fit kept is the one whose median vertical distance to the *measured* edges (all
   columns, both lips) is lowest, a bridged one only when it is below ``BETTER_BY`` of the plain
   fit's (least median of squares over a few structured hypotheses: the prior, fitted to most of
   the mouth, says which side of a jump is lip). The replacement above then uses that fit.
   Every other column keeps its measured sub-pixel edge:
   the prior is far smoother than a lip. Columns are replaced
   only beyond ``min_outlier_px`` (2 px): closer, the prior of a dozen outlines is no better than
   the scan (on sharp synthetic frames a 1 px floor moved the calibration's own contours 16 %
   further from their outlines).

A spike is cut when the lip around it outvotes it: on a lens-shaped test mouth 80 px wide, a
spike 15 px deep is cut back to within 0.4 px over up to 20 columns (a quarter of the lower lip;
beyond 12 the plain fit is torn between lip and spike, and the run between its steps, tried as
the outlier, decides); from 22, the edges are left as measured. An upper lip the mask missed
(its edge 8 px low) over 20 to 30 of the 79 columns is restored to within 1.0 px; over 32 to 34
only partly (its outer columns: a new step), from 35 not at all.
What a mask misses over most of a lip is not recovered either: that is the classifier's part.

Coordinates: ``x`` = column, ``y`` = row, pixel centres at integers; the prior itself has no
units (shapes of unit size), so it holds in any frame the edges are given in.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Optional, Sequence

import numpy as np

from lipcap.errors import DatasetError

from . import kernels
from .contour import LipEdges
from .edge_profiles import resample_halves


#: Places within this of the fit count in the next round (px), the floor shrinking round by round
#: to ``min_outlier_px``: the first rounds cut only gross spikes, whose pull is then gone before
#: the places a spike moved a pixel or two off (often the corners) are judged. A tight floor from
#: the start took their say away for good and the fit, free there, drifted on clean columns.
FIT_FLOOR_PX, FIT_FLOOR_SHRINK = 8.0, 0.6


#: A fit may replace at most this fraction of the edge columns: more is not cutting a spike (a
#: spike is a minority of columns) but disagreeing with a mouth shape beyond the outlines' range
#: (a wider opening than any calibration frame): the edges are then left as measured. The
#: puppet's extremes matter more than the prior's view of them. This bound holds for inward moves
#: (towards the other lip) always, and for all moves unless the fit is a bridged one (below).
MAX_PULLED_IN = 0.15

#: The most of the edge columns a fit may replace where it restores missed lip (a bridged fit,
#: :func:`fit_across_jumps`, or every run of outward moves at a step of the measured edge), as
#: long as at most ``MAX_PULLED_IN`` move inward: a lip the mask missed starts with a step and is
#: restored by outward moves, and a thin
#: upper lip is missed over a quarter of a grin (the py-feat selfie's frame 42: 15.7 % of the
#: columns, 6 of them inward; 1.9 -> 0.8 % of the lip width, session 13). A clean mouth beyond the
#: outlines' range has no step and keeps the single 15 % bound: without that condition a mildly
#: lopsided wide-open mouth had its lower lip pushed up to 12 px into the chin (session 13 review).
MAX_REPLACED = 0.3

#: An edge step between neighbouring columns beyond this (px) starts a run the fit also tries as
#: the outlier. Session 13 (FG-NET stills, held out; py-feat and the selfie unchanged at 8 and 10):
#: 6 px 3.56 -> 3.25 % but the py-feat smile's worst point 4.7 -> 5.8 %; 8 px 3.31 %.
JUMP_PX = 8.0

#: The longest run (fraction of the columns) tried as the outlier: a longer one is most of a lip.
MAX_BRIDGED = 0.4

#: A bridged fit replaces the plain one only when its median residual is at most this fraction
#: of the plain fit's (a clear win, not noise: the runs are tried on the same few columns).
BETTER_BY = 0.8

#: An edge with more steps than this is ragged (noise, a broken mask), not a lip with a leak or a
#: miss (one or two steps each): no run of it is tried. Bounds the extra fits a frame can cost.
MAX_STEPS = 4


@dataclass(frozen=True)
class ShapePrior:
    """A lip shape model of a few calibration outlines, blind to shift, rotation and scale (module docstring).

    Attributes
    ----------
    points : int
        Places round the mouth, M (even; point 0 the left corner, M/2 the right one).
    mean : tuple of 2M floats
        Mean aligned shape ``[x0, y0, x1, y1, …]``: centroid 0, unit size.
    components : tuple of n × 2M floats
        Orthonormal principal directions of the aligned shapes (n may be 0: the mean shape alone).
    std : tuple of n floats
        Each direction's standard deviation over the outlines, > 0.
    n_frames : int
        Outlines it was learnt from.
    clip_sd : float or None
        Coefficients are held within this many standard deviations; None: not held (the default:
        the outlier weights, not a bound on the shape, keep spikes out).
    k, min_outlier_px : float
        A column is an outlier beyond ``max(min_outlier_px, k × robust SD)`` of the fitted edge.
    rounds : int
        Target → weights → pose → shape rounds of the robust fit.
    """

    points: int
    mean: tuple[float, ...]
    components: tuple[float, ...]
    std: tuple[float, ...]
    n_frames: int
    # Free by default: a dozen outlines underestimate a speaker's range, and held to ±3 SD a wide
    # opening beyond them lost its middle columns to a less open shape (the demo's dog r 0.991 →
    # 0.986), held to ±5 still the "open" key shape's (the mapping's residual 0.93 SD instead of < 0.8).
    clip_sd: Optional[float] = None
    k: float = 3.0
    min_outlier_px: float = 2.0
    rounds: int = 6

    def __post_init__(self) -> None:
        for name in ("points", "n_frames", "rounds"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{name} must be an integer, got {v!r}")
        if self.n_frames < 0:
            raise ValueError(f"n_frames must be >= 0, got {self.n_frames}")
        if self.points < 6 or self.points % 2:
            raise ValueError(f"points must be an even number >= 6, got {self.points}")
        if not (1 <= self.rounds <= 20):
            raise ValueError(f"rounds must be within 1..20, got {self.rounds}")
        for name in ("clip_sd", "k", "min_outlier_px"):
            v = getattr(self, name)
            if name == "clip_sd" and v is None:
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        m2 = 2 * self.points
        n = len(self.std)
        if len(self.mean) != m2 or len(self.components) != n * m2:
            raise ValueError(f"a prior of {self.points} places and {n} components needs {m2} means and "
                             f"{n * m2} component values, got {len(self.mean)} and {len(self.components)}")
        mean, comp, std = self.arrays
        if not (np.isfinite(mean).all() and np.isfinite(comp).all() and np.isfinite(std).all()):
            raise ValueError("prior values must be finite")
        if (std <= 0).any():
            raise ValueError("component standard deviations must be > 0")
        if abs(float(mean @ mean) - 1.0) > 1e-3:
            raise ValueError("the prior's mean shape must have unit size")
        if n and not np.allclose(comp @ comp.T, np.eye(n), atol=1e-3):
            raise ValueError("the prior's components must be orthonormal")

    @functools.cached_property
    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(mean (2M,), components (n, 2M), std (n,))`` as float64 arrays, made once."""
        m2 = 2 * self.points
        mean = np.asarray(self.mean, np.float64)
        comp = np.asarray(self.components, np.float64).reshape(len(self.std), m2)
        std = np.asarray(self.std, np.float64)
        for a in (mean, comp, std):
            a.setflags(write=False)
        return mean, comp, std


def _as_complex(shape: np.ndarray) -> np.ndarray:
    return shape[:, 0] + 1j * shape[:, 1]


def _unit(z: np.ndarray) -> np.ndarray:
    z = z - z.mean()
    return z / math.sqrt(float(np.vdot(z, z).real))


def _rotate_onto(z: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Centred unit shape ``z`` rotated (not scaled) onto centred ``ref`` in the least-squares sense."""
    a = np.vdot(z, ref)  # Σ conj(z) ref
    return z * (a / abs(a)) if abs(a) > 0 else z


def fit_shape_prior(outlines: Sequence[np.ndarray], points: int = 50, n_components: int = 2) -> ShapePrior:
    """Learn a :class:`ShapePrior` from lip outlines (module docstring).

    Parameters
    ----------
    outlines : sequence of ndarray, each (N_i, 2) float
        Outer lip outlines ``(x, y)`` in :func:`~lipcap.host.contour.outer_contour`'s order (point 0
        the left corner, N_i/2 the right one, the upper lip first), any pixel frame each.
    points : int
        Places M (even, >= 6).
    n_components : int
        Principal directions kept at most; fewer when the outlines cannot support them (at most
        the number of outlines less 2; a direction whose deviation is nil is dropped).

    Raises
    ------
    DatasetError
        With fewer than 3 outlines, or one that encloses (next to) no area.
    """
    outlines = list(outlines)
    if len(outlines) < 3:
        raise DatasetError(f"a shape prior needs at least 3 outlines, got {len(outlines)}")
    shapes = []
    for i, o in enumerate(outlines):
        z = _as_complex(resample_halves(o, points))
        z = z - z.mean()
        width = float(np.ptp(z.real))
        area = 0.5 * abs(float(np.sum(z.real * np.roll(z.imag, -1) - np.roll(z.real, -1) * z.imag)))
        if not width > 0 or area < 1e-3 * width * width:
            raise DatasetError(f"outline {i} encloses no area (under 0.1 % of its width squared): it cannot "
                               "teach a mouth's shape")
        shapes.append(z / math.sqrt(float(np.vdot(z, z).real)))
    ref = shapes[0]
    for _ in range(20):
        aligned = [_rotate_onto(z, ref) for z in shapes]
        new = _rotate_onto(_unit(np.mean(aligned, axis=0)), shapes[0])
        done = float(np.abs(new - ref).max()) < 1e-9
        ref = new
        if done:
            break
    x = np.array([np.column_stack([z.real, z.imag]).ravel() for z in aligned])
    mean = np.column_stack([ref.real, ref.imag]).ravel()
    # Into the tangent plane at the mean (x · mean = 1) and centred there: the deviations are then
    # shape alone, orthogonal to the mean; uncentred, the first unit shapes' common offset from the
    # mean (their average is shorter than 1) came out as a "direction" that only rescales the mean.
    x = x / (x @ mean)[:, None]
    d = x - x.mean(axis=0)
    n = max(0, min(int(n_components), len(outlines) - 2))
    if n:
        _, s, vt = np.linalg.svd(d, full_matrices=False)
        std = s[:n] / math.sqrt(len(outlines) - 1)
        keep = std > 1e-9
        comp, std = vt[:n][keep], std[keep]
        comp = comp - np.outer(comp @ mean, mean)  # exactly orthogonal to the mean (rounding)
        comp /= np.linalg.norm(comp, axis=1, keepdims=True)
        for r in comp:  # sign convention of the shape model: largest-magnitude entry positive
            if r[np.argmax(np.abs(r))] < 0:
                r *= -1
    else:
        comp, std = np.zeros((0, mean.size)), np.zeros(0)
    return ShapePrior(points, tuple(float(v) for v in mean), tuple(float(v) for v in comp.ravel()),
                      tuple(float(v) for v in std), len(outlines))


def fit_shape(edges: LipEdges, prior: ShapePrior) -> tuple[np.ndarray, np.ndarray]:
    """The prior's shape nearest the measured edges up to a similarity, robustly.

    Each place of the current fit looks straight up or down to the measured edge in its column
    (its target; the two corner places take the measured corners). A spike then pulls only the
    few places above its columns, not half the lip as arc-length correspondences would. Places
    whose target lies beyond ``max(floor, k × 1.4826 × MAD)`` of the fit have no weight in the
    next round's pose and shape, the floor shrinking from ``FIT_FLOOR_PX`` to ``min_outlier_px``.

    Parameters
    ----------
    edges : LipEdges
        Measured edges, any pixel frame.
    prior : ShapePrior

    Returns
    -------
    shape : ndarray, shape (M, 2)
        The fitted shape in the edges' frame, point 0 the left corner, M/2 the right one.
    weights : ndarray, shape (M,)
        1 for the places that counted in the last round, 0 for the outliers.
    """
    mean, comp, std = prior.arrays
    zx, zy, w = kernels.prior_shape(
        np.ascontiguousarray(edges.x, np.float64), np.ascontiguousarray(edges.top, np.float64),
        np.ascontiguousarray(edges.bottom, np.float64), np.asarray(edges.left, np.float64),
        np.asarray(edges.right, np.float64), mean, comp, std,
        math.inf if prior.clip_sd is None else float(prior.clip_sd), float(prior.k),
        float(prior.min_outlier_px), FIT_FLOOR_PX, FIT_FLOOR_SHRINK, prior.rounds)
    return np.column_stack([zx, zy]), w


def _model_edges(shape: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The upper and lower edge of a fitted shape ``(M, 2)`` (point 0 the left corner, M/2 the
    right one) at columns ``x``, as :func:`lipcap.host.kernels.prior_replace` reads them."""
    half = shape.shape[0] // 2
    up = shape[: half + 1]
    low = np.vstack([shape[half:], shape[:1]])
    ou, ol = np.argsort(up[:, 0], kind="mergesort"), np.argsort(low[:, 0], kind="mergesort")
    return np.interp(x, up[ou, 0], up[ou, 1]), np.interp(x, low[ol, 0], low[ol, 1])


def _median_residual(edges: LipEdges, shape: np.ndarray) -> float:
    top, bottom = _model_edges(shape, edges.x)
    return float(np.median(np.abs(np.concatenate([edges.top - top, edges.bottom - bottom]))))


def jump_runs(y: np.ndarray, jump: float = JUMP_PX) -> list[tuple[int, int]]:
    """The runs ``[a, b)`` of columns between steps of an edge larger than ``jump`` px (every run
    from the first column to the last, none when the edge has no such step).

    Parameters
    ----------
    y : ndarray, shape (C,)
        One edge's row per column.
    jump : float
    """
    steps = np.flatnonzero(np.abs(np.diff(y)) > jump)
    if steps.size == 0:
        return []
    bounds = [0, *(steps + 1).tolist(), int(y.size)]
    return list(zip(bounds[:-1], bounds[1:]))


def bridged(edges: LipEdges, which: str, a: int, b: int) -> LipEdges:
    """``edges`` with columns ``[a, b)`` of the ``which`` (``"top"`` or ``"bottom"``) edge on the
    straight line between the columns either side (the mouth corner where the run reaches an end)."""
    y = getattr(edges, which).copy()
    x = edges.x
    x0, y0 = (x[a - 1], y[a - 1]) if a > 0 else (edges.left[0], edges.left[1])
    x1, y1 = (x[b], y[b]) if b < x.size else (edges.right[0], edges.right[1])
    y[a:b] = y0 + (y1 - y0) * (x[a:b] - x0) / (x1 - x0) if x1 != x0 else y0
    return replace(edges, **{which: y})


def fit_across_jumps(edges: LipEdges, prior: ShapePrior) -> tuple[np.ndarray, bool]:
    """The prior's shape fitted to the edges, or to them with one run between jumps bridged where
    that explains the measured edges clearly better (module docstring, step 2).

    Returns
    -------
    shape : ndarray, shape (M, 2)
    from_bridge : bool
        Whether the shape is a bridged run's fit.
    """
    shape, _ = fit_shape(edges, prior)
    runs = []
    for which in ("top", "bottom"):
        edge_runs = jump_runs(getattr(edges, which))
        if len(edge_runs) - 1 <= MAX_STEPS:
            runs += [(which, a, b) for a, b in edge_runs if b - a <= MAX_BRIDGED * edges.x.size]
    if not runs:
        return shape, False
    plain = best = _median_residual(edges, shape)
    chosen = shape
    for which, a, b in runs:
        candidate, _ = fit_shape(bridged(edges, which, a, b), prior)
        score = _median_residual(edges, candidate)
        if score < best:
            best, chosen = score, candidate
    return (chosen, True) if best < BETTER_BY * plain else (shape, False)


def _outward_runs_start_at_steps(measured: np.ndarray, replaced: np.ndarray, outward: int) -> bool:
    """Whether every run of columns whose edge would move outward (``outward`` = -1: up, the upper
    lip; +1: down, the lower one) begins or ends at a step of the measured edge larger than
    ``JUMP_PX`` (within two columns): lip the mask missed, not a smooth mouth beyond the prior."""
    moved = np.sign(replaced - measured) == outward
    steps = np.abs(np.diff(measured)) > JUMP_PX  # steps[i]: between columns i and i + 1
    edges_of_runs = np.flatnonzero(np.diff(np.r_[0, moved.astype(np.int8), 0]))
    for a, b in zip(edges_of_runs[::2], edges_of_runs[1::2]):  # run [a, b)
        near = steps[max(a - 3, 0) : a + 2].any() or steps[max(b - 3, 0) : b + 2].any()
        if not near:
            return False
    return True


def constrain_with_prior(edges: LipEdges, prior: ShapePrior) -> tuple[LipEdges, int]:
    """Replace the edge columns the prior cannot explain (module docstring).

    Parameters
    ----------
    edges : LipEdges
        Measured edges, any pixel frame.
    prior : ShapePrior

    Returns
    -------
    edges : LipEdges
        With outlier columns taken from the fitted shape (the input itself when none was, when
        more than ``MAX_PULLED_IN`` of them would move inward, or more than ``MAX_PULLED_IN`` at
        all — ``MAX_REPLACED`` where the fit restores missed lip: a bridged fit, or outward runs
        at steps of the measured edge).
    replaced : int
        Columns replaced, upper and lower edges counted apart.
    """
    if not (np.isfinite(edges.top).all() and np.isfinite(edges.bottom).all()):
        return edges, 0  # nothing to fit a shape to (one NaN would make the whole fit NaN)
    shape, from_bridge = fit_across_jumps(edges, prior)
    top, bottom, replaced = kernels.prior_replace(
        np.ascontiguousarray(edges.x, np.float64), np.ascontiguousarray(edges.top, np.float64),
        np.ascontiguousarray(edges.bottom, np.float64), np.ascontiguousarray(shape[:, 0]),
        np.ascontiguousarray(shape[:, 1]), float(prior.k), float(prior.min_outlier_px))
    if replaced == 0:
        return edges, 0
    columns = 2 * edges.x.size
    pulled_in = int(np.count_nonzero(top > edges.top) + np.count_nonzero(bottom < edges.bottom))
    if pulled_in > MAX_PULLED_IN * columns:
        return edges, 0  # not a spike: a mouth shape the outlines never showed
    if replaced > MAX_PULLED_IN * columns:  # only where the fit restores missed lip (rare: checked last)
        restoring = from_bridge or (_outward_runs_start_at_steps(edges.top, top, -1)
                                    and _outward_runs_start_at_steps(edges.bottom, bottom, 1))
        if not restoring or replaced > MAX_REPLACED * columns:
            return edges, 0
    return replace(edges, top=top, bottom=bottom), int(replaced)
