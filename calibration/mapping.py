"""Fit E_map from key frames (paper section 3.2, eqs. 8-10)."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from lipcap.errors import InputArrayError
from lipcap.host.mapping import Mapping

PAPER_X = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
CONDITION_LIMIT = 1e8


def correspondence_matrix(frame_keys: Sequence[str], key_names: Sequence[str]) -> np.ndarray:
    """S (K × K'): 1 where lip frame k shows key shape k'.

    Columns are divided by their number of frames, so a key shape with several
    frames contributes the mean of their coefficients; with one frame per key
    this is exactly the paper's 0/1 matrix.

    Raises
    ------
    InputArrayError
        If a frame names an unknown key shape, or a key shape has no frame.
    """
    unknown = sorted(set(frame_keys) - set(key_names))
    if unknown:
        raise InputArrayError(f"unknown key shape(s) {', '.join(unknown)}; the character has "
                              f"{', '.join(key_names)}")
    s = np.zeros((len(frame_keys), len(key_names)))
    for k, name in enumerate(frame_keys):
        s[k, list(key_names).index(name)] = 1.0
    counts = s.sum(axis=0)
    missing = [key_names[j] for j in np.flatnonzero(counts == 0)]
    if missing:
        raise InputArrayError(f"key shape(s) with no frame: {', '.join(missing)}")
    return s / counts


def data_signed_x(a_lip_keys: np.ndarray, a_cg: np.ndarray, pattern: np.ndarray) -> np.ndarray:
    """X with the pattern's non-zero entries signed so each character component
    correlates positively (over the key shapes) with the lip component it takes."""
    x = np.abs(pattern).astype(np.float64)
    b = x @ a_lip_keys  # (n_cg, K')
    for i in range(x.shape[0]):
        corr = float(np.dot(a_cg[i] - a_cg[i].mean(), b[i] - b[i].mean()))
        if corr < 0:
            x[i] = -x[i]
    return x


def fit_mapping(
    a_lip: np.ndarray,
    s: np.ndarray,
    a_cg: np.ndarray,
    x: np.ndarray | None = None,
    meta: dict | None = None,
) -> Mapping:
    """E_map = A_cg Aᵀ (A Aᵀ)⁻¹ with A = X A_lip S (paper eqs. 8-9).

    Parameters
    ----------
    a_lip : ndarray, shape (n, K)
        Lip coefficients of the K key frames (SD units).
    s : ndarray, shape (K, K')
        Correspondence matrix (:func:`correspondence_matrix`).
    a_cg : ndarray, shape (n_cg, K')
        The character's key-shape coefficients (SD units), first n_cg components.
    x : ndarray, shape (n_cg, n), optional
        Exchange matrix; by default the paper's pattern (character component i ↔
        lip component i) with signs chosen from the data (:func:`data_signed_x`).

    Where ``A Aᵀ`` is singular or its condition number exceeds 1e8, a ridge
    term ``λ I`` (λ = 1e-3 · trace / n_cg) is added; the result says so in
    ``meta["regularised"]`` and ``meta["ridge_lambda"]``.

    Raises
    ------
    InputArrayError
        On mismatched shapes, NaN, or key frames that carry no variation at all.
    """
    a_lip, s, a_cg = (np.asarray(v, dtype=np.float64) for v in (a_lip, s, a_cg))
    n, k = a_lip.shape
    n_cg, kp = a_cg.shape
    if s.shape != (k, kp):
        raise InputArrayError(f"S must be {k} x {kp} (frames x key shapes), got {s.shape}")
    for name, v in (("lip coefficients", a_lip), ("S", s), ("character coefficients", a_cg)):
        if not np.isfinite(v).all():
            raise InputArrayError(f"{name} contain NaN or infinite values")
    a_lip_keys = a_lip @ s  # (n, K'): the lip coefficients of each key shape
    if x is None:
        pattern = np.zeros((n_cg, n))
        pattern[np.arange(min(n_cg, n)), np.arange(min(n_cg, n))] = 1.0
        x = data_signed_x(a_lip_keys, a_cg, pattern)
    x = np.asarray(x, dtype=np.float64)
    if x.shape != (n_cg, n):
        raise InputArrayError(f"X must be {n_cg} x {n} (character x lip components), got {x.shape}")
    a = x @ a_lip_keys
    m = a @ a.T
    trace = float(np.trace(m))
    if trace <= 1e-12:
        raise InputArrayError("the key frames do not differ in the components X selects: "
                              "choose key frames that show different mouth shapes")
    cond = float(np.linalg.cond(m))
    regularised = not np.isfinite(cond) or cond > CONDITION_LIMIT
    lam = 1e-3 * trace / n_cg if regularised else 0.0
    e_map = a_cg @ a.T @ np.linalg.inv(m + lam * np.eye(n_cg))
    residual = np.linalg.norm(e_map @ a - a_cg, axis=0)
    info = {"regularised": bool(regularised), "ridge_lambda": lam,
            "condition": cond if np.isfinite(cond) else None,
            "residual": residual.tolist(), **(meta or {})}
    return Mapping(e_map, x, info)


def key_frame_coefficients(extractor, model, keyed_images, key_names):
    """Lip coefficients A_lip (n, K) and S (K, K') of key frames given as
    ``(key name, label, BGR image)``; the label names a frame with no lips in the error.

    Raises
    ------
    DatasetError
        If a key frame shows no lips (with the calibration the model records).
    InputArrayError
        On unknown key names or a key shape without a frame.
    """
    from lipcap.errors import DatasetError

    keys, coeffs = [], []
    for key, label, image in keyed_images:
        res = extractor(image)
        if not res.found:
            raise DatasetError(f"key frame {label} ({key}): no lips found with the model's calibration")
        keys.append(key)
        coeffs.append(model.project(res.contour))
    return np.stack(coeffs, axis=1), correspondence_matrix(keys, key_names)
