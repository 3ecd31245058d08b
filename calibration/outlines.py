"""Calibration frames from lip outlines clicked in labelme, instead of painted masks.

`labelme <https://github.com/wkentaro/labelme>`_ (an open polygon annotation tool, not a
dependency of lipcap) saves one JSON file per image, beside it by default, with the image's file
stem. lipcap reads from it one polygon labelled ``lips`` (or ``outer``): the outer lip outline,
clicked round the lips' outer edge; and, where the lips are apart, one labelled ``mouth`` (or
``inner``): the opening (teeth, tongue and cavity are not lip). Any other label is refused, so a
typo does not silently drop an outline.

Clicking is quicker than painting a mask; the outline itself also goes to calibration, for the
edge profiles (:mod:`lipcap.host.edge_profiles`) to learn from (on the real footage that scores
the same as learning from its mask's outline: README, "Clicked outlines").

Coordinates: labelme puts pixel (0, 0)'s top-left corner at (0, 0), so its centre at (0.5, 0.5);
lipcap puts pixel centres at integers (``x`` = column, ``y`` = row), so 0.5 is subtracted.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from lipcap.errors import DatasetError, InputArrayError
from lipcap.hil_sim.annotations import mean_outline, polygon_mask
from lipcap.host.frame_source import read_image

from .dataset import pair_by_stem
from .thresholds import LabelledFrame

OUTER_LABELS = ("lips", "outer")
INNER_LABELS = ("mouth", "inner")
MIN_POINTS = 6  # fewer clicks cannot follow a lip round its corners
OUTLINE_POINTS = 200  # the outline handed to calibration: 100 per lip, by arc length
_OFF_IMAGE_PX = 2.0  # clicks this far past the image's border are a mistake, not a steady hand


def read_labelme(path: str | os.PathLike, image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray | None]:
    """The outer lip outline and the mouth opening of one labelme file.

    Parameters
    ----------
    path : path-like
        A labelme JSON file.
    image_size : (width, height)
        The frame's size, pixels: the file must have been drawn on an image of this size.

    Returns
    -------
    outer : ndarray, shape (M, 2)
        ``(x, y)`` with pixel centres at integers, as clicked (any start and direction).
    inner : ndarray, shape (K, 2), or None
        The mouth opening, where one was drawn.

    Raises
    ------
    DatasetError
        Naming the file and the problem: not labelme JSON, no or two outer outlines (or two
        openings), an unknown label, a shape that is not a polygon, points that are not number
        pairs, too few points, points off the image, an outline that crosses itself or encloses no
        area, or an image size other than the frame's.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_bytes())  # bytes: UTF-8/16/32, a BOM too, whatever the locale
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise DatasetError(f"{path}: not a readable labelme JSON file ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("shapes"), list):
        raise DatasetError(f"{path}: not a labelme file (no list of 'shapes')")
    w, h = image_size
    drawn = (data.get("imageWidth"), data.get("imageHeight"))
    if drawn != (None, None):
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in drawn):
            raise DatasetError(f"{path}: imageWidth and imageHeight must both be whole numbers, got "
                               f"{drawn[0]!r} and {drawn[1]!r}")
        if drawn != (w, h):
            raise DatasetError(f"{path}: drawn on a {drawn[0]}x{drawn[1]} image, its frame is {w}x{h}")
    found: dict[str, list[np.ndarray]] = {"outer": [], "inner": []}
    for k, shape in enumerate(data["shapes"]):
        where = f"{path}: shape {k}"
        if not isinstance(shape, dict):
            raise DatasetError(f"{where} is not an object")
        label = str(shape.get("label", "")).strip().lower()
        kind = "outer" if label in OUTER_LABELS else "inner" if label in INNER_LABELS else None
        if kind is None:
            raise DatasetError(f"{where} is labelled {shape.get('label')!r}; label the outer lip outline "
                               f"{' or '.join(OUTER_LABELS)!s} and the mouth opening {' or '.join(INNER_LABELS)}")
        if shape.get("shape_type", "polygon") != "polygon":
            raise DatasetError(f"{where} ({label}) is a {shape.get('shape_type')!r}; draw it as a polygon")
        found[kind].append(_polygon(shape.get("points"), f"{where} ({label})", kind, (w, h)))
    if len(found["outer"]) != 1 or len(found["inner"]) > 1:
        raise DatasetError(f"{path}: need one outer lip outline (labelled {' or '.join(OUTER_LABELS)}) and at most "
                           f"one mouth opening; found {len(found['outer'])} and {len(found['inner'])}")
    return found["outer"][0], (found["inner"][0] if found["inner"] else None)


def _polygon(points, where: str, kind: str, size: tuple[int, int]) -> np.ndarray:
    """One shape's clicks as lipcap's (M, 2) pixel-centre coordinates, or a DatasetError saying
    what is wrong with them."""
    if not (isinstance(points, list) and all(isinstance(q, list) and len(q) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in q) for q in points)):
        raise DatasetError(f"{where}: points are not a list of [x, y] number pairs")
    try:
        pts = np.asarray(points, np.float64).reshape(-1, 2)
    except OverflowError:
        pts = np.full((1, 2), np.inf)
    if not np.isfinite(pts).all():
        raise DatasetError(f"{where}: points are not a list of finite [x, y] pairs")
    need = MIN_POINTS if kind == "outer" else 3
    if pts.shape[0] < need:
        raise DatasetError(f"{where} has {pts.shape[0]} points; click at least {need} "
                           + ("round the lips, more where they curve" if kind == "outer" else "round the opening"))
    pts = pts - 0.5  # labelme's pixel corners → lipcap's pixel centres
    w, h = size
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    if (lo < -0.5 - _OFF_IMAGE_PX).any() or hi[0] > w - 0.5 + _OFF_IMAGE_PX or hi[1] > h - 0.5 + _OFF_IMAGE_PX:
        raise DatasetError(f"{where} reaches off the {w}x{h} image")
    if _crosses_itself(pts):
        raise DatasetError(f"{where} crosses itself: click the points in order round the "
                           + ("lips" if kind == "outer" else "opening"))
    x, y = pts[:, 0], pts[:, 1]
    if abs(0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))) < 1.0:
        raise DatasetError(f"{where} encloses no area (its points lie on one line)")
    return pts


def _crosses_itself(p: np.ndarray) -> bool:
    """Whether two non-adjacent edges of the closed polygon ``p`` (M, 2) intersect."""
    a, b = p, np.roll(p, -1, axis=0)
    d = b - a
    m = p.shape[0]
    for i in range(m - 2):
        j = np.arange(i + 2, m if i > 0 else m - 1)  # edge m-1 touches edge 0
        if j.size == 0:
            continue
        r, s = d[i], d[j]
        denom = r[0] * s[:, 1] - r[1] * s[:, 0]
        q = a[j] - a[i]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (q[:, 0] * s[:, 1] - q[:, 1] * s[:, 0]) / denom
            u = (q[:, 0] * r[1] - q[:, 1] * r[0]) / denom
        if np.any((denom != 0) & (t > 0) & (t < 1) & (u > 0) & (u < 1)):
            return True
    return False


def load_outlined(frames_dir: str | os.PathLike, outlines_dir: str | os.PathLike) -> list[LabelledFrame]:
    """Frames and their clicked outlines (labelme files matched by file stem), sorted by frame name.

    Each frame's mask is its outline's inside less the mouth opening (pixel centres inside, as
    :meth:`lipcap.hil_sim.annotations.Annotation.mask`); its outline, resampled to
    ``OUTLINE_POINTS`` from the left corner along the upper lip, goes to calibration too.

    Raises
    ------
    DatasetError
        Naming the file: a frame without an outline file, an outline file without a frame, a file
        :func:`read_labelme` refuses, an opening outside the lip outline, or an outline with no lip
        pixels inside.
    """
    frames, files = pair_by_stem(frames_dir, outlines_dir, ".json", "outline",
                                 "labelme JSON files with the frame's file stem")
    out = []
    for p in frames:
        image = read_image(p)
        outer, inner = read_labelme(files[p.stem], (image.shape[1], image.shape[0]))
        # As Annotation.mask, each polygon filled once: the opening is also checked against the lips.
        mask = polygon_mask(image.shape[:2], outer)
        if inner is not None:
            opening = polygon_mask(image.shape[:2], inner)
            if not (opening & mask).any():
                raise DatasetError(f"{files[p.stem]}: the mouth opening lies outside the lip outline (labels swapped?)")
            mask &= ~opening
        if not mask.any():
            raise DatasetError(f"{files[p.stem]}: no pixel lies inside the lip outline (outside the opening)")
        try:
            outline = mean_outline([outer], OUTLINE_POINTS)
        except InputArrayError as exc:
            raise DatasetError(f"{files[p.stem]}: {exc}") from None
        out.append(LabelledFrame(p.name, image, mask, outline))
    return out
