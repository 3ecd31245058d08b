"""Mouth corners from the image: the end of the dark line between the lips.

The column scan (:mod:`lipcap.host.contour`) puts each mouth corner where the lip
mask ends, at the middle of its last column. On real lips that is often not the
corner: near the corners of an open mouth the lips are thin, shaded bands whose
lip probability is ~0, so the mask ends where the lit lip ends (up to 13 % of the
lip width short of the true corner on the py-feat clip), and its last columns
hold only one lip (a vertical drop in the contour); on closed lips the fuller
lower lip's last columns put the corner rows 3-7 px below the crease.

What does reach the corner is the dark line between the lips: the crease of a
closed mouth, the cavity of an open one. :func:`find_corners` follows that valley
(the darkest row, luma) outward from a little inside the mask's end, column by
column, and places the corner where it fades: half-way between its darkest
level and the skin's level beyond it (the same half-way rule as a sub-pixel
edge). :func:`corner_step` then drops the end columns that do not straddle the
valley (one lip only, or beyond the new corner) and tapers the upper and lower
edges from the last column that does onto the corner.

Coordinates: those of the image handed in (``x`` = column, ``y`` = row, pixel
centres at integers), as :class:`~lipcap.host.contour.LipEdges`.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lipcap.errors import InputArrayError

from .contour import LipEdges
from .kernels import compiled
from .validate import check_bgr_image

# Where the walk starts: this fraction of the mouth's width inside the mask's end (inside, the
# valley is between two lips for sure).
START_INSIDE = 0.08
# How far beyond the mask's end it may go, as a fraction of the width (the mask fell short by
# up to 13 % on the py-feat clip); a valley still dark there is not a corner (a shadow, a
# dark background) and the mask's corner is kept.
MAX_REACH = 0.2
# Level between the valley's darkest and the skin's luma where the corner is put.
HALF = 0.5
# The valley must be this much darker than the skin beyond it (0-255 luma), else the corner
# is left where the mask put it.
MIN_DEPTH = 20.0
#: Blur of the luma the valley is followed in (pixels), and the reach of OpenCV's float kernel for
#: it (cvRound(8σ + 1) | 1 taps).
LUMA_SIGMA = 0.8
LUMA_BLUR_RADIUS = (int(round(LUMA_SIGMA * 8 + 1)) | 1) // 2
# A valley ending inside the mask whose end point lies further than this (px) above or below the
# valley's row: the mask's last columns hold one lip, not lips joined beyond (:func:`_joined_beyond`).
JOIN_OFFSET = 2.5
JOIN_REACH = 3.0  # … and no more than this (px) beyond the valley's end: a slope of 1/2 moves 1.5 px
# Taper of the edges onto the corner: offset from the corner row ∝ (distance to corner)^p.
# 1 is a straight line; lips round off towards the corner, a little fuller than straight.
TAPER_POWER = 0.7


@dataclass(frozen=True)
class Corner:
    """One mouth corner found along the valley between the lips.

    Attributes
    ----------
    x, y : float
        The corner, image coordinates.
    columns : ndarray, shape (K,), int
        The walk's columns, from inside the mask outward.
    rows : ndarray, shape (K,), int
        The valley's row in each of them.
    depth : float
        Skin level minus the valley's darkest level (luma, 0-255).
    """

    x: float
    y: float
    columns: np.ndarray
    rows: np.ndarray
    depth: float


_jit = compiled


@_jit
def _walk(luma, x, top, bottom, side, start_inside, max_reach):
    """The valley's row per column from ``start_inside`` of the width inside the mask's end on
    ``side`` (-1 left, +1 right) to ``max_reach`` beyond it. ``luma`` (h, w) float32 and the
    edges share one coordinate frame. Returns ``(cols, rows, vals, end)``; empty arrays when the
    start lies outside the window."""
    c = x.size
    h, w = luma.shape
    width = x[c - 1] - x[0]
    inside = min(max(3, round(start_inside * width)), c)
    reach = max(4, round(max_reach * width))
    # Rows the valley may start in: between the upper and lower edges of twice as many end
    # columns (the start column itself may hold one lip only, the other ending further in).
    lo, hi = 1 << 30, -(1 << 30)
    for k in range(min(2 * inside, c)):
        i = k if side < 0 else c - 1 - k
        lo = min(lo, int(np.floor(top[i])))
        hi = max(hi, int(np.ceil(bottom[i])))
    lo, hi = max(lo, 0), min(hi, h - 1)
    i_in = inside - 1 if side < 0 else c - inside
    col = int(x[i_in])
    end = int(x[0]) if side < 0 else int(x[c - 1])
    n = abs(end - col) + reach + 1
    cols = np.empty(n, np.int64)
    rows = np.empty(n, np.int64)
    vals = np.empty(n, np.float64)
    if col < 0 or col >= w or hi < lo:
        return cols[:0], rows[:0], vals[:0], end
    y = lo
    for r in range(lo, hi + 1):
        if luma[r, col] < luma[y, col]:
            y = r
    m = 0
    for k in range(n):
        cx = col + side * k
        if cx < 0 or cx >= w:
            break
        # The valley moves at most one row per column (corners rise or fall gently).
        best = y
        for r in range(max(y - 1, 0), min(y + 1, h - 1) + 1):
            if luma[r, cx] < luma[best, cx]:
                best = r
        y = best
        cols[m], rows[m], vals[m] = cx, y, luma[y, cx]
        m += 1
    return cols[:m], rows[:m], vals[:m], end


@_jit
def _fade(cols, rows, vals, half, min_depth):
    """Where the valley's luma first rises past ``half`` of the way to the skin beyond its
    darkest point: ``(found, x, y, depth)``, sub-pixel by linear interpolation; not found when it
    never does or is shallower than ``min_depth``. The skin's level is the brightest the line
    gets beyond the darkest point (3-column medians: one bright pixel is not skin); the walk
    may end early at the window's border."""
    n = vals.size
    if n < 3:
        return False, 0.0, 0.0, 0.0
    k = 0
    for i in range(n):
        if vals[i] < vals[k]:
            k = i
    if n - k < 3:
        return False, 0.0, 0.0, 0.0
    skin = -1.0
    for i in range(k + 1, n - 1):
        a, b, c = vals[i - 1], vals[i], vals[i + 1]
        med = max(min(a, b), min(max(a, b), c))
        skin = max(skin, med)
    depth = skin - vals[k]
    if depth < min_depth:
        return False, 0.0, 0.0, depth
    level = skin - half * depth
    j = k
    while j + 1 < n and vals[j + 1] < level:
        j += 1
    if j + 1 >= n:
        return False, 0.0, 0.0, depth
    t = (level - vals[j]) / max(vals[j + 1] - vals[j], 1e-6)
    return True, cols[j] + t * (cols[j + 1] - cols[j]), rows[j] + t * (rows[j + 1] - rows[j]), depth


@_jit
def _retaper(x, top, bottom, cols, rows, cx, cy, side, power):
    """``(x, top, bottom)`` with the end columns on ``side`` that do not straddle the valley
    (``rows`` at ``cols``) or lie at or beyond the corner ``(cx, cy)`` dropped, and the edges
    tapered from the last column that does onto the corner (offset from the corner row
    ∝ distance**power); empty when no column does."""
    c = x.size
    keep = -1
    for k in range(c):
        i = k if side < 0 else c - 1 - k
        if (x[i] - cx) * side > -1.0:
            continue
        xi = int(x[i])
        # Columns further in than the walk's start are held against its first row: the start
        # column may itself hold one lip, and so may a few beyond it (an open mouth's shaded
        # corner band missing from the mask).
        v = rows[0] if cols.size else -1.0
        for j in range(cols.size):
            if cols[j] == xi:
                v = rows[j]
                break
        if cols.size and not (top[i] < v - 1.0 and bottom[i] > v + 1.0):
            continue
        keep = i
        break
    if keep < 0:
        e = np.empty(0)
        return e, e, e
    span = abs(cx - x[keep])
    nf = 0
    while abs(cx - (x[keep] + side * (nf + 1))) > 0.25 and (x[keep] + side * (nf + 1) - cx) * side < 0:
        nf += 1
    nk = keep + 1 if side > 0 else c - keep
    ox, ot, ob = np.empty(nk + nf), np.empty(nk + nf), np.empty(nk + nf)
    base = 0 if side > 0 else nf
    first = 0 if side > 0 else keep
    for k in range(nk):
        ox[base + k], ot[base + k], ob[base + k] = x[first + k], top[first + k], bottom[first + k]
    for k in range(nf):
        xf = x[keep] + side * (k + 1)
        u = (abs(xf - cx) / span) ** power
        idx = nk + k if side > 0 else nf - 1 - k
        ox[idx] = xf
        ot[idx] = cy + (top[keep] - cy) * u
        ob[idx] = cy + (bottom[keep] - cy) * u
    return ox, ot, ob


def find_corners(image: np.ndarray, edges: LipEdges) -> tuple[Corner | None, Corner | None]:
    """The left and right mouth corners as the ends of the dark valley between the lips.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR image the edges were found in.
    edges : LipEdges
        The column scan's edges (:func:`lipcap.host.contour.lip_edges`), same coordinates.

    Returns
    -------
    (left, right) : Corner or None each
        None where no valley darker than the skin by ``MIN_DEPTH`` ends within ``MAX_REACH``
        of the mask's end (the mask's corner should be kept).
    """
    check_bgr_image(image)
    if edges.x.size < 4:
        return None, None
    h, w = image.shape[:2]
    width = float(edges.x[-1] - edges.x[0])
    reach = max(4, round(MAX_REACH * width)) + 2
    # Luma of the mouth's neighbourhood, lightly blurred (H.264 noise) — only round its two ends,
    # which is all the walks read: each end's window reaches LUMA_BLUR_RADIUS past the last
    # column its walk reads towards the middle, so the values read are those of blurring the
    # whole neighbourhood.
    ox, oy = max(int(edges.x[0]) - reach, 0), max(int(np.floor(edges.top.min())) - 2, 0)
    ex, ey = min(int(edges.x[-1]) + reach + 1, w), min(int(np.ceil(edges.bottom.max())) + 3, h)
    x, top, bottom = edges.x - ox, edges.top - oy, edges.bottom - oy
    inside = min(max(3, round(START_INSIDE * width)), x.size)  # where the walks start (as _walk)
    left_end = int(x[inside - 1]) + 1 + LUMA_BLUR_RADIUS
    right_start = int(x[x.size - inside]) - LUMA_BLUR_RADIUS
    windows = (((0, left_end), (right_start, ex - ox)) if left_end < right_start
               else ((0, ex - ox), (0, ex - ox)))
    lumas = {}
    out = []
    for side, (w0, w1) in zip((-1, 1), windows):
        if (w0, w1) not in lumas:
            lumas[w0, w1] = cv2.GaussianBlur(cv2.cvtColor(image[oy:ey, ox + w0 : ox + w1], cv2.COLOR_BGR2GRAY)
                                             .astype(np.float32), (0, 0), LUMA_SIGMA)
        cols, rows, vals, _ = _walk(lumas[w0, w1], x - w0, top, bottom, side, START_INSIDE, MAX_REACH)
        found, cx, cy, depth = _fade(cols, rows, vals, HALF, MIN_DEPTH)
        out.append(Corner(float(cx + ox + w0), float(cy + oy), cols + ox + w0, rows + oy, float(depth))
                   if found else None)
    return out[0], out[1]


def _joined_beyond(end: np.ndarray, corner: Corner) -> bool:
    """Whether lips join beyond the valley's end: the mask's end point lies on the valley's row
    (within ``JOIN_OFFSET`` px) or more than ``JOIN_REACH`` px beyond the valley's end (so far that
    a tilted mouth's valley could have risen or fallen that much); else its last columns hold one lip."""
    return abs(float(end[1]) - corner.y) <= JOIN_OFFSET or abs(float(end[0]) - corner.x) > JOIN_REACH


def corner_step(image: np.ndarray, mask: np.ndarray, edges: LipEdges) -> LipEdges:
    """:class:`LipEdges` with each mouth corner moved to the end of the valley between the lips.

    The hook of :func:`lipcap.host.extract.extract_contour` (``corners=``), between the column
    scan and the shape fit.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR image (the ROI crop).
    mask : ndarray, shape (H, W), bool
        The kept lip regions the edges come from (only its shape is checked).
    edges : LipEdges
        Column-scan edges in the image's coordinates.

    Returns
    -------
    LipEdges
        The same object where neither corner was found; else new edges whose columns still
        increase, with ``left``/``right`` the corners found.
    """
    if mask.shape != image.shape[:2]:
        raise InputArrayError(f"mask shape {mask.shape} does not match image shape {image.shape[:2]}")
    left, right = find_corners(image, edges)
    for side, corner in ((-1, left), (1, right)):
        end = edges.left if side < 0 else edges.right
        # A valley that ends inside the mask is the mouth opening of lips that join beyond it
        # (the commissure): the mask's corner, in lip pixels, is the better one there — unless
        # the mask's columns beyond the valley's end hold one lip only, above or below it (an
        # open mouth whose other lip's corner band the mask missed: a vertical drop to the end).
        if corner is None or ((corner.x - end[0]) * side < 0 and _joined_beyond(end, corner)):
            continue
        x, top, bottom = _retaper(edges.x, edges.top, edges.bottom, corner.columns, corner.rows,
                                  corner.x, corner.y, side, TAPER_POWER)
        if x.size < 2:
            continue
        point = np.array([corner.x, corner.y])
        edges = LipEdges(x, top, bottom, point if side < 0 else edges.left, point if side > 0 else edges.right)
    return edges


_warm = False


def warm_up() -> None:
    """Load (or, the first time on a machine, compile) the compiled loops now, once per process,
    so that a live run's first frame does not pay for it (~10 ms loading, seconds compiling)."""
    global _warm
    if _warm:
        return
    img = np.full((40, 60, 3), 150, np.uint8)
    img[15:25, 10:50] = (90, 90, 160)
    img[19:21, 10:50] = 30
    mask = np.zeros((40, 60), bool)
    mask[15:25, 15:45] = True
    mask[19:21] = False
    top, bottom = np.full(30, 15.0), np.full(30, 24.0)
    corner_step(img, mask, LipEdges(np.arange(15.0, 45.0), top, bottom, np.array([15.0, 19.5]),
                                    np.array([44.0, 19.5])))
    _warm = True

