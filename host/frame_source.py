"""Read frames from a folder of images or a video file, reporting bad frames by name.

Frames come out as :class:`SourceFrame` in order; a frame that cannot be
decoded is yielded with ``image=None`` and an ``error`` message, so a run
reports it and goes on.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from lipcap.errors import DatasetError

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v")


@dataclass(frozen=True)
class SourceFrame:
    """One input frame: ``image`` is (H, W, 3) uint8 BGR, or None with ``error`` set."""

    index: int
    name: str | None
    image: np.ndarray | None
    error: str | None = None


def list_images(folder: str | os.PathLike) -> list[Path]:
    """Image files of a folder, sorted by name.

    Raises
    ------
    DatasetError
        If ``folder`` is not a directory or holds no image file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: not a folder of images")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file())
    if not files:
        raise DatasetError(f"{folder}: no image files ({', '.join(IMAGE_EXTENSIONS)})")
    return files


def decode_file(path: str | os.PathLike, flags: int = cv2.IMREAD_COLOR, what: str = "image") -> np.ndarray:
    """Read and decode one image file with OpenCV ``flags``.

    Raises
    ------
    DatasetError
        If the file is missing or cannot be decoded.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    data = np.fromfile(str(path), dtype=np.uint8)
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise DatasetError(f"{path}: not a readable {what} (damaged or unsupported format)")
    return image


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read one image as (H, W, 3) uint8 BGR (grey images are expanded); see :func:`decode_file`."""
    return decode_file(path, cv2.IMREAD_COLOR)


def count_frames(source: str | os.PathLike) -> int | None:
    """Number of frames a source will yield, or None when a video does not say."""
    source = Path(source)
    if source.is_dir():
        return len(list_images(source))
    cap = cv2.VideoCapture(str(source))
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    return n if n > 0 else None


def iter_frames(source: str | os.PathLike) -> Iterator[SourceFrame]:
    """Frames of a folder of images (sorted by name) or of a video file.

    Raises
    ------
    DatasetError
        If ``source`` does not exist, or is neither a folder nor a readable video.
        A damaged image inside a folder is not raised: it is yielded with ``error``.
    """
    source = Path(source)
    if source.is_dir():
        for k, path in enumerate(list_images(source)):
            try:
                yield SourceFrame(k, path.name, read_image(path))
            except DatasetError as exc:
                yield SourceFrame(k, path.name, None, str(exc))
        return
    if not source.exists():
        raise DatasetError(f"{source}: no such file or folder")
    cap = cv2.VideoCapture(str(source))
    if not cap.isOpened():
        cap.release()
        raise DatasetError(f"{source}: not a folder of images nor a video OpenCV can open")
    try:
        k = 0
        expected = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        while True:
            ok, image = cap.read()
            if not ok:
                if 0 < expected and k < expected:
                    # The container announced more frames than could be decoded.
                    yield SourceFrame(k, None, None,
                                      f"{source}: video ends early, frame {k} of {expected} "
                                      "could not be decoded (truncated or damaged file)")
                break
            yield SourceFrame(k, None, image)
            k += 1
    finally:
        cap.release()
