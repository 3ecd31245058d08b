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


def atomic_write(path: str | os.PathLike, data: bytes | str) -> None:
    """Write a file so that a crash leaves either the old file or the new one, never half."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    os.replace(tmp, path)


def write_versioned_npz(path: str | os.PathLike, header: dict[str, Any], arrays: dict[str, Any],
                        compressed: bool = False) -> None:
    """Arrays plus a JSON header (with ``format`` and ``version``) in one ``.npz``, atomically."""
    import io

    import numpy as np

    buf = io.BytesIO()
    save = np.savez_compressed if compressed else np.savez
    save(buf, header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays)
    atomic_write(path, buf.getvalue())


def read_versioned_npz(path: str | os.PathLike, fmt: str, version: int, names: tuple[str, ...],
                       what: str, fix: str = "") -> tuple[dict[str, Any], dict[str, Any]]:
    """The header and the named arrays of a file from :func:`write_versioned_npz`, checked
    to be ``fmt`` at ``version``.

    Raises
    ------
    FileFormatError
        If the file is missing, not a readable npz, lacks an array, or is of another format or version.
    """
    import zipfile

    import numpy as np

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(bytes(z["header"]).decode())
            arrays = {k: np.array(z[k]) for k in names}
    except FileNotFoundError:
        raise FileFormatError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise FileFormatError(f"{path}: is a folder, not a lipcap {what}") from None
    except KeyError as exc:
        raise FileFormatError(f"{path}: not a lipcap {what}: it has no {exc} array (damaged, or another "
                              f"kind of .npz)") from None
    except (OSError, EOFError, ValueError, UnicodeDecodeError, json.JSONDecodeError, zipfile.BadZipFile):
        # numpy's own messages here (e.g. "allow_pickle") would mislead: the file is damaged.
        size = path.stat().st_size if path.is_file() else 0
        raise FileFormatError(f"{path}: not a readable lipcap {what} ({'empty' if size == 0 else 'damaged'} "
                              f"file, {size} bytes)" + (f"; {fix}" if fix else "")) from None
    if not isinstance(header, dict) or header.get("format") != fmt:
        got = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise FileFormatError(f"{path}: not a lipcap {what} (format {got!r})")
    if header.get("version") != version:
        raise FileFormatError(f"{path}: {what} version {header.get('version')!r} is not supported "
                              f"(this lipcap reads version {version})" + (f"; {fix}" if fix else ""))
    return header, arrays
