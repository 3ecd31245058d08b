"""Compiled loops of the per-frame vision steps (numba, compiled on first use and cached on disk).

Each kernel is one pass over small arrays that NumPy would spread over a dozen
calls: at camera rate the calls, not the arithmetic, were the cost (issue #16:
the chain at ≤ 0.15 × the plain NumPy reference). Callers keep the checks and
the documented behaviour; these functions trust their arguments.

Coordinates: ``x`` = column, ``y`` = row, pixel centres at integers.
"""
from __future__ import annotations

import numba
import numpy as np

#: How every compiled loop of lipcap is compiled (also host/corners.py, host/band_kernels.py):
#: cache=True compiles once per machine (under __pycache__), later processes load it in milliseconds.
compiled = numba.njit(cache=True, nogil=True, boundscheck=False)
_jit = compiled


@_jit
def scan_columns(sub):
    """First lip row from the top and from the bottom of every column of a mask.

    Parameters
    ----------
    sub : ndarray, shape (h, w), bool
        The mask (or its bounding box).

    Returns
    -------
    cols, top, bottom : ndarray, shape (C,), int64
        Columns holding lip pixels (increasing) and their first rows from the top / bottom.
    """
    h, w = sub.shape
    cols = np.empty(w, np.int64)
    top = np.empty(w, np.int64)
    bottom = np.empty(w, np.int64)
    n = 0
    for c in range(w):
        t = -1
        for r in range(h):
            if sub[r, c]:
                t = r
                break
        if t < 0:
            continue
        b = h - 1
        while not sub[b, c]:
            b -= 1
        cols[n] = c
        top[n] = t
        bottom[n] = b
        n += 1
    return cols[:n], top[:n], bottom[:n]


@_jit
def _box_run(v, start, n, radius, out):
    """Mean over ``2 radius + 1`` neighbours along ``v[start:start+n]``, ends replicated."""
    for i in range(n):
        s = 0.0
        for d in range(-radius, radius + 1):
            j = min(max(i + d, 0), n - 1)
            s += v[start + j]
        out[start + i] = s / (2 * radius + 1)


@_jit
def refine_lines(proj, start_row, start_col, inward, vertical, half, slope, n_cols,
                 max_half, out_offsets, in_offsets):
    """Sub-pixel edge offsets along pixel lines of a plane (see :mod:`lipcap.host.contour`, step 2).

    Line ``j`` starts at its first lip pixel ``(start_row[j], start_col[j])`` and moves into
    the lip by ``inward[j]`` (+1 or -1) rows when ``vertical[j]``, else columns; samples beyond
    the plane repeat its border. The skin level is the mean of the samples ``out_offsets``
    outside, the lip level of those ``in_offsets`` inside (no deeper than ``half[j]``); for
    lines ``0 … 2 n_cols - 1`` (two runs of neighbouring columns) both levels are averaged
    over 7 neighbours along the run. Coverage ``c = clip((v - skin) / (lip - skin), 0, 1)``
    summed over the window ``[-w_out, w_in]`` (widened by ``slope``) is ``w_in + 0.5 - edge``.

    Parameters
    ----------
    proj : ndarray, shape (h, w), uint8 or float32
    start_row, start_col, inward, half : ndarray, shape (L,), int64
    vertical : ndarray, shape (L,), bool
    slope : ndarray, shape (L,), float64
        |d edge / d column| at each line (0 for the corner lines).
    n_cols : int
    max_half : int
        Widest half-window (samples each side of the start pixel).
    out_offsets, in_offsets : tuple of two ints

    Returns
    -------
    offsets : ndarray, shape (L,), float64
        Edge position along each line, pixels inward from the start pixel's centre.
    contrast : float
        Mean |lip level - skin level| over the lines.
    """
    h, w = proj.shape
    n_lines = start_row.size
    k = 2 * max_half + 1
    prof = np.empty((n_lines, k))
    out_level = np.empty(n_lines)
    in_level = np.empty(n_lines)
    for j in range(n_lines):
        dr = inward[j] if vertical[j] else 0
        dc = 0 if vertical[j] else inward[j]
        for i in range(k):
            step = i - max_half
            r = min(max(start_row[j] + dr * step, 0), h - 1)
            c = min(max(start_col[j] + dc * step, 0), w - 1)
            prof[j, i] = proj[r, c]
        out_level[j] = 0.5 * (prof[j, max_half - out_offsets[0]] + prof[j, max_half - out_offsets[1]])
        in_level[j] = 0.5 * (prof[j, max_half + min(in_offsets[0], half[j])]
                             + prof[j, max_half + min(in_offsets[1], half[j])])
    if n_cols > 1:  # levels vary slowly along the mouth: average neighbouring columns
        tmp = np.empty(2 * n_cols)
        for level in (out_level, in_level):
            for run in range(2):
                _box_run(level, run * n_cols, n_cols, 3, tmp)
            level[: 2 * n_cols] = tmp
    offsets = np.empty(n_lines)
    contrast = 0.0
    for j in range(n_lines):
        span = in_level[j] - out_level[j]
        contrast += abs(span)
        if abs(span) < 1e-6:
            span = 1e-6
        widen = int(np.ceil(slope[j] * 0.5))
        w_out = min(2 + widen, max_half)
        w_in = min(min(1 + widen, max_half), half[j])
        total = 0.0
        for i in range(max_half - w_out, max_half + w_in + 1):
            cov = (prof[j, i] - out_level[j]) / span
            total += min(max(cov, 0.0), 1.0)
        offsets[j] = w_in + 0.5 - total
    return offsets, contrast / n_lines


@_jit
def resample_loop(xs, ys, corner, half):
    """Resample a closed loop (vertex ``M-1`` repeats vertex 0) so each of its halves, split at
    vertex ``corner``, gets ``half`` points evenly spaced by arc length, from vertex 0 and from
    vertex ``corner``.

    Parameters
    ----------
    xs, ys : ndarray, shape (M,), float64
    corner, half : int

    Returns
    -------
    ndarray, shape (2 half, 2), float64
        ``(x, y)`` points.
    """
    m = xs.size
    s = np.empty(m)
    s[0] = 0.0
    for i in range(1, m):
        s[i] = s[i - 1] + np.hypot(xs[i] - xs[i - 1], ys[i] - ys[i - 1])
    split, total = s[corner], s[m - 1]
    out = np.empty((2 * half, 2))
    seg = 0
    for p in range(2 * half):
        f = (p % half) / half
        t = f * split if p < half else split + f * (total - split)
        # np.interp semantics: the last segment whose start is <= t (t never decreases).
        while seg < m - 2 and s[seg + 1] <= t:
            seg += 1
        d = s[seg + 1] - s[seg]
        if d > 0.0:
            a = (t - s[seg]) / d
            a = min(max(a, 0.0), 1.0)
        else:
            a = 0.0
        if t >= s[m - 1]:
            out[p, 0], out[p, 1] = xs[m - 1], ys[m - 1]
        else:
            out[p, 0] = xs[seg] + a * (xs[seg + 1] - xs[seg])
            out[p, 1] = ys[seg] + a * (ys[seg + 1] - ys[seg])
    return out


@_jit
def region_boxes(labels, n):
    """Pixel count and inclusive bounding box of every label of a labelled image.

    Parameters
    ----------
    labels : ndarray, shape (H, W), int32
        0 = background, regions ``1 … n-1``.
    n : int

    Returns
    -------
    area : ndarray, shape (n,), int64
    box : ndarray, shape (n, 4), int64
        ``x0, y0, x1, y1`` per label (``x0 > x1`` for a label with no pixel).
    """
    h, w = labels.shape
    area = np.zeros(n, np.int64)
    box = np.empty((n, 4), np.int64)
    box[:, 0] = w
    box[:, 1] = h
    box[:, 2] = -1
    box[:, 3] = -1
    for r in range(h):
        for c in range(w):
            lab = labels[r, c]
            if lab == 0:
                continue
            area[lab] += 1
            if c < box[lab, 0]:
                box[lab, 0] = c
            if c > box[lab, 2]:
                box[lab, 2] = c
            if r < box[lab, 1]:
                box[lab, 1] = r
            box[lab, 3] = r
    return area, box


@_jit
def paint_labels(labels, keep, x0, y0, x1, y1, out):
    """``out[r, c] = keep[labels[r, c]]`` inside the inclusive box ``x0 … x1, y0 … y1``."""
    for r in range(y0, y1 + 1):
        for c in range(x0, x1 + 1):
            out[r, c] = keep[labels[r, c]]


@_jit
def _model_edge(part_x, part_y, x):
    """``y`` of a contour part (points in any order along x) at columns ``x``, by linear
    interpolation over the points sorted by ``x`` (stable), ends held."""
    order = np.argsort(part_x, kind="mergesort")
    return np.interp(x, part_x[order], part_y[order])


@_jit
def fit_edges(x, top, bottom, left, right, mean, components, origin, corners, n_points, k, min_outlier_px,
              iterations):
    """The loop of :func:`lipcap.host.shape_fit.constrain_edges`: outline → project on the
    model → reconstruct → columns whose edge lies beyond ``max(min_outlier_px, k × 1.4826 ×
    MAD)`` of the reconstruction's take its edge; repeated until the same columns come out.

    Parameters
    ----------
    x, top, bottom : ndarray, shape (C,), float64
        Measured edges (input-frame pixels).
    left, right : ndarray, shape (2,), float64
        The mouth corners ``(x, y)``.
    mean : ndarray, shape (2N,)
    components : ndarray, shape (n, 2N)
        Unit principal directions (the coefficients' scale cancels in project → reconstruct).
    origin : ndarray, shape (2,)
    corners : bool
        ``"corners"`` normalisation (the reconstruction is placed on the contour's corner
        midpoint) rather than ``"roi-centre"``.
    n_points : int
    k, min_outlier_px : float
    iterations : int

    Returns
    -------
    top, bottom : ndarray, shape (C,), float64
        The edges with outlier columns replaced (the inputs themselves when none was).
    replaced : int
        Columns replaced (upper and lower counted apart).
    """
    c = x.size
    half = n_points // 2
    m = 2 * c + 3
    xs = np.empty(m)
    ys = np.empty(m)
    measured = np.concatenate((top, bottom))
    current = measured.copy()
    replaced = np.zeros(2 * c, np.bool_)
    predicted = np.empty(2 * c)
    for _ in range(iterations):
        # outline(): left corner, upper edge, right corner, lower edge back, left corner.
        xs[0], ys[0] = left[0], left[1]
        for i in range(c):
            xs[1 + i], ys[1 + i] = x[i], current[i]
            xs[c + 2 + i], ys[c + 2 + i] = x[c - 1 - i], current[2 * c - 1 - i]
        xs[c + 1], ys[c + 1] = right[0], right[1]
        xs[m - 1], ys[m - 1] = left[0], left[1]
        contour = resample_loop(xs, ys, c + 1, half)
        v = contour.reshape(-1).copy()
        if corners:
            mx, my = 0.5 * (contour[0, 0] + contour[half, 0]), 0.5 * (contour[0, 1] + contour[half, 1])
        else:
            mx, my = origin[0], origin[1]
        v[0::2] -= mx
        v[1::2] -= my
        d = v - mean
        recon = mean + components.T @ (components @ d)
        rx = recon[0::2] + mx
        ry = recon[1::2] + my
        if corners:  # on the contour's own corner midpoint
            rx -= 0.5 * (recon[0] + recon[2 * half])
            ry -= 0.5 * (recon[1] + recon[2 * half + 1])
        # The reconstruction's upper part (left corner → right corner) and lower part.
        predicted[:c] = _model_edge(rx[: half + 1], ry[: half + 1], x)
        lx = np.concatenate((rx[half:], rx[:1]))[::-1].copy()
        ly = np.concatenate((ry[half:], ry[:1]))[::-1].copy()
        predicted[c:] = _model_edge(lx, ly, x)
        resid = measured - predicted
        scale = 1.4826 * np.median(np.abs(resid - np.median(resid)))
        limit = max(min_outlier_px, k * scale)
        settled = True
        count = 0
        for i in range(2 * c):
            now = abs(resid[i]) > limit
            if now != replaced[i]:
                settled = False
            replaced[i] = now
            count += now
        if count == 0:
            return top, bottom, 0
        for i in range(2 * c):
            current[i] = predicted[i] if replaced[i] else measured[i]
        if settled:
            break
    return current[:c].copy(), current[c:].copy(), int(replaced.sum())


@_jit
def column_lines(x, top, bottom, ox, oy, row_l, row_r, corner_half):
    """The pixel lines :func:`refine_lines` refines for a column scan (plane offset ``ox, oy``):
    every column from the top (inward +1), every column from the bottom (-1), then the two
    corner rows (left corner inward +1 along the row, right corner -1).

    Parameters
    ----------
    x, top, bottom : ndarray, shape (C,), int64
        The column scan (image coordinates).
    ox, oy : int
        Offset of the plane the lines index.
    row_l, row_r : int
        Rows of the left and right corners (image coordinates).
    corner_half : int
        Deepest lip sample of the corner lines.

    Returns
    -------
    start_row, start_col, inward, half : ndarray, shape (2C + 2,), int64
    vertical : ndarray, shape (2C + 2,), bool
    slope : ndarray, shape (2C + 2,), float64
        |d edge / d column| (central differences, one-sided at the ends; 0 for the corners).
    """
    c = x.size
    n = 2 * c + 2
    start_row = np.empty(n, np.int64)
    start_col = np.empty(n, np.int64)
    inward = np.ones(n, np.int64)
    half = np.empty(n, np.int64)
    vertical = np.ones(n, np.bool_)
    slope = np.zeros(n)
    for i in range(c):
        start_row[i], start_row[c + i] = top[i] - oy, bottom[i] - oy
        start_col[i] = start_col[c + i] = x[i] - ox
        inward[c + i] = -1
        half[i] = half[c + i] = (bottom[i] - top[i]) // 2
    for run, e in ((0, top), (1, bottom)):
        if c > 1:
            slope[run * c] = abs(e[1] - e[0])
            slope[run * c + c - 1] = abs(e[c - 1] - e[c - 2])
            for i in range(1, c - 1):
                slope[run * c + i] = abs(e[i + 1] - e[i - 1]) * 0.5
    start_row[n - 2], start_row[n - 1] = row_l - oy, row_r - oy
    start_col[n - 2], start_col[n - 1] = x[0] - ox, x[c - 1] - ox
    inward[n - 1] = -1
    vertical[n - 2] = vertical[n - 1] = False
    half[n - 2] = half[n - 1] = corner_half
    return start_row, start_col, inward, vertical, half, slope


@_jit
def lookup_bgr(image, table, out, cut=256):
    """``out[r, c] = table[B | G << 8 | R << 16]`` of every pixel: a colour lookup table.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR pixels (a view of a larger frame is fine).
    table : ndarray, shape (2**24,), uint8
    out : ndarray, shape (H, W), uint8
        Filled.
    cut : int
        Also find the inclusive box of the values ``>= cut`` (256: none can be).

    Returns
    -------
    out : ndarray, shape (H, W), uint8
    box : tuple of 4 ints
        ``x0, y0, x1, y1`` of the values ``>= cut``; ``x1 < x0`` when there is none.
    """
    h, w, _ = image.shape
    x0, y0, x1, y1 = w, h, -1, -1
    for r in range(h):
        top = 0  # the row's largest value: a branch per pixel would cost more than the lookup
        for c in range(w):
            v = table[np.int64(image[r, c, 0]) | (np.int64(image[r, c, 1]) << 8)
                      | (np.int64(image[r, c, 2]) << 16)]
            out[r, c] = v
            top = max(top, v)
        if top >= cut:  # a row holding a value at or above the cut: its first and last
            if y1 < 0:
                y0 = r
            y1 = r
            c = 0
            while out[r, c] < cut:
                c += 1
            x0 = min(x0, c)
            c = w - 1
            while out[r, c] < cut:
                c -= 1
            x1 = max(x1, c)
    return out, (x0, y0, x1, y1)


@_jit
def strided_medians(image, boxes):
    """Per-channel medians of the pixels of strided boxes of an image, by counting.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
    boxes : ndarray, shape (P, 6), int64
        ``row_start, row_stop, row_step, col_start, col_stop, col_step`` per box (Python slice
        bounds, already clipped to the image; boxes must not overlap).

    Returns
    -------
    medians : ndarray, shape (3,), float64
        The mean of the two middle order statistics per channel (``np.median``).
    n : int
        Pixels counted (0: the medians are meaningless).
    """
    hist = np.zeros((3, 256), np.int64)
    n = 0
    for p in range(boxes.shape[0]):
        for r in range(boxes[p, 0], boxes[p, 1], boxes[p, 2]):
            for c in range(boxes[p, 3], boxes[p, 4], boxes[p, 5]):
                for k in range(3):
                    hist[k, image[r, c, k]] += 1
                n += 1
    out = np.zeros(3)
    if n == 0:
        return out, 0
    lo_rank, hi_rank = (n - 1) // 2 + 1, n // 2 + 1  # 1-based ranks of the two middle values
    for k in range(3):
        acc = 0
        lo = hi = -1
        for v in range(256):
            acc += hist[k, v]
            if lo < 0 and acc >= lo_rank:
                lo = v
            if acc >= hi_rank:
                hi = v
                break
        out[k] = 0.5 * (lo + hi)
    return out, n



@_jit
def _similarity(sx, sy, tx, ty, w):
    """Weighted least-squares similarity taking points ``s`` onto ``t``: ``(a_re, a_im, csx, csy,
    ctx, cty)`` with ``T(z) = a (z - cs) + ct`` in complex numbers (``a = 0`` for a point-like ``s``)."""
    sw = w.sum()
    csx, csy = (w * sx).sum() / sw, (w * sy).sum() / sw
    ctx, cty = (w * tx).sum() / sw, (w * ty).sum() / sw
    num_re = num_im = den = 0.0
    for i in range(sx.size):
        dx, dy, ex, ey = sx[i] - csx, sy[i] - csy, tx[i] - ctx, ty[i] - cty
        num_re += w[i] * (dx * ex + dy * ey)  # conj(d) e
        num_im += w[i] * (dx * ey - dy * ex)
        den += w[i] * (dx * dx + dy * dy)
    if den <= 0.0:
        return 0.0, 0.0, csx, csy, ctx, cty
    return num_re / den, num_im / den, csx, csy, ctx, cty


@_jit
def _solve_small(a, b):
    """``a x = b`` for a small symmetric positive definite ``a`` (Gaussian elimination, no pivoting)."""
    n = b.size
    a = a.copy()
    x = b.copy()
    for i in range(n):
        for j in range(i + 1, n):
            f = a[j, i] / a[i, i]
            for q in range(i, n):
                a[j, q] -= f * a[i, q]
            x[j] -= f * x[i]
    for i in range(n - 1, -1, -1):
        for q in range(i + 1, n):
            x[i] -= a[i, q] * x[q]
        x[i] /= a[i, i]
    return x


@_jit
def prior_shape(x, top, bottom, left, right, mean, components, std, clip_sd, k, min_px, floor0, shrink,
                rounds):
    """The loop of :func:`lipcap.host.shape_prior.fit_shape`: the prior's shape nearest measured
    edges up to a similarity, places looking straight up or down to the edge in their column,
    places beyond ``max(floor, k × 1.4826 × MAD)`` without weight in the next round (the floor
    ``floor0 × shrink^round``, at least ``min_px``).

    Parameters
    ----------
    x, top, bottom : ndarray, shape (C,), float64
        Measured edges; ``x`` increasing.
    left, right : ndarray, shape (2,), float64
        The mouth corners.
    mean : ndarray, shape (2M,)
    components : ndarray, shape (n, 2M)
    std : ndarray, shape (n,)
    clip_sd, k, min_px, floor0, shrink : float
    rounds : int

    Returns
    -------
    zx, zy : ndarray, shape (M,)
        The fitted shape in the edges' frame.
    w : ndarray, shape (M,)
        The places' weights (1 or 0) in the last round.
    """
    c = x.size
    m = mean.size // 2
    half = m // 2
    nc = components.shape[0]
    xs = np.empty(2 * c + 3)
    ys = np.empty(2 * c + 3)
    xs[0], ys[0] = left[0], left[1]
    for i in range(c):
        xs[1 + i], ys[1 + i] = x[i], top[i]
        xs[c + 2 + i], ys[c + 2 + i] = x[c - 1 - i], bottom[c - 1 - i]
    xs[c + 1], ys[c + 1] = right[0], right[1]
    xs[2 * c + 2], ys[2 * c + 2] = left[0], left[1]
    start = resample_loop(xs, ys, c + 1, half)  # the first targets: the measured outline by arc length
    tx = start[:, 0].copy()
    ty = start[:, 1].copy()
    w = np.ones(m)
    shape = mean.copy()
    zx = np.empty(m)
    zy = np.empty(m)
    wd = np.empty(2 * m)
    d = np.empty(2 * m)
    for rnd in range(rounds):
        sx, sy = shape[0::2].copy(), shape[1::2].copy()
        are, aim, csx, csy, ctx, cty = _similarity(sx, sy, tx, ty, w)
        mag = are * are + aim * aim
        if nc > 0 and mag > 0.0:
            for i in range(m):  # the targets taken back into the prior's frame: (t - ct) / a + cs
                ex, ey = tx[i] - ctx, ty[i] - cty
                d[2 * i] = (ex * are + ey * aim) / mag + csx - mean[2 * i]
                d[2 * i + 1] = (ey * are - ex * aim) / mag + csy - mean[2 * i + 1]
                wd[2 * i] = w[i]
                wd[2 * i + 1] = w[i]
            uw = components * wd
            a = uw @ components.T
            for i in range(nc):
                a[i, i] += 1e-9
            b = _solve_small(a, uw @ d)
            for i in range(nc):
                b[i] = min(max(b[i], -clip_sd * std[i]), clip_sd * std[i])
            shape = mean + components.T @ b
            sx, sy = shape[0::2].copy(), shape[1::2].copy()
            are, aim, csx, csy, ctx, cty = _similarity(sx, sy, tx, ty, w)
        for i in range(m):
            dx, dy = sx[i] - csx, sy[i] - csy
            zx[i] = are * dx - aim * dy + ctx
            zy[i] = aim * dx + are * dy + cty
        # New targets: straight above / below each place, in the column it sits over.
        for i in range(m):
            xi = min(max(zx[i], x[0]), x[c - 1])
            tx[i] = zx[i]
            if 0 < i < half:
                ty[i] = np.interp(xi, x, top)
            elif i > half:
                ty[i] = np.interp(xi, x, bottom)
        tx[0], ty[0] = left[0], left[1]
        tx[half], ty[half] = right[0], right[1]
        r = np.sqrt((tx - zx) ** 2 + (ty - zy) ** 2)
        scale = 1.4826 * np.median(np.abs(r - np.median(r)))
        limit = max(max(min_px, floor0 * shrink ** rnd), k * scale)
        count = 0
        for i in range(m):
            w[i] = 1.0 if r[i] <= limit else 0.0
            count += r[i] <= limit
        if count < max(4, m // 4):
            w[:] = 1.0  # no consensus to trust: a plain fit
    return zx, zy, w


@_jit
def prior_replace(x, top, bottom, zx, zy, k, min_px):
    """Edge columns beyond ``max(min_px, k × 1.4826 × MAD)`` of a fitted shape ``(zx, zy)`` (M,)
    take its edge, held at the other lip's edge where it would cross it: ``(top, bottom,
    replaced)``, the inputs themselves when none is replaced."""
    c = x.size
    half = zx.size // 2
    lx = np.empty(half + 1)
    ly = np.empty(half + 1)
    lx[:half] = zx[half:]
    ly[:half] = zy[half:]
    lx[half], ly[half] = zx[0], zy[0]
    predicted = np.concatenate((_model_edge(zx[: half + 1].copy(), zy[: half + 1].copy(), x),
                                _model_edge(lx, ly, x)))
    measured = np.concatenate((top, bottom))
    resid = measured - predicted
    scale = 1.4826 * np.median(np.abs(resid - np.median(resid)))
    limit = max(min_px, k * scale)
    out = np.abs(resid) > limit
    n = int(out.sum())
    if n == 0:
        return top, bottom, 0
    current = np.where(out, predicted, measured)
    top, bottom = current[:c].copy(), current[c:].copy()
    for i in range(c):  # a replaced edge must not cross the other lip's (a flat lip beyond the prior)
        if top[i] > bottom[i]:
            if out[i] and out[c + i]:
                top[i] = bottom[i] = 0.5 * (top[i] + bottom[i])
            elif out[i]:
                top[i] = bottom[i]
            elif out[c + i]:
                bottom[i] = top[i]
    return top, bottom, n

_warm = False


@compiled
def loop_normals(c):
    """Outward unit normals of a closed loop (N, 2) float64: the chord between each point's
    neighbours turned by 90°, to the side the loop's shoelace sum says is outside (y down: positive
    for left corner → upper lip → right corner → lower lip); (N, 2)."""
    n = c.shape[0]
    area = 0.0
    for i in range(n):
        j = (i + 1) % n
        area += c[i, 0] * c[j, 1] - c[j, 0] * c[i, 1]
    sign = 1.0 if area >= 0.0 else -1.0
    out = np.empty((n, 2))
    for i in range(n):
        tx = c[(i + 1) % n, 0] - c[(i - 1) % n, 0]
        ty = c[(i + 1) % n, 1] - c[(i - 1) % n, 1]
        norm = max(np.hypot(tx, ty), 1e-12)
        out[i, 0] = sign * ty / norm
        out[i, 1] = -sign * tx / norm
    return out


@compiled
def normal_samples(image, points, normals, first, count):
    """Bilinear colours of ``image`` (H, W, C) uint8 along each point's normal, at offsets ``first``,
    ``first + 1`` … (``count`` of them) pixels: (M, count, C) float32. Pixel centres at integers;
    beyond the image the nearest edge pixel (as OpenCV's BORDER_REPLICATE)."""
    h, w, ch = image.shape
    m = points.shape[0]
    out = np.empty((m, count, ch), np.float32)
    for j in range(m):
        for k in range(count):
            o = first + k
            x = min(max(points[j, 0] + o * normals[j, 0], 0.0), w - 1.0)
            y = min(max(points[j, 1] + o * normals[j, 1], 0.0), h - 1.0)
            x0, y0 = int(x), int(y)
            x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
            fx, fy = x - x0, y - y0
            for c in range(ch):
                top = image[y0, x0, c] * (1.0 - fx) + image[y0, x1, c] * fx
                bottom = image[y1, x0, c] * (1.0 - fx) + image[y1, x1, c] * fx
                out[j, k, c] = top * (1.0 - fy) + bottom * fy
    return out


@compiled
def profile_search(samples, mean, inv_var, search):
    """Best shift of each place's profile (:func:`lipcap.host.edge_profiles.profile_shifts`).

    Parameters
    ----------
    samples : (M, 2L + 2S + 1, C) float32
        Colours along each place's normal at -L-S … +L+S px.
    mean : (M, 2L + 1, C) float32
        The model's profiles (each channel's profile mean removed).
    inv_var : (2L + 1, C) float32
    search : int
        S.

    Returns
    -------
    shift : (M,) float64
        The shift (px, + outwards) whose profile, its channel means removed, is nearest the
        model's; sub-pixel by a parabola through the costs either side.
    distance : (M,) float64
        That profile's variance-weighted squared distance per sample and channel.
    """
    m, _, ch = samples.shape
    t = mean.shape[1]
    nk = 2 * search + 1
    shift = np.empty(m)
    distance = np.empty(m)
    cost = np.empty(nk)
    for j in range(m):
        for k in range(nk):
            total = 0.0
            for c in range(ch):
                mu = 0.0
                for i in range(t):
                    mu += samples[j, k + i, c]
                mu /= t
                for i in range(t):
                    d = samples[j, k + i, c] - mu - mean[j, i, c]
                    total += d * d * inv_var[i, c]
            cost[k] = total
        b = 0
        for k in range(1, nk):
            if cost[k] < cost[b]:
                b = k
        s = float(b - search)
        if 0 < b < nk - 1:
            curv = cost[b - 1] - 2.0 * cost[b] + cost[b + 1]
            if curv > 0.0:
                s += 0.5 * (cost[b - 1] - cost[b + 1]) / curv
        shift[j] = s
        distance[j] = cost[b] / (t * ch)
    return shift, distance


@compiled
def _isotonic(v, lo, hi, out):
    """Least-squares non-decreasing fit of ``v`` (pool adjacent violators), clipped to [lo, hi],
    into ``out``."""
    n = v.size
    level = np.empty(n)
    weight = np.empty(n)
    count = np.empty(n, np.int64)
    k = -1
    for i in range(n):
        k += 1
        level[k] = v[i]
        weight[k] = 1.0
        count[k] = 1
        while k > 0 and level[k - 1] > level[k]:
            w = weight[k - 1] + weight[k]
            level[k - 1] = (level[k - 1] * weight[k - 1] + level[k] * weight[k]) / w
            weight[k - 1] = w
            count[k - 1] += count[k]
            k -= 1
    i = 0
    for b in range(k + 1):
        for _ in range(count[b]):
            out[i] = min(max(level[b], lo), hi)
            i += 1


@compiled
def monotone_halves(c):
    """A contour (N, 2) in the outer contour's order (point 0 the left corner, N/2 the right) whose
    two lips each run left to right without turning back: each lip's inner points' ``x`` replaced
    by its least-squares non-decreasing fit (from the left corner), kept between the corners'
    ``x``; ``y`` untouched. A curl (the contour crossing itself) becomes a steep stretch."""
    n = c.shape[0]
    h = n // 2
    out = c.copy()
    if n < 4:
        return out
    lo, hi = c[0, 0], c[h, 0]
    if not lo < hi:
        return out
    up = np.empty(h - 1)
    _isotonic(np.ascontiguousarray(c[1:h, 0]), lo, hi, up)
    out[1:h, 0] = up
    low = np.empty(n - h - 1)
    _isotonic(np.ascontiguousarray(c[h + 1:, 0][::-1]), lo, hi, low)
    out[h + 1:, 0] = low[::-1]
    return out


def warm_up() -> None:
    """Load (the first time on a machine: compile, seconds) every kernel for the array kinds the
    chain hands them — contiguous and strided views, 8-bit and float planes — once per process,
    so that a live run's first frames do not pay for it."""
    global _warm
    if _warm:
        return
    frame = np.zeros((12, 16, 3), np.uint8)
    table = np.zeros(1 << 24, np.uint8)
    table.setflags(write=False)  # as the classifiers' tables are
    for img in (frame, frame[1:11, 1:15]):
        lookup_bgr(img, table, np.empty(img.shape[:2], np.uint8), 128)
        strided_medians(img, np.array([[0, 4, 2, 0, 4, 2]], np.int64))
    mask = np.zeros((12, 16), bool)
    mask[3:8, 2:12] = True
    for m in (mask, mask[1:, 1:], mask.view(np.uint8), mask.view(np.uint8)[1:, 1:]):
        scan_columns(m)
    cols, top, bottom = scan_columns(mask)
    lines = column_lines(cols, top, bottom, 0, 0, 5, 5, 4)
    plane = np.zeros((12, 16), np.uint8)  # luma from cvtColor, or a contiguous probability crop
    for p in (plane, plane[1:, 1:], frame[..., 0], np.zeros((12, 16), np.float32),
              np.zeros((12, 16), np.float32)[1:, 1:]):
        refine_lines(p, *lines, cols.size, 6, (3, 4), (2, 3))
    x = cols.astype(np.float64)
    resample_loop(np.r_[0.0, x, 12.0, x[::-1], 0.0], np.r_[5.0, top + 0.0, 5.0, bottom[::-1] + 0.0, 5.0],
                  cols.size + 1, 4)
    labels = mask.astype(np.int32)
    area, _ = region_boxes(labels, 2)
    paint_labels(labels, area > 0, 0, 0, 15, 11, np.zeros((12, 16), bool))
    paint_labels(labels, area > 0, 0, 0, 14, 10, np.zeros((12, 16), bool)[1:, 1:])
    mean = np.zeros(16)
    fit_edges(x, top + 0.0, bottom + 0.0, np.array([0.0, 5.0]), np.array([12.0, 5.0]), mean,
              np.eye(16)[:2].copy(), np.zeros(2), True, 8, 3.0, 1.0, 3)
    loop = np.array([[0.0, 5.0], [6.0, 2.0], [12.0, 5.0], [6.0, 8.0]])
    for img in (frame, frame[1:11, 1:15]):
        normal_samples(img, loop, loop_normals(loop), -2, 5)
    profile_search(np.zeros((4, 7, 3), np.float32), np.zeros((4, 3, 3), np.float32),
                   np.ones((3, 3), np.float32), 2)
    monotone_halves(loop)
    c = np.arange(1.0, 11.0)
    prior = [np.linspace(-0.3, 0.3, 16), np.eye(16)[:2].copy(), np.ones(2)]
    for a in prior:
        a.setflags(write=False)  # as ShapePrior.arrays are
    zx, zy, _ = prior_shape(c, 5.0 - np.sin(c / 3.5), 5.0 + np.sin(c / 3.5), np.array([0.0, 5.0]),
                            np.array([11.0, 5.0]), *prior, 3.0, 3.0, 2.0, 8.0, 0.6, 2)
    prior_replace(c, 5.0 - np.sin(c / 3.5), 5.0 + np.sin(c / 3.5), zx, zy, 3.0, 2.0)
    _warm = True
