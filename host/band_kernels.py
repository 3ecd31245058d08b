"""Compiled loops of the band model (:mod:`lipcap.host.band_light`; numba, cached on disk).

Each kernel does what the NumPy function of the same purpose in :mod:`lipcap.host.band_light`
does, on the small arrays of one frame, in one call instead of dozens (the band model's
per-frame cost was the calls: 1.5 ms with NumPy alone). Tests compare each with its NumPy
counterpart. Callers check the arguments; these trust them.

Coordinates: ``x`` = column, ``y`` = row, pixel centres at integers; colours B, G, R levels.
"""
from __future__ import annotations

import math

import numpy as np

from .kernels import compiled

_jit = compiled


@_jit
def _edge_of_cube(anchor, colour, margin):
    v = colour - anchor
    norm = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if norm < 1e-9:
        return colour.copy()
    t = math.inf
    for k in range(3):
        if v[k] > 0.1 * norm and anchor[k] < 255.0 - margin:
            t = min(t, (255.0 - anchor[k]) / v[k])
        elif v[k] < -0.1 * norm and anchor[k] > margin:
            t = min(t, -anchor[k] / v[k])
    if not math.isfinite(t):
        return colour.copy()
    return anchor + t * v


@_jit
def _weights(m, s, g, C, w_max, w):
    n = m.shape[0]
    for i in range(n):
        num = 0.0
        den = 0.0
        for k in range(3):
            gs = g[k] * s[i, k]
            v = C[k] - gs
            num += (m[i, k] - gs) * v
            den += v * v
        x = num / max(den, 1e-6)
        w[i] = min(max(x, 0.0), w_max)


@_jit
def _upper_median(x):
    y = np.sort(x)
    return y[len(y) // 2]


@_jit
def fit_band(m, s, colour, gains, use_start, iterations, w_max):
    """:func:`lipcap.host.band_light.fit_band_light` compiled.

    Parameters
    ----------
    m, s : ndarray, shape (n, 3), float64, n >= 1
    colour, gains : ndarray, shape (3,), float64
        Where to start (used when ``use_start``).
    use_start : bool
    iterations : int
    w_max : float

    Returns
    -------
    g (3,), C (3,), w (n,)
    """
    n = m.shape[0]
    ratio = np.empty((n, 3))
    for i in range(n):
        for k in range(3):
            ratio[i, k] = m[i, k] / max(s[i, k], 1.0)
    g = np.empty(3)
    mean_s = np.zeros(3)
    for k in range(3):
        for i in range(n):
            mean_s[k] += s[i, k]
        mean_s[k] /= n
    if use_start:
        g[:] = gains
        C = colour.copy()
    else:
        for k in range(3):
            g[k] = _upper_median(ratio[:, k])
        big = np.empty(n)
        for i in range(n):
            acc = 0.0
            for k in range(3):
                r = m[i, k] - g[k] * s[i, k]
                acc += r * r
            big[i] = acc
        cut = np.sort(big)[(3 * n) // 4]
        d = np.zeros(3)
        c = 0
        for i in range(n):
            if big[i] >= cut:
                c += 1
                for k in range(3):
                    d[k] += m[i, k] - g[k] * s[i, k]
        anchor = g * mean_s
        C = _edge_of_cube(anchor, anchor + d / max(c, 1), 8.0)
    w = np.empty(n)
    for _ in range(iterations):
        _weights(m, s, g, C, w_max, w)
        half = np.sort(w)[n // 2]
        sel = 0
        for i in range(n):
            if w[i] <= half:
                sel += 1
        low = np.empty((sel, 3))
        j = 0
        for i in range(n):
            if w[i] <= half:
                low[j] = ratio[i]
                j += 1
        for k in range(3):
            g[k] = _upper_median(low[:, k])
        ww = 0.0
        for i in range(n):
            ww += w[i] * w[i]
        if ww < 1e-4:
            break
        num = np.zeros(3)
        for i in range(n):
            for k in range(3):
                num[k] += w[i] * (m[i, k] - (1.0 - w[i]) * g[k] * s[i, k])
        C = _edge_of_cube(g * mean_s, num / ww, 8.0)
    _weights(m, s, g, C, w_max, w)
    return g, C, w


@_jit
def misfit(m, s, g, C, w):
    """:func:`lipcap.host.band_light.band_misfit` compiled."""
    total = 0.0
    for i in range(m.shape[0]):
        for k in range(3):
            r = m[i, k] - (1.0 - w[i]) * g[k] * s[i, k] - w[i] * C[k]
            total += r * r
    return total


@_jit
def sample_weights(sub, skin, g, C, w_min, w_max):
    """:func:`lipcap.host.band_light.band_weights` of every skin sample, clipped to
    [``w_min``, ``w_max``] (a negative ``w_min`` keeps the noise about 0 unbiased for averaging):
    ``sub`` (sh, sw, 3) uint8, ``skin`` (sh, sw, 3) float32 → (sh, sw) float32."""
    sh, sw = sub.shape[:2]
    out = np.empty((sh, sw), np.float32)
    for y in range(sh):
        for x in range(sw):
            num = 0.0
            den = 0.0
            for k in range(3):
                gs = g[k] * skin[y, x, k]
                v = C[k] - gs
                num += (sub[y, x, k] - gs) * v
                den += v * v
            out[y, x] = min(max(num / max(den, 1e-6), w_min), w_max)
    return out


@_jit
def membrane_fill(values, tol=1e-5, max_sweeps=2000):
    """:func:`lipcap.host.band_light.harmonic_fill` by over-relaxed Gauss-Seidel sweeps (to
    ``tol``): (cy, cx) float32 with NaN holes → filled copy (all NaN stays NaN)."""
    out = values.copy()
    cy, cx = out.shape
    hole = np.zeros((cy, cx), np.bool_)
    n = 0
    total = 0.0
    for y in range(cy):
        for x in range(cx):
            if not math.isfinite(out[y, x]):
                hole[y, x] = True
                n += 1
            else:
                total += out[y, x]
    if n == 0 or n == cy * cx:
        return out
    start = total / (cy * cx - n)
    for y in range(cy):
        for x in range(cx):
            if hole[y, x]:
                out[y, x] = start
    omega = 1.8
    for _ in range(max_sweeps):
        change = 0.0
        for y in range(cy):
            for x in range(cx):
                if not hole[y, x]:
                    continue
                acc = 0.0
                c = 0
                if y > 0:
                    acc += out[y - 1, x]
                    c += 1
                if y < cy - 1:
                    acc += out[y + 1, x]
                    c += 1
                if x > 0:
                    acc += out[y, x - 1]
                    c += 1
                if x < cx - 1:
                    acc += out[y, x + 1]
                    c += 1
                new = out[y, x] + omega * (acc / c - out[y, x])
                change = max(change, abs(new - out[y, x]))
                out[y, x] = new
        if change < tol:
            break
    return out


@_jit
def _unmix_one(crop, out, y, x, w, c0, c1, c2, w_max, floor):
    """One pixel of the inverse mix, in float32 (rounded to nearest, clipped)."""
    zero, top = np.float32(0.0), np.float32(255.0)
    w = min(max(w, zero), w_max)
    if not w > floor:  # also a NaN weight: the pixel stays as it came
        return
    inv = np.float32(1.0) / (np.float32(1.0) - w)
    half = np.float32(0.5)
    q0 = (np.float32(crop[y, x, 0]) - w * c0) * inv + half
    q1 = (np.float32(crop[y, x, 1]) - w * c1) * inv + half
    q2 = (np.float32(crop[y, x, 2]) - w * c2) * inv + half
    out[y, x, 0] = np.uint8(min(max(q0, zero), top))
    out[y, x, 1] = np.uint8(min(max(q1, zero), top))
    out[y, x, 2] = np.uint8(min(max(q2, zero), top))


@_jit
def unmix_band(crop, rest_px, centres, values, ca, sa, colour, w_max, floor):
    """:func:`lipcap.host.band_light.unmix` of a band: each pixel's weight is the profile
    ``values`` at ``centres`` (increasing) interpolated linearly (ends held, as np.interp) at its
    ``u = x·ca + y·sa``, plus ``rest_px`` (h, w) float32, clipped to [0, ``w_max``].

    The profile is first tabulated every 1/8 px of u and each pixel takes the nearest entry (its
    weight then differs from the exact interpolation by at most 1/16 px times the profile's
    slope: under 0.002 for a band's 25 px soft edge).

    Returns
    -------
    out : (h, w, 3) uint8, a new array
    """
    h, wd = rest_px.shape
    k = centres.shape[0]
    out = crop.copy()
    c0, c1, c2 = np.float32(colour[0]), np.float32(colour[1]), np.float32(colour[2])
    wm, fl = np.float32(w_max), np.float32(floor)
    # u over the crop: its corners bound it.
    u_min = min(0.0, (wd - 1) * ca) + min(0.0, (h - 1) * sa)
    u_max = max(0.0, (wd - 1) * ca) + max(0.0, (h - 1) * sa)
    per_px = 8.0
    n = int((u_max - u_min) * per_px) + 2
    table = np.empty(n, np.float32)
    j = 0
    for i in range(n):
        u = u_min + i / per_px
        if u <= centres[0]:
            table[i] = values[0]
        elif u >= centres[k - 1]:
            table[i] = values[k - 1]
        else:
            while centres[j + 1] < u:
                j += 1
            f = (u - centres[j]) / (centres[j + 1] - centres[j])
            table[i] = values[j] + f * (values[j + 1] - values[j])
    # The span of the table where the profile alone passes ``floor``: a row whose rest is nowhere
    # positive changes only there (u grows along a row when ca > 0).
    first = n
    last = -1
    for i in range(n):
        if table[i] > fl:
            first = min(first, i)
            last = i
    for y in range(h):
        x0 = 0
        x1 = wd
        positive = False
        for x in range(wd):
            if rest_px[y, x] > 0.0:
                positive = True
                break
        if not positive and ca > 1e-6:
            if last < 0:
                continue
            x0 = max(0, math.floor(((first - 1) / per_px + u_min - y * sa) / ca))
            x1 = min(wd, math.ceil(((last + 1) / per_px + u_min - y * sa) / ca) + 1)
        for x in range(x0, x1):
            q = int((x * ca + y * sa - u_min) * per_px + 0.5)
            _unmix_one(crop, out, y, x, table[q] + rest_px[y, x], c0, c1, c2, wm, fl)
    return out


@_jit
def unmix_pixels(crop, w_px, colour, w_max, floor):
    """:func:`lipcap.host.band_light.unmix` compiled, with the weights clipped to [0, ``w_max``]
    first: ``crop`` (h, w, 3) uint8, ``w_px`` (h, w) float32 → new (h, w, 3) uint8."""
    h, wd = w_px.shape
    out = crop.copy()
    c0, c1, c2 = np.float32(colour[0]), np.float32(colour[1]), np.float32(colour[2])
    wm, fl = np.float32(w_max), np.float32(floor)
    for y in range(h):
        for x in range(wd):
            _unmix_one(crop, out, y, x, w_px[y, x], c0, c1, c2, wm, fl)
    return out
