"""Principal component analysis by SVD, as in the paper (section 2.3).

Shared by the lip shape model and the character model; pure NumPy, no vision
or display code.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputArrayError


@dataclass(frozen=True)
class PCAFit:
    """Result of :func:`pca_fit`.

    Attributes
    ----------
    mean : ndarray, shape (D,)
    components : ndarray, shape (r, D)
        Unit principal directions as rows, largest variance first; each row's
        largest-magnitude entry is positive.
    std : ndarray, shape (r,)
        Standard deviation of each component's coefficient over the samples
        (``s_i / sqrt(K - 1)``).
    explained_variance_ratio : ndarray, shape (r,)
    """

    mean: np.ndarray
    components: np.ndarray
    std: np.ndarray
    explained_variance_ratio: np.ndarray

    def n_for_variance(self, target: float) -> int:
        """Fewest components whose cumulative explained variance reaches ``target`` (0 … 1]."""
        if not 0.0 < target <= 1.0:
            raise InputArrayError(f"variance target must be in (0, 1], got {target}")
        cum = np.cumsum(self.explained_variance_ratio)
        return int(min(np.searchsorted(cum, target - 1e-12) + 1, cum.size))


def pca_fit(samples: np.ndarray, rel_tol: float = 1e-10) -> PCAFit:
    """PCA of ``samples`` (K, D): mean, then the SVD of the centred data.

    The paper forms ``C = F_M F_Mᵀ`` and takes its SVD; the SVD of ``F_M``
    itself gives the same directions with better numerical accuracy.
    Components whose singular value is below ``rel_tol`` times the largest
    are dropped (they carry no variance).

    Raises
    ------
    InputArrayError
        On fewer than 2 samples, NaN/inf, or samples that are all identical.
    """
    f = np.asarray(samples, dtype=np.float64)
    if f.ndim != 2 or f.shape[0] < 2 or f.shape[1] < 1:
        raise InputArrayError(f"need at least 2 samples as a (K, D) array, got shape {f.shape}")
    if not np.isfinite(f).all():
        raise InputArrayError("samples contain NaN or infinite values")
    mean = f.mean(axis=0)
    centred = f - mean
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    if s.size == 0 or s[0] <= 0 or s[0] < 1e-12 * max(1.0, float(np.abs(f).max())):
        raise InputArrayError("all samples are identical: there is no variation to model")
    keep = s > rel_tol * s[0]
    s, vt = s[keep], vt[keep]
    # Sign: the largest-magnitude entry positive. Magnitudes are compared after rounding to 1e-9
    # so that ties (a symmetric character's mirrored vertices) go to the first index on every
    # machine, not to whichever entry the last bits of this LAPACK made larger.
    idx = np.argmax(np.round(np.abs(vt), 9), axis=1)
    signs = np.sign(vt[np.arange(vt.shape[0]), idx])
    vt = vt * signs[:, None]
    var = s**2
    return PCAFit(mean, vt, s / np.sqrt(f.shape[0] - 1), var / var.sum())
