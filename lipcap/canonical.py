"""Identities that are the same on every machine: hashes of canonical forms, never of float bits.

An identity (the character id in HELLO, the lip model and character a mapping file names) must
not change when the same data is rebuilt with another numpy, BLAS, LAPACK driver or CPU: those
change the last bits of an SVD or a ``sin``. So floats are hashed after rounding onto a fixed
grid (:func:`quantise`), integers as little-endian int64, strings as UTF-8, each part tagged with
its name and shape so that no two different inputs share a byte stream.

Grids are powers of two. A decimal grid (1e-6) puts decimal constants with one more digit
(-0.3084375) exactly on a rounding edge, where one ulp decides; on a binary grid such constants
sit nowhere special. A computed value within a few ulps of a cell's edge can still round either
way: with a grid of 2^-20 and float64 values of magnitude ~1, a chance of ~1e-9 per value.
"""
from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np

from lipcap.errors import InputArrayError


def quantise(values: np.ndarray, quantum: float) -> np.ndarray:
    """Round ``values`` onto the grid ``k * quantum``; returns the integers ``k`` as int64.

    Parameters
    ----------
    values : array_like of float, any shape
    quantum : float
        Grid step, in the values' own unit (must be > 0).

    Raises
    ------
    InputArrayError
        On NaN/inf, or values so large that ``k`` does not fit in int64.
    """
    v = np.asarray(values, dtype=np.float64)
    if not quantum > 0:
        raise InputArrayError(f"quantum must be > 0, got {quantum}")
    if not np.isfinite(v).all():
        raise InputArrayError("cannot make an identity of NaN or infinite values")
    k = np.rint(v / quantum)
    if v.size and np.abs(k).max() >= 2.0**62:
        raise InputArrayError(f"values up to {np.abs(v).max():g} are too large for a grid of {quantum:g}")
    return k.astype("<i8")


def digest(kind: str, parts: dict[str, Any], length: int = 16) -> str:
    """Hex SHA-256 (first ``length`` digits) of named parts in a canonical byte form.

    Parameters
    ----------
    kind : str
        What is identified (e.g. ``"lipcap.character/2"``): different kinds never collide.
    parts : dict
        name → integer array (hashed as little-endian int64 with its shape), or any
        JSON-serialisable value (hashed as sorted-key JSON). Float arrays are refused:
        :func:`quantise` them first.
    """
    h = hashlib.sha256(kind.encode() + b"\0")
    for name in sorted(parts):
        value = parts[name]
        h.update(name.encode() + b"\0")
        if isinstance(value, np.ndarray):
            if not np.issubdtype(value.dtype, np.integer):
                raise InputArrayError(f"{name}: hash integers, not {value.dtype} (quantise floats first)")
            h.update(json.dumps(list(value.shape), separators=(",", ":")).encode() + b"\0")
            h.update(np.ascontiguousarray(value, dtype="<i8").tobytes())
        else:
            h.update(json.dumps(value, sort_keys=True, separators=(",", ":")).encode() + b"\0")
    return h.hexdigest()[:length]
