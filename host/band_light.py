"""Light mixed towards one colour by a weight that varies across the ROI (a projector band): fit and undo.

A coloured projector band over the face mixes each pixel towards the band's colour ``C`` by a
weight ``w(x, y)`` that varies smoothly (0 outside the band, its strength inside, soft edges),
on top of the scene's uniform light (per-channel gains ``g`` from the calibration's light)::

    out = (1 - w)·g⊙in + w·C

``C`` and ``g`` are the frame's (6 unknowns) and ``w`` varies over it, so the skin around the
mouth (3 equations per place, the calibration's skin colour against the measured one) fixes
them by least squares (:func:`fit_band_light`) — unlike a colour per place, which the skin alone
cannot give. The exact inverse ``(out - w·C) / (1 - w)`` (:func:`unmix`) then restores the lips'
contrast with the skin, which subtracting the skin's change cannot (a 45 % mix towards green
halves the lips' green contrast).

Where the skin is not seen (the mouth), the weight comes from the band's own shape: a band's
edges are straight, so the weight is constant along one direction (:func:`light_direction`) and
its profile across the band (:func:`across_profile`, from the skin samples at pixel spacing)
gives every pixel its weight; what the profile does not explain is filled in smoothly
(:func:`harmonic_fill`).

Coordinates: ``x`` = column, ``y`` = row, pixel centres at integers; colours B, G, R levels.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from .band_kernels import _edge_of_cube  # the one implementation (compiled)


def edge_of_cube(anchor: np.ndarray, colour: np.ndarray, margin: float = 8.0) -> np.ndarray:
    """The point where the ray from ``anchor`` through ``colour`` (both (3,), levels) leaves the
    displayable cube [0, 255]³: the light's colour when its mix is the weakest that explains the
    change.

    A channel already within ``margin`` of the face it heads for (skin clipped at 255 in red
    under bright light), or that the ray hardly moves along (under a tenth of its length), says
    nothing about where the light's colour lies and is not used; with no channel left,
    ``colour`` is returned as it is.
    """
    return _edge_of_cube(np.asarray(anchor, np.float64), np.asarray(colour, np.float64), float(margin))


def _column_medians(x: np.ndarray) -> np.ndarray:
    """Per-column (upper) median of an (n, k) array, n >= 1 (np.median's checks cost more here)."""
    return np.partition(x, len(x) // 2, axis=0)[len(x) // 2]


def band_weights(m: np.ndarray, s: np.ndarray, g: np.ndarray, C: np.ndarray, w_max: float = 0.95) -> np.ndarray:
    """Least-squares weights ``w_i`` of ``m_i = (1 - w_i)·g⊙s_i + w_i·C`` for given ``g``, ``C``.

    Parameters
    ----------
    m, s : ndarray, shape (..., 3)
        Measured and calibration skin colours.
    g, C : ndarray, shape (3,)
    w_max : float

    Returns
    -------
    ndarray, shape (...,), in [0, ``w_max``]
    """
    gs = g * s
    v = C - gs
    return np.clip(np.sum((m - gs) * v, axis=-1) / np.maximum(np.sum(v * v, axis=-1), 1e-6), 0.0, w_max)


def band_misfit(m: np.ndarray, s: np.ndarray, g: np.ndarray, C: np.ndarray, w: np.ndarray) -> float:
    """Sum over places and channels of the squared misfit of ``m ≈ (1 - w)·g⊙s + w·C`` (levels²)."""
    return float(np.sum((m - (1.0 - w)[..., None] * (g * s) - w[..., None] * C) ** 2))


def fit_band_light(m: np.ndarray, s: np.ndarray, colour: np.ndarray | None = None,
                   gains: np.ndarray | None = None, iterations: int = 4, w_max: float = 0.95
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The light's colour ``C``, the uniform gains ``g`` and a weight per place, ``m_i = (1 - w_i)·g⊙s_i + w_i·C``.

    Alternating least squares: ``w`` by projecting each place's change onto ``C - g⊙s_i``; ``g``
    as the median ratio ``m / s`` of the less lit half of the places (fitted jointly, a darker
    light everywhere and a stronger mix trade off); ``C`` per channel given ``w`` and ``g``. Skin
    alone cannot tell a strong mix towards a pale colour from a weaker one towards a deeper colour
    on the same line: ``C`` is put where that line leaves the displayable cube
    (:func:`edge_of_cube`), the weakest mix that explains the change — exact for light with a
    channel at full scale (saturated or white light), and otherwise below the true mix, so the
    inverse never stretches the lips' contrast beyond the original.

    Parameters
    ----------
    m : ndarray, shape (n, 3)
        Measured skin colour per place (cell), B, G, R levels; n >= 1.
    s : ndarray, shape (n, 3)
        The calibration's skin colour at the same places.
    colour : ndarray, shape (3,), optional
        The light's colour to start from (the previous frames'); else found from the change of
        the most changed quarter of the places.
    gains : ndarray, shape (3,), optional
        Uniform gains to start from; else the median ratio ``m / s``.
    iterations : int
    w_max : float
        Largest weight fitted.

    Returns
    -------
    g : ndarray, shape (3,)
    C : ndarray, shape (3,)
    w : ndarray, shape (n,), in [0, w_max]
    """
    m = np.asarray(m, np.float64)
    s = np.asarray(s, np.float64)
    ratio = m / np.maximum(s, 1.0)
    g = _column_medians(ratio) if gains is None else np.asarray(gains, np.float64)
    if colour is None:
        r = m - g * s
        big = np.einsum("ij,ij->i", r, r)
        top = big >= np.partition(big, (3 * len(big)) // 4)[(3 * len(big)) // 4]
        anchor = g * s.mean(axis=0)
        C = edge_of_cube(anchor, anchor + r[top].mean(axis=0))
    else:
        C = np.asarray(colour, np.float64)
    for _ in range(iterations):
        w = band_weights(m, s, g, C, w_max)
        g = _column_medians(ratio[w <= np.partition(w, len(w) // 2)[len(w) // 2]])
        ww = float(w @ w)
        if ww < 1e-4:  # hardly any light mixed in: the gains alone
            break
        C = edge_of_cube(g * s.mean(axis=0), w @ (m - (1.0 - w)[:, None] * (g * s)) / ww)
    return g, C, band_weights(m, s, g, C, w_max)


def harmonic_fill(values: np.ndarray) -> np.ndarray:
    """NaN cells filled by the smoothest surface through the measured ones (a membrane: each
    filled cell the mean of its 4 neighbours, solved exactly).

    A hole is filled from its nearest measured cells, and a field that varies linearly across
    it is filled exactly.

    Parameters
    ----------
    values : ndarray, shape (cy, cx), float, NaN where unmeasured

    Returns
    -------
    ndarray, shape (cy, cx), float32 (measured cells unchanged; all NaN stays NaN)
    """
    out = np.array(values, np.float32)
    hole = ~np.isfinite(out)
    n = int(hole.sum())
    if n == 0 or n == out.size:
        return out
    cy, cx = out.shape
    index = np.full((cy, cx), -1, np.int64)
    index[hole] = np.arange(n)
    ys, xs = np.nonzero(hole)
    A = np.zeros((n, n))
    b = np.zeros(n)
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        ny, nx = ys + dy, xs + dx
        inside = (ny >= 0) & (ny < cy) & (nx >= 0) & (nx < cx)
        rows, ny, nx = np.nonzero(inside)[0], ny[inside], nx[inside]
        A[rows, rows] += 1.0  # a cell at the grid's edge averages the neighbours it has
        j = index[ny, nx]
        unknown = j >= 0
        A[rows[unknown], j[unknown]] -= 1.0
        np.add.at(b, rows[~unknown], out[ny[~unknown], nx[~unknown]])
    # Every connected hole borders a measured cell (the grid is connected and not all hole), so A
    # is irreducibly diagonally dominant: non-singular.
    out[hole] = np.linalg.solve(A, b)
    return out


def light_direction(values: np.ndarray, min_coherence: float = 0.5) -> float | None:
    """The direction across a band of light, from a field of weights on a square grid.

    The structure tensor of the field's differences between measured neighbours: a band's
    weight changes across it and not along it, so its gradients share one direction.

    Parameters
    ----------
    values : ndarray, shape (cy, cx), float, NaN where unmeasured
    min_coherence : float
        How much the gradients must agree (0 … 1) for a direction to be returned.

    Returns
    -------
    float or None
        Angle of the direction across the band from the x axis, radians (in (-pi/2, pi/2]);
        None without a clear direction (uniform light, too few measured neighbours, a spot).
    """
    v = np.asarray(values, np.float64)
    gx = np.diff(v, axis=1)
    gy = np.diff(v, axis=0)
    gx = 0.5 * (gx[1:] + gx[:-1])  # both on the cell corners; NaN where a cell is unmeasured
    gy = 0.5 * (gy[:, 1:] + gy[:, :-1])
    ok = np.isfinite(gx) & np.isfinite(gy)
    gx, gy = gx[ok], gy[ok]
    jxx, jxy, jyy = float(gx @ gx), float(gx @ gy), float(gy @ gy)
    tr = jxx + jyy
    if tr < 1e-6 or math.hypot(jxx - jyy, 2 * jxy) < min_coherence * tr:
        return None
    return 0.5 * math.atan2(2 * jxy, jxx - jyy)


#: Directions across a band tried by :func:`scan_direction`, degrees from the x axis (a band ±30°
#: from vertical).
SCAN_ANGLES_DEG = tuple(np.arange(-30.0, 30.1, 2.5))


def scan_direction(x: np.ndarray, y: np.ndarray, w: np.ndarray, bin_px: float,
                   angles_deg: tuple = SCAN_ANGLES_DEG) -> float | None:
    """The direction across a band from scattered samples, when the cells cannot tell it (only the
    ROI's border strips measured, as before the first lips are found): the angle whose profile
    (:func:`across_profile` bins) leaves the least scatter of the weights about it.

    Parameters
    ----------
    x, y, w : ndarray, shape (n,)
        Sample positions (pixels) and weights.
    bin_px : float
    angles_deg : sequence of float
        Candidate directions across the band, degrees from the x axis.

    Returns
    -------
    float or None
        Radians; None when the samples hold no light (no weight above 0.05 in 10 samples).
    """
    if int((w > 0.05).sum()) < 10:
        return None
    best, best_ss = None, math.inf
    for deg in angles_deg:
        a = math.radians(float(deg))
        u = x * math.cos(a) + y * math.sin(a)
        b = ((u - u.min()) / bin_px).astype(np.int64)
        count = np.bincount(b)
        total = np.bincount(b, weights=w)
        ss = float(w @ w - np.sum(total[count > 0] ** 2 / count[count > 0]))  # within-bin scatter
        if ss < best_ss:
            best, best_ss = a, ss
    return best


def across_profile(u: np.ndarray, w: np.ndarray, bin_px: float, min_count: int = 3
                   ) -> tuple[np.ndarray, np.ndarray] | None:
    """The weight's profile across the band: means of ``w`` in bins of ``bin_px`` along ``u``.

    Parameters
    ----------
    u : ndarray, shape (n,)
        Each sample's position across the band, pixels.
    w : ndarray, shape (n,)
        Its weight.
    bin_px : float
    min_count : int
        Bins with fewer samples are left out.

    Returns
    -------
    (centres, values) : ndarrays, shape (k,), centres increasing (the mean ``u`` of each bin's
    samples), or None with fewer than two bins.
    """
    if u.size == 0:
        return None
    lo = float(u.min())
    b = ((u - lo) / bin_px).astype(np.int64)
    count = np.bincount(b)
    keep = count >= min_count
    if keep.sum() < 2:
        return None
    centres = np.bincount(b, weights=u)[keep] / count[keep]
    values = np.bincount(b, weights=w)[keep] / count[keep]
    return centres, values


def unmix(crop: np.ndarray, w: np.ndarray, colour: np.ndarray, floor: float = 0.002) -> np.ndarray:
    """``(crop - w·colour) / (1 - w)``: the inverse of mixing each pixel towards ``colour`` by ``w``.

    Parameters
    ----------
    crop : ndarray, shape (h, w, 3), uint8 BGR
    w : ndarray, shape (h, w), float32, in [0, 1)
    colour : ndarray, shape (3,), B, G, R
    floor : float
        Rows and columns whose weights all stay below it are copied unchanged.

    Returns
    -------
    ndarray, shape (h, w, 3), uint8 (rounded, clipped); ``crop`` itself where no weight reaches
    ``floor``.
    """
    lit = w > floor
    rows, cols = np.nonzero(lit.any(axis=1))[0], np.nonzero(lit.any(axis=0))[0]
    if rows.size == 0:
        return crop
    y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    wp = w[y0:y1, x0:x1]
    part = crop[y0:y1, x0:x1].astype(np.float32)
    part -= wp[..., None] * np.asarray(colour, np.float32)
    part *= (1.0 / (1.0 - wp))[..., None]
    out = crop.copy()
    out[y0:y1, x0:x1] = np.clip(part + 0.5, 0.0, 255.0).astype(np.uint8)
    return out


def upsample_cells(values: np.ndarray, shape: tuple[int, int], cell: int) -> np.ndarray:
    """A per-cell field ``(cy, cx)`` interpolated bilinearly between cell centres onto an
    ``(h, w)`` crop (float32; edges replicated)."""
    h, wd = shape
    cy, cx = values.shape
    return cv2.resize(np.ascontiguousarray(values, np.float32), (cx * cell, cy * cell),
                      interpolation=cv2.INTER_LINEAR)[:h, :wd]
