"""Versioned JSON files: every file lipcap writes names its format and version.

:func:`read_versioned` reads one and checks both before anything else, so a
file of another kind or from another lipcap version is refused with a message
that says what it is and what to do.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from .errors import FileFormatError


def read_versioned(path: str | os.PathLike, fmt: str, version: int, what: str, fix: str = "") -> dict[str, Any]:
    """The JSON object in ``path``, checked to be ``fmt`` at ``version``.

    Parameters
    ----------
    fmt, version : str, int
        Expected ``"format"`` and ``"version"`` fields.
    what : str
        What the file is, for messages ("calibration file").
    fix : str
        What the user can do about a version mismatch.

    Raises
    ------
    FileFormatError
        If the file is missing, not a JSON object, or of another format or version.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileFormatError(f"{path}: {what} not found") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"{path}: not a JSON {what} ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != fmt:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise FileFormatError(f"{path}: not a lipcap {what} (format {got!r}, expected {fmt!r})")
    if data.get("version") != version:
        raise FileFormatError(f"{path}: {what} version {data.get('version')!r} is not supported "
                              f"(this lipcap reads version {version})" + (f"; {fix}" if fix else ""))
    return data
