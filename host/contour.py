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
   mouth corners are refined the same way along their row. The projection is
   luma (BT.601, ``cv2.COLOR_BGR2GRAY``) whenever lip and skin differ enough
   in brightness: the OAK delivers NV12, whose chroma has half the resolution
   (4:2:0), so colour edges are blurred and shifted by up to half a pixel
   while luma edges are not. Only for lips about as bright as the skin is the
   lip-minus-skin colour direction used; with neither contrast the contour
   stays at pixel precision.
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

import cv2
import numpy as np

from lipcap.errors import InputArrayError

from . import kernels
from .validate import check_bgr_image, check_mask

# Rows sampled outside and inside the edge to estimate the local skin and lip colours.
_OUT_OFFSET = (3, 4)
_IN_OFFSET = (2, 3)
_MAX_HALF_WINDOW = 6
_MIN_CONTRAST = 6.0  # lip-skin difference (0-255 units) below which edges stay at pixel precision
#: How far beyond the mask's pixels the sub-pixel step reads the image or edge plane.
PLANE_REACH = _MAX_HALF_WINDOW + max(_OUT_OFFSET)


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
    cols, top, bottom = kernels.scan_columns(mask[y0 : y1 + 1, x0 : x1 + 1])
    return ColumnEdges(cols + x0, top + y0, bottom + y0)


def _refine_lines(proj: np.ndarray, start_row: np.ndarray, start_col: np.ndarray, inward: np.ndarray,
                  vertical: np.ndarray, half: np.ndarray, slope: np.ndarray, n_cols: int) -> tuple[np.ndarray, float]:
    """Sub-pixel edge offsets along many pixel lines of a projected image at once
    (:func:`lipcap.host.kernels.refine_lines` with this module's window sizes).

    Line ``j`` starts at its first lip pixel ``(start_row[j], start_col[j])``
    and moves into the lip by ``inward[j]`` (+1 or -1) rows when
    ``vertical[j]``, else columns. ``half`` limits how far inside the lip
    level is sampled; ``slope`` widens the window. Lines ``0 … n_cols-1`` and
    ``n_cols … 2 n_cols-1`` are two runs of neighbouring columns whose skin
    and lip levels are smoothed along the run.

    Returns
    -------
    offsets : ndarray, shape (L,)
        Edge position along each line, in pixels inward from the start pixel's
        centre (negative: the edge lies outside the start pixel's centre).
    contrast : float
        Mean |lip level - skin level| over the lines.
    """
    return kernels.refine_lines(proj, start_row, start_col, inward, vertical, half, slope, n_cols,
                                _MAX_HALF_WINDOW, _OUT_OFFSET, _IN_OFFSET)


def _edge_samples(plane: np.ndarray, cols: ColumnEdges, oy: int, ox: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of ``plane`` (a crop at offset ``(ox, oy)``) just inside the lip and
    just outside it, above and below every column: ``(lip, skin)``, each (2C, ...)."""
    h = plane.shape[0]
    c = cols.x.size
    top, bottom = cols.top - oy, cols.bottom - oy
    mid = (top + bottom) // 2
    rows = np.concatenate([
        np.minimum(top + _IN_OFFSET[0], mid),  # lip, below the upper edge
        np.maximum(bottom - _IN_OFFSET[0], mid),  # lip, above the lower edge
        np.maximum(top - _OUT_OFFSET[1], 0),  # skin above
        np.minimum(bottom + _OUT_OFFSET[1], h - 1),  # skin below
    ])
    samples = plane[rows, np.tile(cols.x - ox, 4)].astype(np.float64)
    return samples[: 2 * c], samples[2 * c :]


def _colour_projection(crop: np.ndarray, cols: ColumnEdges, oy: int, ox: int) -> np.ndarray | None:
    """The crop projected on its mean lip-minus-skin colour direction, or None
    when lip and skin do not differ in colour either."""
    lip, skin = _edge_samples(crop, cols, oy, ox)
    d = lip.mean(axis=0) - skin.mean(axis=0)
    norm = float(np.linalg.norm(d))
    if norm < _MIN_CONTRAST:
        return None
    return cv2.transform(crop.astype(np.float32), (d / norm).astype(np.float32).reshape(1, 3))


def _resample_loop(xs: np.ndarray, ys: np.ndarray, corner: int, half: int) -> np.ndarray:
    """Resample a closed loop given as vertices ``0 … M-1`` (vertex ``M-1`` repeats
    vertex 0) so that each of its two halves, split at vertex ``corner``, gets
    ``half`` points evenly spaced by arc length, starting at vertex 0 and at
    vertex ``corner``."""
    return kernels.resample_loop(np.ascontiguousarray(xs, np.float64), np.ascontiguousarray(ys, np.float64),
                                 int(corner), int(half))


@dataclass(frozen=True)
class LipEdges:
    """The outer lip edge per column, sub-pixel where refined (image coordinates).

    Attributes
    ----------
    x : ndarray, shape (C,), float
        Columns holding lip pixels, increasing (integers as floats).
    top, bottom : ndarray, shape (C,), float
        Upper and lower outer edge ``y`` in each column.
    left, right : ndarray, shape (2,), float
        The mouth corners ``(x, y)``.
    """

    x: np.ndarray
    top: np.ndarray
    bottom: np.ndarray
    left: np.ndarray
    right: np.ndarray


def outline(edges: LipEdges, n_points: int) -> np.ndarray:
    """The closed contour of :class:`LipEdges`, resampled to ``n_points`` (see :func:`outer_contour`)."""
    x, top, bottom, left, right = edges.x, edges.top, edges.bottom, edges.left, edges.right
    # Loop: left corner, upper contour, right corner, lower contour back, left corner.
    xs = np.concatenate([[left[0]], x, [right[0]], x[::-1], [left[0]]])
    ys = np.concatenate([[left[1]], top, [right[1]], bottom[::-1], [left[1]]])
    return _resample_loop(xs, ys, x.size + 1, n_points // 2)


def outer_contour(
    image: np.ndarray,
    mask: np.ndarray,
    n_points: int = 200,
    subpixel: bool = True,
    bbox: tuple[int, int, int, int] | None = None,
    plane: np.ndarray | None = None,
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
    plane : ndarray, shape (H, W), optional
        Where to find the sub-pixel edges instead of luma (see :func:`lip_edges`).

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
    if n_points < 4 or n_points % 2:
        raise InputArrayError(f"n_points must be an even number >= 4, got {n_points}")
    edges = lip_edges(image, mask, subpixel, bbox, plane)
    return None if edges is None else outline(edges, n_points)


def lip_edges(
    image: np.ndarray,
    mask: np.ndarray,
    subpixel: bool = True,
    bbox: tuple[int, int, int, int] | None = None,
    plane: np.ndarray | None = None,
) -> LipEdges | None:
    """Steps 1-2 of the module docstring: the column scan and its sub-pixel edges.

    Parameters are those of :func:`outer_contour`, and ``plane``: an (H, W)
    image to find the sub-pixel edges in instead of luma or the colour
    projection (e.g. the classifier's lip probability). Returns None when the
    mask is empty or spans fewer than 2 columns.
    """
    check_bgr_image(image)
    check_mask(mask)
    if mask.shape != image.shape[:2]:
        raise InputArrayError(f"mask shape {mask.shape} does not match image shape {image.shape[:2]}")
    if plane is not None and plane.shape != mask.shape:
        raise InputArrayError(f"edge plane shape {plane.shape} does not match mask shape {mask.shape}")
    cols = scan_columns(mask, bbox)
    if cols.x.size < 2:
        return None
    x = cols.x.astype(np.float64)
    top = cols.top.astype(np.float64)
    bottom = cols.bottom.astype(np.float64)
    first, last = 0, cols.x.size - 1
    left = np.array([x[first], 0.5 * (top[first] + bottom[first])])
    right = np.array([x[last], 0.5 * (top[last] + bottom[last])])

    if subpixel:
        # Work on the mouth's neighbourhood only.
        m = PLANE_REACH
        h, w = image.shape[:2]
        ox, oy = max(int(cols.x[first]) - m, 0), max(int(cols.top.min()) - m, 0)
        ex, ey = min(int(cols.x[last]) + m + 1, w), min(int(cols.bottom.max()) + m + 1, h)
        crop = image[oy:ey, ox:ex]  # a view: OpenCV and the kernels read strided rows
        c = cols.x.size
        row_l, row_r = int(round(left[1])), int(round(right[1]))
        # Lines: every column from the top, every column from the bottom, the two corner rows.
        lines = (*kernels.column_lines(cols.x, cols.top, cols.bottom, ox, oy, row_l, row_r, min(4, c // 2)), c)
        # Luma first (see _colour_projection for when colour is used instead).
        if plane is not None:
            off, contrast = _refine_lines(plane[oy:ey, ox:ex], *lines)
        else:
            off, contrast = _refine_lines(cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY), *lines)
        if contrast < _MIN_CONTRAST and plane is None:
            proj = _colour_projection(crop, cols, oy, ox)
            off = _refine_lines(proj, *lines)[0] if proj is not None else None
        if off is not None:
            top = cols.top + off[:c]
            bottom = cols.bottom - off[c : 2 * c]
            left = np.array([cols.x[first] + off[-2], left[1]])
            right = np.array([cols.x[last] - off[-1], right[1]])

    return LipEdges(x, np.asarray(top, np.float64), np.asarray(bottom, np.float64), left, right)
