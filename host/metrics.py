"""Contour error against a true outline, in pixels."""
from __future__ import annotations

import numpy as np

from lipcap.errors import InputArrayError


def resample_closed(polyline: np.ndarray, n: int) -> np.ndarray:
    """Resample a closed polyline to ``n`` points evenly spaced in arc length.

    Parameters
    ----------
    polyline : ndarray, shape (M, 2)
        ``(x, y)`` vertices; the last connects back to the first.
    n : int

    Returns
    -------
    ndarray, shape (n, 2), starting at ``polyline[0]``.
    """
    p = np.asarray(polyline, dtype=np.float64)
    closed = np.vstack([p, p[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], axis=1)


def point_to_polyline_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance from each point to a closed polyline.

    Parameters
    ----------
    points : ndarray, shape (P, 2)
    polyline : ndarray, shape (M, 2), closed (last vertex joins the first)

    Returns
    -------
    ndarray, shape (P,)
    """
    a = np.asarray(polyline, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    d = b - a
    dd = np.maximum((d**2).sum(1), 1e-18)
    p = np.asarray(points, dtype=np.float64)[:, None, :]
    t = np.clip(((p - a[None]) * d[None]).sum(-1) / dd[None], 0.0, 1.0)
    proj = a[None] + t[..., None] * d[None]
    return np.sqrt(((p - proj) ** 2).sum(-1)).min(axis=1)


def contour_error(extracted: np.ndarray, truth: np.ndarray, samples: int = 1000) -> float:
    """Symmetric mean distance between an extracted contour and the true outline.

    The mean of (the average distance from the extracted points to the true
    outline) and (the average distance from the true outline, sampled evenly
    at ``samples`` points, to the extracted polyline).

    Parameters
    ----------
    extracted : ndarray, shape (N, 2)
        Extracted closed contour, ``(x, y)`` pixels.
    truth : ndarray, shape (M, 2)
        True closed outline, same coordinates.

    Returns
    -------
    float, pixels.
    """
    for name, arr in (("extracted", extracted), ("truth", truth)):
        arr = np.asarray(arr)
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 3:
            raise InputArrayError(f"{name} must have shape (M >= 3, 2), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise InputArrayError(f"{name} contains NaN or infinite coordinates")
    dense_truth = resample_closed(truth, samples)
    a = point_to_polyline_distance(extracted, truth).mean()
    b = point_to_polyline_distance(dense_truth, extracted).mean()
    return float(0.5 * (a + b))


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks of one shape (1.0 when both are empty)."""
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union
