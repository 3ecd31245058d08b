"""JSON-lines files of poses (``lipcap run --out``, ``lipcap extract``, ``lipcap link decode``), read
and checked once, at the boundary: every line an object, its timestamps and coefficients finite
numbers, ``found`` a boolean. An error names the file and line and what is wrong with it."""
from __future__ import annotations

import json
import math
from pathlib import Path

from lipcap.errors import FileFormatError

VECTORS = ("character", "coefficients")


def _finite(value, what: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FileFormatError(f"{where}: {what} must be a finite number, got {value!r}")
    return float(value)


def check_pose_line(line, where: str) -> dict:
    """One line: an object whose timestamps and coefficient vectors are finite numbers.

    Raises
    ------
    FileFormatError
        Naming ``where`` (``FILE:LINE``) and the field.
    """
    if not isinstance(line, dict):
        raise FileFormatError(f"{where}: expected a JSON object, got {type(line).__name__}")
    for key in ("timestamp", "timestamp_us", "frame"):
        if key in line:
            _finite(line[key], f'"{key}"', where)
    if "found" in line and not isinstance(line["found"], bool):
        raise FileFormatError(f'{where}: "found" must be true or false, got {line["found"]!r}')
    for key in VECTORS:
        vec = line.get(key)
        if vec is not None:
            if not isinstance(vec, list) or not vec:
                raise FileFormatError(f'{where}: "{key}" must be a list of numbers, got {vec!r}')
            line[key] = [_finite(v, f'"{key}"', where) for v in vec]
    return line


def read_pose_lines(path: str | Path, purpose: str = "") -> list[tuple[int, dict]]:
    """``(line number, checked line)`` for each non-blank line of ``path``.

    Raises
    ------
    FileFormatError
        If the file cannot be read as text, a line is not JSON or fails :func:`check_pose_line`,
        or there is no line at all (``purpose`` says for what, e.g. "to render").
    """
    path = Path(path)
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise FileFormatError(f"{path}: not a text file of JSON lines") from None
    lines = []
    for k, row in enumerate(text.splitlines(), 1):
        if not row.strip():
            continue
        try:
            line = json.loads(row)
        except json.JSONDecodeError as exc:
            raise FileFormatError(f"{path}:{k}: not a JSON line ({exc})") from None
        lines.append((k, check_pose_line(line, f"{path}:{k}")))
    if not lines:
        raise FileFormatError(f"{path}: no JSON lines" + (f" {purpose}" if purpose else ""))
    return lines
