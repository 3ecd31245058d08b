"""Fit the lip shape model from contours (paper section 2.3)."""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from lipcap import __version__
from lipcap.errors import InputArrayError
from lipcap.host.calib import LipCalibration
from lipcap.host.shape_model import LipShapeModel, normalise
from lipcap.pca import pca_fit
from lipcap.typedconfig import to_dict

DEFAULT_VARIANCE = 0.95


def roi_centre(calib: LipCalibration) -> np.ndarray:
    """The normalisation origin: the centre of the calibration's ROI, in frame pixels."""
    r = calib.roi
    return np.array([r.x + (r.w - 1) / 2.0, r.y + (r.h - 1) / 2.0])


def fit_shape_model(
    contours: Sequence[np.ndarray] | np.ndarray,
    calib: LipCalibration,
    n_components: int | None = None,
    variance: float = DEFAULT_VARIANCE,
    source: str = "",
    normalisation: str = "corners",
) -> LipShapeModel:
    """PCA of K normalised contours (K, N, 2).

    Parameters
    ----------
    contours : (K, N, 2) array or sequence of (N, 2) arrays
        Input-frame pixel contours from the extraction chain.
    calib : LipCalibration
        The calibration the contours came from (stored in the model so later
        steps can extract with it; its ROI centre is the ``"roi-centre"`` origin).
    n_components : int, optional
        Components kept; by default the fewest reaching ``variance``.
    variance : float
        Cumulative explained-variance target when ``n_components`` is None.
    normalisation : str
        ``"corners"`` or ``"roi-centre"`` (see :mod:`lipcap.host.shape_model`).

    Raises
    ------
    InputArrayError
        On fewer frames than components + 1, mismatched shapes, NaN, all-identical
        contours, or more components than the data holds.
    """
    c = np.asarray(contours, dtype=np.float64)
    if c.ndim != 3 or c.shape[2] != 2:
        raise InputArrayError(f"contours must have shape (K, N, 2), got {c.shape}")
    k = c.shape[0]
    if n_components is not None:
        if n_components < 1:
            raise InputArrayError(f"components must be >= 1, got {n_components}")
        if k < n_components + 1:
            raise InputArrayError(f"{k} frames cannot give {n_components} components: "
                                  f"need at least {n_components + 1} frames with lips found")
    if not np.isfinite(c).all():
        raise InputArrayError("contours contain NaN or infinite coordinates")
    if k < 2:
        raise InputArrayError(f"lips were found in {k} frame{'s' if k != 1 else ''}: a shape model needs "
                              "at least 2 (are these the speaker's frames, and the right calibration?)")
    if normalisation == "corners":
        n_pts = c.shape[1]
        origin = (0.5 * (c[:, 0] + c[:, n_pts // 2])).mean(axis=0)
    else:
        origin = roi_centre(calib)
    fit = pca_fit(normalise(c, normalisation, origin))
    n = n_components if n_components is not None else fit.n_for_variance(variance)
    if n > fit.components.shape[0]:
        raise InputArrayError(f"the contours vary along only {fit.components.shape[0]} directions; "
                              f"cannot keep {n} components")
    meta: dict[str, Any] = {"n_frames": int(k), "calibration": to_dict(calib), "source": source,
                            "lipcap_version": __version__}
    return LipShapeModel(fit.mean, fit.components[:n], fit.std[:n], fit.explained_variance_ratio,
                         origin, normalisation, meta)
