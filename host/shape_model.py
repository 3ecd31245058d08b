"""Principal-component lip shape model (paper section 2.3).

A contour ``(N, 2)`` becomes the vector ``f`` of ``2N`` numbers
``[x0, y0, x1, y1, …]`` after **normalisation**, one of

- ``"corners"`` (default): the midpoint of the two mouth corners (points 0
  and N/2) is subtracted from each contour. A whole-mouth shift, which is
  the rig slipping on the head rather than a mouth shape, then does not move
  the coefficients; the model does not depend on where the ROI sits either.
- ``"roi-centre"``: the calibration's ROI centre is subtracted (a fixed
  origin, so a whole-mouth shift is part of the shape).

Units stay pixels (the rig fixes the camera distance). The normalisation is
stored with the model; reconstruction adds back :attr:`origin` (the ROI
centre, or the mean corner midpoint of the fit frames).

With ``μ`` the mean vector and ``U_n`` the first ``n`` principal directions
(rows of :attr:`LipShapeModel.components`), the coefficients are

    α = U_nᵀ (f − μ) / σ

in **units of each component's standard deviation** ``σ`` over the frames
the model was fitted on: ±1 is the mean ± one standard deviation of the
paper's figure 3. Reconstruction is ``f = μ + U_n (σ α)``.

Sign convention: each component's largest-magnitude entry is positive, so
refits of similar data give comparable coefficients.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lipcap import __version__
from lipcap.canonical import digest, quantise
from lipcap.errors import FileFormatError, InputArrayError
from lipcap.versioned_json import read_versioned_npz, write_versioned_npz

NORMALISATIONS = ("corners", "roi-centre")
FORMAT = "lipcap.lip-shape-model"
VERSION = 1
IDENTITY_KIND = "lipcap.lip-shape-model/2"  # /2: canonical form (identity 1 hashed float bits)


def normalise(contours: np.ndarray, normalisation: str, origin: np.ndarray) -> np.ndarray:
    """Contours (K, N, 2) → vectors (K, 2N) ``[x0, y0, x1, y1, …]`` after normalisation."""
    if normalisation == "corners":
        n = contours.shape[1]
        centre = 0.5 * (contours[:, 0] + contours[:, n // 2])
        return (contours - centre[:, None, :]).reshape(contours.shape[0], -1)
    return (contours - origin).reshape(contours.shape[0], -1)


@dataclass(frozen=True)
class LipShapeModel:
    """A fitted lip shape model.

    Attributes
    ----------
    mean : ndarray, shape (2N,)
        Mean normalised contour vector μ.
    components : ndarray, shape (n, 2N)
        Unit principal directions (rows), sign convention applied.
    std : ndarray, shape (n,)
        Standard deviation of each component's coefficient over the fit frames (pixels).
    explained_variance_ratio : ndarray, shape (r,)
        Fraction of the total variance of every component of the fit (r >= n).
    origin : ndarray, shape (2,)
        Added back on reconstruction; for ``"roi-centre"`` also what is subtracted.
    normalisation : str
        ``"corners"`` or ``"roi-centre"`` (see module docstring).
    meta : dict
        Provenance: ``n_frames``, ``calibration`` (the threshold calibration as a dict),
        ``source``, ``lipcap_version``.
    """

    mean: np.ndarray
    components: np.ndarray
    std: np.ndarray
    explained_variance_ratio: np.ndarray
    origin: np.ndarray
    normalisation: str = "corners"
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if self.normalisation not in NORMALISATIONS:
            raise InputArrayError(f"normalisation must be one of {NORMALISATIONS}, got {self.normalisation!r}")

    @property
    def n_points(self) -> int:
        return self.mean.size // 2

    @property
    def n_components(self) -> int:
        return self.components.shape[0]

    def _vector(self, contour: np.ndarray) -> np.ndarray:
        c = np.asarray(contour, dtype=np.float64)
        if c.shape != (self.n_points, 2):
            raise InputArrayError(f"contour must have shape ({self.n_points}, 2) for this model, got {c.shape}")
        if not np.isfinite(c).all():
            raise InputArrayError("contour contains NaN or infinite coordinates")
        return normalise(c[None], self.normalisation, self.origin)[0]

    def project(self, contour: np.ndarray) -> np.ndarray:
        """Coefficients α (n,) of one contour, in standard deviations.

        Parameters
        ----------
        contour : ndarray, shape (N, 2)
            Input-frame pixel coordinates (as :mod:`lipcap.host.contour` gives).
        """
        return self.components @ (self._vector(contour) - self.mean) / self.std

    def project_many(self, contours: np.ndarray) -> np.ndarray:
        """Coefficients (K, n) of contours (K, N, 2)."""
        c = np.asarray(contours, dtype=np.float64)
        if c.ndim != 3 or c.shape[1:] != (self.n_points, 2):
            raise InputArrayError(f"contours must have shape (K, {self.n_points}, 2), got {c.shape}")
        if not np.isfinite(c).all():
            raise InputArrayError("contours contain NaN or infinite coordinates")
        return (normalise(c, self.normalisation, self.origin) - self.mean) @ self.components.T / self.std

    def residual_px(self, contour: np.ndarray) -> float:
        """RMS distance (px) between a contour and its reconstruction from the model's
        components: large when the model cannot explain the shape (an outlier)."""
        d = self._vector(contour) - self.mean
        r = d - (self.components @ d) @ self.components
        return float(np.sqrt((r.reshape(-1, 2) ** 2).sum(axis=1).mean()))

    def reconstruct(self, alpha: np.ndarray) -> np.ndarray:
        """Contour (N, 2) in input-frame pixels from coefficients α (n,) in standard deviations."""
        a = np.asarray(alpha, dtype=np.float64)
        if a.shape != (self.n_components,) or not np.isfinite(a).all():
            raise InputArrayError(f"alpha must be {self.n_components} finite numbers, got {a!r}")
        f = self.mean + (a * self.std) @ self.components
        return f.reshape(-1, 2) + self.origin

    def identity(self) -> str:
        """A short hash of the model (what a mapping file refers to), the same on every machine.

        Canonical form: mean, origin and deviations rounded to 2^-20 (~1e-6) px, the unit
        components to 2^-30 (~1e-9), and the normalisation. A refit of the same frames with
        another numpy, BLAS or LAPACK driver changes only bits far below those grids (see
        :mod:`lipcap.canonical`).
        """
        px, unit = 2.0**-20, 2.0**-30  # binary grids: see lipcap.canonical
        return digest(IDENTITY_KIND, {"mean": quantise(self.mean, px), "origin": quantise(self.origin, px),
                                      "std": quantise(self.std, px), "components": quantise(self.components, unit),
                                      "normalisation": self.normalisation})

    def save(self, path: str | os.PathLike) -> None:
        """Write the model as ``.npz``: arrays plus a JSON header with format and version."""
        header = {"format": FORMAT, "version": VERSION, "n_points": self.n_points,
                  "n_components": self.n_components, "units": "standard deviations of the fit data",
                  "normalisation": {"kind": self.normalisation, "origin": self.origin.tolist(), "scale": 1.0},
                  "lipcap_version": __version__, **self.meta}
        write_versioned_npz(path, header, {
            "mean": self.mean, "components": self.components, "std": self.std,
            "explained_variance_ratio": self.explained_variance_ratio, "origin": self.origin})

    @classmethod
    def load(cls, path: str | os.PathLike) -> "LipShapeModel":
        """Read a model file, checking format, version and array shapes.

        Raises
        ------
        FileFormatError
            If the file is missing, damaged, of another format or version, or inconsistent.
        """
        header, arrays = read_versioned_npz(
            path, FORMAT, VERSION, ("mean", "components", "std", "explained_variance_ratio", "origin"),
            "lip model", fix="re-run 'lipcap calibrate shape'")
        mean, comp, std = arrays["mean"], arrays["components"], arrays["std"]
        n, n2 = int(header.get("n_components", -1)), 2 * int(header.get("n_points", -1))
        if mean.shape != (n2,) or comp.shape != (n, n2) or std.shape != (n,) or arrays["origin"].shape != (2,):
            raise FileFormatError(f"{path}: array shapes do not match the header (damaged file)")
        if not all(np.isfinite(a).all() for a in arrays.values()) or (std <= 0).any():
            raise FileFormatError(f"{path}: non-finite values or non-positive deviations (damaged file)")
        kind = header.get("normalisation", {}).get("kind")
        if kind not in NORMALISATIONS:
            raise FileFormatError(f"{path}: unknown normalisation {kind!r}")
        meta = {k: header[k] for k in ("n_frames", "calibration", "source") if k in header}
        meta["lipcap_version"] = header.get("lipcap_version")
        return cls(mean, comp, std, arrays["explained_variance_ratio"], arrays["origin"], kind, meta)
