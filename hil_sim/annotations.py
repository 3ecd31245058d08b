"""Hand-drawn lip outlines of real frames, by one or several annotators, and their consensus.

An annotation file (JSON) lists frames; each record holds the outer lip outline (and the mouth
opening where the lips are apart) drawn by one or more people:

- ``"outer"`` / ``"inner"`` at the record's top level: drawn by the file's ``"annotator"``
  (``"first"`` when the file does not say);
- ``"by": {"NAME": {"outer": ..., "inner": ...}, ...}``: drawn by others, each blind to the rest.

Where several people drew a frame, the truth used for scoring is their **consensus**
(:func:`mean_outline`): two independent hand outlines average out part of each one's error, and
how far they lie apart (:func:`annotator_spread`) says how sure the truth is.

Coordinates: ``x`` = column, ``y`` = row, pixel centres at integers, in the frame's pixels.
Outlines start at the left mouth corner, run along the upper lip to the right corner and back
along the lower lip (either direction is accepted and normalised).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lipcap.errors import FileFormatError, InputArrayError
from lipcap.host import kernels
from lipcap.host.metrics import contour_error

CONSENSUS = "consensus"
_CONSENSUS_POINTS = 200  # points of a consensus outline (100 per lip)


@dataclass(frozen=True)
class Annotation:
    """A hand-drawn outer outline ``(M, 2)`` and optional mouth opening ``(K, 2)`` of one frame.

    ``placement`` names the frames where the mouth sits in the same part of the frame, as on one
    fitting of a head rig: a calibration's fixed ROI is only meaningful within one placement.
    ``by`` holds every annotator's own ``(outer, inner)``; ``outer``/``inner`` are the one asked
    for when loading (by default the consensus of all of them).
    """

    frame: int
    outer: np.ndarray
    inner: np.ndarray | None
    placement: str = "default"
    by: dict = field(default_factory=dict, compare=False, repr=False)

    def mask(self, shape: tuple[int, int]) -> np.ndarray:
        """Lip pixels (inside ``outer``, outside ``inner``) as a bool (H, W) mask.

        Pixel centres at integers; a pixel is lip when its centre lies inside (:func:`polygon_mask`).
        """
        m = polygon_mask(shape, self.outer)
        if self.inner is not None:
            m &= ~polygon_mask(shape, self.inner)
        return m

    @property
    def width(self) -> float:
        """Lip width in pixels (corner to corner along x)."""
        return float(self.outer[:, 0].max() - self.outer[:, 0].min())

    def shifted(self, dx: float, dy: float) -> Annotation:
        """The same annotation in a view whose origin is ``(dx, dy)`` in this frame (a crop)."""
        d = np.array([dx, dy], np.float64)
        move = (lambda a: None if a is None else a - d)
        return Annotation(self.frame, self.outer - d, move(self.inner), self.placement,
                          {k: (o - d, move(i)) for k, (o, i) in self.by.items()})


def polygon_mask(shape: tuple[int, int], polygon: np.ndarray) -> np.ndarray:
    """The pixels of an (H, W) image whose centres lie inside a closed polygon or on its edge,
    as bool (H, W).

    ``polygon`` is (M >= 3, 2) finite ``(x, y)`` with pixel centres at integers; even-odd rule,
    row by row (memory ∝ one row, time ∝ rows × (edges + columns)). (``cv2.fillPoly`` also fills
    every pixel an edge passes through: about half a pixel too much all round, which on a 4-6 px
    lip band round the teeth is a tenth of its area.)

    Raises
    ------
    InputArrayError
        On a polygon of another shape or with non-finite points.
    """
    p = np.asarray(polygon, np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3 or not np.isfinite(p).all():
        raise InputArrayError(f"a polygon must be finite with shape (M >= 3, 2), got {p.shape}")
    h, w = shape
    m = np.zeros((h, w), bool)
    x0, x1 = max(int(np.ceil(p[:, 0].min())), 0), min(int(np.floor(p[:, 0].max())), w - 1)
    y0, y1 = max(int(np.ceil(p[:, 1].min())), 0), min(int(np.floor(p[:, 1].max())), h - 1)
    if x1 < x0 or y1 < y0:
        return m
    ax, ay = p[:, 0], p[:, 1]
    bx, by = np.roll(ax, -1), np.roll(ay, -1)
    flat = ay == by
    lo_y, hi_y = np.minimum(ay, by), np.maximum(ay, by)
    xs = np.arange(x0, x1 + 1, dtype=np.float64)
    for y in range(y0, y1 + 1):
        # Edges spanning the row's centre line, half-open so that a vertex on it counts once.
        cross = (ay <= y) != (by <= y)
        xc = np.sort(ax[cross] + (y - ay[cross]) * (bx[cross] - ax[cross]) / (by[cross] - ay[cross]))
        row = (xc.size - np.searchsorted(xc, xs, side="right")) % 2 == 1  # odd crossings right of it
        # Centres on an edge: a sloped one through them, or a flat one along the row.
        slope = ~flat & (lo_y <= y) & (y <= hi_y)
        xe = ax[slope] + (y - ay[slope]) * (bx[slope] - ax[slope]) / (by[slope] - ay[slope])
        k = np.rint(xe)
        k = k[(np.abs(xe - k) < 1e-9) & (k >= x0) & (k <= x1)].astype(np.int64)
        row[k - x0] = True
        for j in np.flatnonzero(flat & (ay == y)):
            row |= (xs >= min(ax[j], bx[j])) & (xs <= max(ax[j], bx[j]))
        m[y, x0 : x1 + 1] = row
    return m


def _corner(p: np.ndarray, extreme: float) -> tuple[np.ndarray, int]:
    """``p`` with its corner at x = ``extreme`` as one vertex, and that vertex's index. Where the
    outline ends in a vertical run of points (several share that x), the corner is the run's
    midpoint, inserted in it: the first of them would depend on where and which way it was drawn."""
    tied = np.abs(p[:, 0] - extreme) <= 1e-9
    if tied.sum() == 1:
        return p, int(np.flatnonzero(tied)[0])
    start = int(np.flatnonzero(~tied)[0])  # roll so that the run does not wrap round index 0
    p, tied = np.roll(p, -start, axis=0), np.roll(tied, -start)
    idx = np.flatnonzero(tied)
    if idx[-1] - idx[0] + 1 != idx.size:  # two separate runs at the same x: take the first point
        return p, int(idx[0])
    a, b = int(idx[0]), int(idx[-1])
    mid = 0.5 * (p[a] + p[b])
    return np.vstack([p[: a + 1], mid, p[b:]]), a + 1


def _halves(outline: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower lip of a closed outline, each ``half + 1`` points evenly spaced by arc
    length from the left corner (smallest x) to the right corner (largest x)."""
    p = np.asarray(outline, np.float64)
    if p[:, 0].max() - p[:, 0].min() <= 1e-9:
        raise InputArrayError("an outline needs two corners (its points all share one column)")
    p, left = _corner(p, p[:, 0].min())
    p = np.roll(p, -left, axis=0)
    p, right = _corner(p, p[:, 0].max())  # vertex 0 (the left corner) is not tied: it stays first
    loop = np.vstack([p, p[:1]])
    pts = kernels.resample_loop(np.ascontiguousarray(loop[:, 0]), np.ascontiguousarray(loop[:, 1]),
                                right, half)
    first = np.vstack([pts[:half], pts[half]])  # left corner → right corner
    second = np.vstack([pts[half:], pts[:1]])[::-1]  # left corner → right corner, the other way round
    return (first, second) if first[:, 1].mean() <= second[:, 1].mean() else (second, first)


def mean_outline(outlines: list[np.ndarray], n_points: int = _CONSENSUS_POINTS) -> np.ndarray:
    """The consensus of several closed lip outlines of one mouth.

    Each outline is split at its two corners (its smallest and largest ``x``) into the upper and
    the lower lip; each lip is resampled to the same number of points evenly spaced by arc length,
    and the points at the same arc-length fraction are averaged.

    Parameters
    ----------
    outlines : list of ndarray, each (M_i, 2)
        Closed outlines, ``(x, y)`` pixels, any start and direction.
    n_points : int
        Points of the result (even).

    Returns
    -------
    ndarray, shape (n_points, 2)
        Left corner first, then the upper lip, the right corner (index ``n_points / 2``) and the
        lower lip back.

    Raises
    ------
    InputArrayError
        On no outline, a malformed one or an odd ``n_points``.
    """
    if not outlines:
        raise InputArrayError("no outline to average")
    if n_points < 4 or n_points % 2:
        raise InputArrayError(f"n_points must be an even number >= 4, got {n_points}")
    half = n_points // 2
    ups, lows = [], []
    for o in outlines:
        o = np.asarray(o, np.float64)
        if o.ndim != 2 or o.shape[1] != 2 or o.shape[0] < 3 or not np.isfinite(o).all():
            raise InputArrayError(f"an outline must be finite with shape (M >= 3, 2), got {o.shape}")
        up, low = _halves(o, half)
        ups.append(up)
        lows.append(low)
    up, low = np.mean(ups, axis=0), np.mean(lows, axis=0)
    return np.vstack([up[:-1], low[::-1][:-1]])


def consensus(by: dict) -> tuple[np.ndarray, np.ndarray | None]:
    """The consensus ``(outer, inner)`` of annotators' ``{name: (outer, inner or None)}``
    (:func:`mean_outline`; one annotator's own where only one drew it)."""
    outer = mean_outline([o for o, _ in by.values()]) if len(by) > 1 else next(iter(by.values()))[0]
    inners = [i for _, i in by.values() if i is not None]
    # An opening one annotator saw is there: the others' closed lips do not cancel it.
    inner = None if not inners else (inners[0] if len(inners) == 1 else mean_outline(inners))
    return outer, inner


def annotator_spread(a: Annotation) -> float | None:
    """Mean contour distance between two annotators' outer outlines (px), None with fewer than
    two (with more, the mean over all pairs)."""
    outs = [o for o, _ in a.by.values()]
    if len(outs) < 2:
        return None
    pairs = [(i, j) for i in range(len(outs)) for j in range(i + 1, len(outs))]
    return float(np.mean([contour_error(outs[i], outs[j]) for i, j in pairs]))


def _points(rec: dict, key: str, where: str) -> np.ndarray | None:
    if not rec.get(key):
        return None
    arr = np.asarray(rec[key], dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 3 or not np.isfinite(arr).all():
        raise ValueError(f"{where}: {key} outline needs >= 3 finite (x, y) points")
    return arr


def load_annotations(path: Path, who: str = CONSENSUS) -> list[Annotation]:
    """Read an annotation file (see the module docstring).

    Parameters
    ----------
    path : Path
    who : str
        Whose outlines become each annotation's ``outer``/``inner``: an annotator's name (frames
        that person did not draw are left out) or ``"consensus"`` (:func:`mean_outline` of all who
        drew the frame; one annotator's own outline where only one did).

    Raises
    ------
    FileFormatError
        If the file is damaged or an outline has fewer than 3 points.
    """
    try:
        data = json.loads(Path(path).read_text())
        if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
            raise ValueError("expected an object with a list of frames")
        first = str(data.get("annotator", "first"))
        out, seen = [], set()
        for rec in data["frames"]:
            if not isinstance(rec, dict) or not isinstance(rec.get("by", {}), dict):
                raise ValueError(f"frame record {rec!r:.60} is not an object with an object 'by'")
            where = f"frame {rec.get('frame')}"
            if rec.get("frame") in seen:  # leave-one-out keys frames by number: a twin would leak
                raise ValueError(f"{where} appears twice")
            seen.add(rec.get("frame"))
            by = {}
            outer = _points(rec, "outer", where)
            if outer is not None:
                by[first] = (outer, _points(rec, "inner", where))
            for name, o in (rec.get("by") or {}).items():
                if not isinstance(o, dict) or name in (CONSENSUS, first):
                    raise ValueError(f"{where} by {name}: not an outline object, or a name that is "
                                     f"reserved ({CONSENSUS!r}) or the file's own annotator's")
                o_outer = _points(o, "outer", f"{where} by {name}")
                if o_outer is None:
                    raise ValueError(f"{where} by {name}: no outer outline")
                by[str(name)] = (o_outer, _points(o, "inner", f"{where} by {name}"))
            if not by:
                raise ValueError(f"{where}: no outer outline")
            if who == CONSENSUS:
                outer, inner = consensus(by)
            elif who in by:
                outer, inner = by[who]
            else:
                continue
            out.append(Annotation(int(rec["frame"]), outer, inner, str(rec.get("placement", "default")), by))
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError, InputArrayError) as exc:
        raise FileFormatError(f"{path}: damaged annotation file ({exc})") from None
    return out


def by_placement(annotations: list[Annotation]) -> dict[str, list[Annotation]]:
    """The annotations grouped by placement, in order of first appearance."""
    groups: dict[str, list[Annotation]] = {}
    for a in annotations:
        groups.setdefault(a.placement, []).append(a)
    return groups
