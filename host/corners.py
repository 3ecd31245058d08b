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


def _walk(luma: np.ndarray, edges: LipEdges, side: int, ox: int, oy: int):
    """The valley's row per column from START_INSIDE inside the mask's end on ``side`` (-1 left,
    +1 right) to MAX_REACH beyond it; ``luma`` is a window at offset ``(ox, oy)``."""
    x = edges.x
    c = x.size
    width = float(x[-1] - x[0])
    inside = min(max(3, int(round(START_INSIDE * width))), c)
    reach = max(4, int(round(MAX_REACH * width)))
    idx = np.arange(inside) if side < 0 else np.arange(c - 1, c - 1 - inside, -1)
    h, w = luma.shape
    # Rows the valley may start in: between the end columns' upper and lower edges (the end
    # column itself may hold one lip only, the other lip ending a few columns further in).
    lo = max(int(np.floor(edges.top[idx].min())) - oy, 0)
    hi = min(int(np.ceil(edges.bottom[idx].max())) - oy, h - 1)
    col = int(x[idx[-1]]) - ox
    end = int(x[idx[0]]) - ox
    if not (0 <= col < w) or hi < lo:
        return None
    y = lo + int(np.argmin(luma[lo : hi + 1, col]))
    n = abs(end - col) + reach + 1
    cols = col + side * np.arange(n)
    cols = cols[(cols >= 0) & (cols < w)]
    rows = np.empty(cols.size, np.int64)
    vals = np.empty(cols.size)
    for k, cx in enumerate(cols):
        # The valley moves at most one row per column (corners rise or fall gently).
        a, b = max(y - 1, 0), min(y + 1, h - 1)
        y = a + int(np.argmin(luma[a : b + 1, cx]))
        rows[k], vals[k] = y, luma[y, cx]
    return cols, rows, vals, end


def _fade(cols: np.ndarray, rows: np.ndarray, vals: np.ndarray):
    """Where the valley's luma first rises past half-way to the skin beyond its darkest point:
    ``(x, y, depth)`` (sub-pixel by linear interpolation), or None when it never does or is
    too shallow. The skin's level is the brightest the line gets beyond the darkest point
    (3-column medians: one bright pixel is not skin); the walk may end early at the border."""
    k = int(np.argmin(vals))
    beyond = vals[k:]
    if beyond.size < 3:
        return None
    skin = float(np.max(np.median(np.lib.stride_tricks.sliding_window_view(beyond, 3), axis=1)))
    depth = skin - float(vals[k])
    if depth < MIN_DEPTH:
        return None
    level = skin - HALF * depth
    j = k
    while j + 1 < vals.size and vals[j + 1] < level:
        j += 1
    if j + 1 >= vals.size:
        return None
    t = (level - vals[j]) / max(vals[j + 1] - vals[j], 1e-6)
    return cols[j] + t * (cols[j + 1] - cols[j]), rows[j] + t * (rows[j + 1] - rows[j]), depth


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
    reach = max(4, int(round(MAX_REACH * width))) + 2
    # Luma of the mouth's neighbourhood only, lightly blurred (H.264 noise).
    ox, oy = max(int(edges.x[0]) - reach, 0), max(int(np.floor(edges.top.min())) - 2, 0)
    ex, ey = min(int(edges.x[-1]) + reach + 1, w), min(int(np.ceil(edges.bottom.max())) + 3, h)
    luma = cv2.GaussianBlur(cv2.cvtColor(np.ascontiguousarray(image[oy:ey, ox:ex]), cv2.COLOR_BGR2GRAY)
                            .astype(np.float32), (0, 0), 0.8)
    out = []
    for side in (-1, 1):
        walk = _walk(luma, edges, side, ox, oy)
        fade = None if walk is None else _fade(*walk[:3])
        if fade is None:
            out.append(None)
            continue
        cols, rows = walk[0] + ox, walk[1] + oy
        out.append(Corner(float(fade[0] + ox), float(fade[1] + oy), cols, rows, float(fade[2])))
    return out[0], out[1]


def _retaper(edges: LipEdges, corner: Corner, side: int):
    """``(x, top, bottom)`` with the end columns on ``side`` that do not straddle the valley
    dropped and the edges tapered from the last one that does onto ``corner``; None if no
    column does."""
    x, top, bottom = edges.x, edges.top, edges.bottom
    valley = dict(zip(corner.columns.tolist(), corner.rows.tolist()))
    order = range(x.size) if side < 0 else range(x.size - 1, -1, -1)
    keep = None
    for i in order:
        if (x[i] - corner.x) * side > -1.0:  # at or beyond the corner
            continue
        v = valley.get(int(x[i]))
        if v is not None and not (top[i] < v - 1.0 and bottom[i] > v + 1.0):  # one lip only
            continue
        keep = i
        break
    if keep is None:
        return None
    kept = slice(keep, None) if side < 0 else slice(0, keep + 1)
    fill = x[keep] + side * np.arange(1, int(np.ceil(abs(corner.x - x[keep]))))
    fill = fill[(fill - corner.x) * side < -0.25]
    u = (np.abs(fill - corner.x) / abs(x[keep] - corner.x)) ** TAPER_POWER
    ft = corner.y + (top[keep] - corner.y) * u
    fb = corner.y + (bottom[keep] - corner.y) * u
    if side < 0:
        return (np.concatenate([fill[::-1], x[kept]]), np.concatenate([ft[::-1], top[kept]]),
                np.concatenate([fb[::-1], bottom[kept]]))
    return (np.concatenate([x[kept], fill]), np.concatenate([top[kept], ft]), np.concatenate([bottom[kept], fb]))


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
        # (the commissure): the mask's corner, in lip pixels, is the better one there.
        if corner is None or (corner.x - end[0]) * side < 0:
            continue
        cut = _retaper(edges, corner, side)
        if cut is None or cut[0].size < 2:
            continue
        x, top, bottom = cut
        point = np.array([corner.x, corner.y])
        edges = LipEdges(x, top, bottom, point if side < 0 else edges.left, point if side > 0 else edges.right)
    return edges
