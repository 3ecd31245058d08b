"""Cross-subject mapping (paper section 3.2): lip coefficients α → character coefficients α_cg.

The mapping file (JSON, format ``lipcap.mapping`` version 1) holds ``E_map``
(n_cg × n_cg), the exchange matrix ``X`` (n_cg × n, entries 0 or ±1), and
the identities of the lip model and character it was made for.

At run time ``α_cg = E_map X α``. The paper writes eq. (11) as
``E_map I_X α``, with ``I_X`` = X with its non-zero entries set to 1. But
E_map is fitted as ``A_cg ≈ E_map X A_lip S`` (eq. 8), so applying it to
``I_X α`` negates every component X flips: the paper's own key frames would
land on ``-A_cg`` for the components with X = -1. lipcap applies what was
fitted (``X α``); :meth:`Mapping.apply_paper_eq11` keeps the literal form
for comparison, and a test shows the difference.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lipcap import __version__
from lipcap.errors import FileFormatError, InputArrayError
from lipcap.versioned_json import atomic_write, read_versioned

FORMAT = "lipcap.mapping"
VERSION = 1


MAX_E_MAP = 100.0  # SD of the character per SD of the lips; fitted mappings are of order 1

@dataclass(frozen=True)
class Mapping:
    """A fitted cross-subject mapping.

    Attributes
    ----------
    e_map : ndarray, shape (n_cg, n_cg)
    x : ndarray, shape (n_cg, n)
    meta : dict
        ``lip_model``, ``character`` (identities), ``key_names``, ``residual``
        (per key shape, SD units), ``regularised``, ``ridge_lambda``, ``condition``.
    """

    e_map: np.ndarray
    x: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        n_cg = self.e_map.shape[0]
        if self.e_map.shape != (n_cg, n_cg) or self.x.ndim != 2 or self.x.shape[0] != n_cg:
            raise InputArrayError(f"E_map {self.e_map.shape} and X {self.x.shape} do not fit together")
        if not (np.isfinite(self.e_map).all() and np.isin(self.x, (-1.0, 0.0, 1.0)).all()):
            raise InputArrayError("E_map must be finite and X may hold only 0, 1 and -1")

    @property
    def n_lip(self) -> int:
        return self.x.shape[1]

    def apply(self, alpha: np.ndarray) -> np.ndarray:
        """α_cg (n_cg,) from lip coefficients α (n,), both in standard deviations."""
        a = np.asarray(alpha, dtype=np.float64)
        if a.shape != (self.n_lip,) or not np.isfinite(a).all():
            raise InputArrayError(f"alpha must be {self.n_lip} finite numbers, got {a!r}")
        return self.e_map @ (self.x @ a)

    def apply_paper_eq11(self, alpha: np.ndarray) -> np.ndarray:
        """The paper's eq. (11) taken literally: ``E_map I_X α`` (see module docstring)."""
        return self.e_map @ (np.abs(self.x) @ np.asarray(alpha, dtype=np.float64))

    def save(self, path: str | os.PathLike) -> None:
        import json

        data = {"format": FORMAT, "version": VERSION, "e_map": self.e_map.tolist(),
                "x": self.x.tolist(), "lipcap_version": __version__, **self.meta}
        atomic_write(path, json.dumps(data, indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Mapping":
        """Read a mapping file.

        Raises
        ------
        FileFormatError
            If missing, damaged, of another format or version, or with inconsistent matrices.
        """
        data = read_versioned(path, FORMAT, VERSION, "mapping file", fix="re-run 'lipcap calibrate mapping'")
        try:
            e_map = np.asarray(data.pop("e_map"), dtype=np.float64)
            x = np.asarray(data.pop("x"), dtype=np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"{path}: invalid mapping ({exc})") from None
        # Both map standard deviations onto standard deviations: a fitted E_map holds entries of
        # order 1, X only -1, 0, 1. Anything else would send the puppet far beyond its key shapes.
        if e_map.ndim != 2 or not np.isfinite(e_map).all() or np.abs(e_map).max(initial=0) > MAX_E_MAP:
            raise FileFormatError(f"{path}: e_map must be a matrix of finite numbers within ±{MAX_E_MAP:g} "
                                  f"(damaged file); re-run 'lipcap calibrate mapping'")
        if x.ndim != 2 or not np.isin(x, (-1.0, 0.0, 1.0)).all():
            raise FileFormatError(f"{path}: x must be a matrix of -1, 0 and 1 (damaged file)")
        try:
            return cls(e_map, x, {k: v for k, v in data.items() if k not in ("format", "version")})
        except (TypeError, ValueError) as exc:
            raise FileFormatError(f"{path}: invalid mapping ({exc})") from None
