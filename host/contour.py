"""Vectorise the outer lip contour (paper section 2.2) with sub-pixel edges.

Steps, all in the coordinates of the image handed in (``x`` = column,
``y`` = row, pixel centres at integers):

1. **Column scan.** In the bounding box of the kept lip regions, each column
   is scanned from the top and from the bottom: the first lip pixel from the
   top is on the upper outer contour, the first from the bottom on the lower
   one. Columns with no lip pixel (a gap) are skipped.
2. **Sub-pixel edge** (optional, on by default). A camera pixel on the edge
   mixes lip and skin colour. Along each column the colour of the pixels
   around the edge is projected on the lip-minus-skin colour direction and
   turned into a lip *coverage* ``c`` in [0, 1] between the local skin level
   (a few pixels outside) and lip level (a few pixels inside). For an edge at
   height ``e`` crossing the window of rows ``[a, b]``, the coverages sum to
   ``b + 0.5 - e``, which gives ``e``. The window widens where the edge is
   steep (near the corners) so the whole transition is inside it. The two
   mouth corners are refined the same way along their row.
3. **Outline.** Left corner → upper contour → right corner → lower contour,
   closed.
4. **Resampling.** Each half is resampled evenly by arc length to ``N / 2``
   points, so point 0 is always the left corner and point ``N / 2`` the right
   corner. This keeps the points in correspondence from frame to frame, which
   the principal-component shape model needs (a single arc-length
   resampling of the whole loop would let the corners slide along it).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lipcap.errors import InputArrayError

from .validate import check_bgr_image, check_mask

# Rows sampled outside and inside the edge to estimate the local skin and lip colours.
_OUT_OFFSET = (3, 4)
_IN_OFFSET = (2, 3)
_MAX_HALF_WINDOW = 6
# Unit vector of BT.601 luma weights in B, G, R order.
_LUMA = np.array([0.114, 0.587, 0.299]) / np.linalg.norm([0.114, 0.587, 0.299])
_MIN_LUMA_CONTRAST = 8.0  # along the unit direction, 0-255 units


@dataclass(frozen=True)
class ColumnEdges:
    """Integer column scan of a lip mask.

    Attributes
    ----------
    x : ndarray, shape (C,), int
        Columns that contain lip pixels, increasing.
    top, bottom : ndarray, shape (C,), int
        Row of the first lip pixel from the top / from the bottom in each column.
    """

    x: np.ndarray
    top: np.ndarray
    bottom: np.ndarray


def scan_columns(mask: np.ndarray, bbox: tuple[int, int, int, int] | None = None) -> ColumnEdges:
    """Scan each column of a lip mask from the top and from the bottom.

    Parameters
    ----------
    mask : ndarray, shape (H, W), bool
        Kept lip regions.
    bbox : (x0, y0, x1, y1), optional
        Inclusive bounds of the non-zero pixels, if already known.

    Returns
    -------
    ColumnEdges
        Empty arrays when the mask has no pixel.
    """
    check_mask(mask)
    if bbox is None:
        ys, xs = np.nonzero(mask)
        if xs.size == 0:
            e = np.zeros(0, dtype=np.int64)
            return ColumnEdges(e, e, e)
        bbox = (int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max()))
    x0, y0, x1, y1 = bbox
    sub = mask[y0 : y1 + 1, x0 : x1 + 1]
    has = sub.any(axis=0)
    top = sub.argmax(axis=0)
    bottom = sub.shape[0] - 1 - sub[::-1].argmax(axis=0)
    cols = np.flatnonzero(has)
    return ColumnEdges(cols + x0, top[cols] + y0, bottom[cols] + y0)


def _smooth(values: np.ndarray, width: int) -> np.ndarray:
    """Running mean along the columns (edges repeat), width odd."""
    if values.size == 0:
        return values
    k = min(width, values.size if values.size % 2 else values.size - 1)
    if k <= 1:
        return values
    pad = k // 2
    v = np.pad(values, pad, mode="edge")
    c = np.cumsum(np.concatenate([[0.0], v]))
    return (c[k:] - c[:-k]) / k


def _coverage(v: np.ndarray, out_level: np.ndarray, in_level: np.ndarray) -> np.ndarray:
    span = in_level - out_level
    span = np.where(np.abs(span) < 1e-6, 1e-6, span)
    return np.clip((v - out_level) / span, 0.0, 1.0)


def _refine(
    proj: np.ndarray,
    lines: np.ndarray,
    edge: np.ndarray,
    other: np.ndarray,
    direction: int,
) -> np.ndarray:
    """Sub-pixel edge positions along lines of a projected image.

    ``proj[line, pos]`` is the lipness of the pixel at position ``pos`` of
    ``line``; ``edge`` the first lip position coming from outside, moving in
    ``direction`` (+1: positions increase into the lip); ``other`` the far
    side of the lip on the same line (limits the inside samples).
    """
    n_pos = proj.shape[1]
    inward = direction

    def at(offsets: np.ndarray) -> np.ndarray:
        pos = np.clip(edge[:, None] + inward * offsets[None, :], 0, n_pos - 1)
        return proj[lines[:, None], pos]

    # Local levels: skin just outside, lip just inside (not past the lip's middle).
    out_level = at(-np.asarray(_OUT_OFFSET)).mean(axis=1)
    half = np.maximum(np.abs(other - edge) // 2, 0)
    in_off = np.minimum(np.asarray(_IN_OFFSET)[None, :], half[:, None])
    pos_in = np.clip(edge[:, None] + inward * in_off, 0, n_pos - 1)
    in_level = proj[lines[:, None], pos_in].mean(axis=1)
    out_level = _smooth(out_level, 7)
    in_level = _smooth(in_level, 7)

    # Steep edges (near the corners) spread the transition over more pixels.
    slope = np.abs(np.gradient(edge.astype(np.float64))) if edge.size > 1 else np.zeros(edge.size)
    w_out = np.minimum(2 + np.ceil(slope / 2.0).astype(int), _MAX_HALF_WINDOW)
    w_in = np.minimum(np.minimum(1 + np.ceil(slope / 2.0).astype(int), _MAX_HALF_WINDOW), half)
    k = np.arange(-_MAX_HALF_WINDOW, _MAX_HALF_WINDOW + 1)
    vals = at(k)
    cov = _coverage(vals, out_level[:, None], in_level[:, None])
    in_window = (k[None, :] >= -w_out[:, None]) & (k[None, :] <= w_in[:, None])
    total = (cov * in_window).sum(axis=1)
    # Edge position measured inward from the outer end of the window.
    return edge + inward * (w_in + 0.5 - total)


def _lip_direction(image: np.ndarray, cols: ColumnEdges) -> np.ndarray | None:
    """Unit BGR direction along which lip and skin differ, from pixels near the edges.

    The luma direction is preferred whenever lip and skin differ enough in
    brightness: the OAK delivers NV12, whose chroma has half the resolution
    (4:2:0), so colour edges are blurred and shifted by up to half a pixel
    while luma edges are not. Only for lips about as bright as the skin is
    the full colour difference used.
    """
    h = image.shape[0]
    x = cols.x
    mid = (cols.top + cols.bottom) // 2
    inside_t = np.minimum(cols.top + _IN_OFFSET[0], mid)
    inside_b = np.maximum(cols.bottom - _IN_OFFSET[0], mid)
    out_t = np.clip(cols.top - _OUT_OFFSET[1], 0, h - 1)
    out_b = np.clip(cols.bottom + _OUT_OFFSET[1], 0, h - 1)
    lip = np.concatenate([image[inside_t, x], image[inside_b, x]]).astype(np.float64)
    skin = np.concatenate([image[out_t, x], image[out_b, x]]).astype(np.float64)
    d = np.median(lip, axis=0) - np.median(skin, axis=0)
    luma_contrast = float(d @ _LUMA)
    if abs(luma_contrast) >= _MIN_LUMA_CONTRAST:
        return _LUMA * np.sign(luma_contrast)
    norm = float(np.linalg.norm(d))
    if norm < _MIN_LUMA_CONTRAST:  # no usable contrast: stay at pixel precision
        return None
    return d / norm


def _resample_open(points: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced by arc length along an open polyline, last vertex excluded."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(points[:1], n, axis=0)
    t = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)


def outer_contour(
    image: np.ndarray,
    mask: np.ndarray,
    n_points: int = 200,
    subpixel: bool = True,
    bbox: tuple[int, int, int, int] | None = None,
) -> np.ndarray | None:
    """Outer lip contour of the kept lip regions, resampled to ``n_points``.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
        The BGR image the mask was computed from (used for sub-pixel edges).
    mask : ndarray, shape (H, W), bool
        Kept lip regions (:func:`lipcap.host.regions.keep_lip_regions`).
    n_points : int
        Number of output points N, even, >= 4 (paper: 200).
    subpixel : bool
        Refine edges to sub-pixel precision (see module docstring); False gives
        the pixel centres of the boundary pixels.
    bbox : (x0, y0, x1, y1), optional
        Inclusive bounds of the mask's pixels, if known.

    Returns
    -------
    contour : ndarray, shape (N, 2), float64, or None
        ``(x, y)`` in the image's pixel coordinates; point 0 is the left
        mouth corner, points ``1 … N/2 - 1`` follow the upper contour, point
        ``N/2`` is the right corner, the rest return along the lower contour.
        None when the mask is empty or spans fewer than 2 columns.

    Raises
    ------
    InputArrayError
        On a malformed image or mask, mismatched shapes or an invalid N.
    """
    check_bgr_image(image)
    check_mask(mask)
    if mask.shape != image.shape[:2]:
        raise InputArrayError(f"mask shape {mask.shape} does not match image shape {image.shape[:2]}")
    if n_points < 4 or n_points % 2:
        raise InputArrayError(f"n_points must be an even number >= 4, got {n_points}")
    cols = scan_columns(mask, bbox)
    if cols.x.size < 2:
        return None
    x = cols.x.astype(np.float64)
    top = cols.top.astype(np.float64)
    bottom = cols.bottom.astype(np.float64)
    first, last = 0, cols.x.size - 1
    left = np.array([x[first], 0.5 * (top[first] + bottom[first])])
    right = np.array([x[last], 0.5 * (top[last] + bottom[last])])

    direction = _lip_direction(image, cols) if subpixel else None
    if direction is not None:
        # Project only the mouth's neighbourhood onto the lip colour direction.
        m = _MAX_HALF_WINDOW + max(_OUT_OFFSET)
        h, w = image.shape[:2]
        ox, oy = max(int(cols.x[first]) - m, 0), max(int(cols.top.min()) - m, 0)
        ex, ey = min(int(cols.x[last]) + m + 1, w), min(int(cols.bottom.max()) + m + 1, h)
        proj = image[oy:ey, ox:ex].astype(np.float32) @ direction.astype(np.float32)
        proj_cols = np.ascontiguousarray(proj.T)  # [column, row]
        cx = cols.x - ox
        top = _refine(proj_cols, cx, cols.top - oy, cols.bottom - oy, +1) + oy
        bottom = _refine(proj_cols, cx, cols.bottom - oy, cols.top - oy, -1) + oy
        # Corners: refine along the middle row of the end columns.
        rows = np.array([int(round(left[1])), int(round(right[1]))]) - oy
        ends = np.array([cx[first], cx[last]])
        far = np.array([cx[min(first + 8, last)], cx[max(last - 8, first)]])
        lx = _refine(proj, rows[:1], ends[:1], far[:1], +1)[0] + ox
        rx = _refine(proj, rows[1:], ends[1:], far[1:], -1)[0] + ox
        left = np.array([lx, left[1]])
        right = np.array([rx, right[1]])

    upper = np.vstack([left, np.stack([x, top], 1), right])
    lower = np.vstack([right, np.stack([x[::-1], bottom[::-1]], 1), left])
    half = n_points // 2
    return np.vstack([_resample_open(upper, half), _resample_open(lower, half)])
