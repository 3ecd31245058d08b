"""Pair a folder of frames with a folder of hand-made lip masks."""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from lipcap.errors import DatasetError
from lipcap.host.frame_source import decode_file, list_images, read_image

from .thresholds import LabelledFrame


def read_mask(path: str | os.PathLike) -> np.ndarray:
    """A binary mask PNG as bool (H, W): white (> 127) = lip.

    Raises
    ------
    DatasetError
        If the file cannot be read as an image.
    """
    return decode_file(path, cv2.IMREAD_GRAYSCALE, "mask image") > 127


def write_mask(path: str | os.PathLike, mask: np.ndarray) -> None:
    """A bool (H, W) mask as the PNG :func:`read_mask` reads (white = lip).

    Raises
    ------
    OSError
        If the file cannot be written.
    """
    if not cv2.imwrite(str(path), mask.astype(np.uint8) * 255, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"could not write the mask {path}")


def pair_by_stem(frames_dir: str | os.PathLike, side_dir: str | os.PathLike, suffix: str, what: str,
                 hint: str) -> tuple[list[Path], dict[str, Path]]:
    """The frames of a folder and, by file stem, the ``suffix`` files of ``side_dir`` that go with
    them (a mask, an outline): ``(frames, {stem: file})``.

    Raises
    ------
    DatasetError
        On no frames, no such folder, a frame without its ``what`` file (``hint`` says what one is)
        or a file without a frame.
    """
    frames = list_images(frames_dir)
    side_dir = Path(side_dir)
    if not side_dir.is_dir():
        raise DatasetError(f"{side_dir}: {what}s folder not found")
    files = {p.stem: p for p in side_dir.iterdir() if p.suffix.lower() == suffix}
    missing = [p.name for p in frames if p.stem not in files]
    if missing:
        raise DatasetError(f"no {what} in {side_dir} for frame(s): {', '.join(missing[:10])}"
                           + (" …" if len(missing) > 10 else "") + f" ({hint})")
    stems = {p.stem for p in frames}
    orphans = sorted(m for m in files if m not in stems)
    if orphans:
        raise DatasetError(f"{what} file(s) without a frame in {frames_dir}: "
                           + ", ".join(f"{m}{suffix}" for m in orphans[:10]) + (" …" if len(orphans) > 10 else ""))
    return frames, files


def load_labelled(frames_dir: str | os.PathLike, masks_dir: str | os.PathLike) -> list[LabelledFrame]:
    """Frames and their masks, matched by file stem, sorted by frame name.

    Raises
    ------
    DatasetError
        Naming the file: a frame without a mask, a mask without a frame, an
        unreadable image or mask, a mask of another size, or a mask with no
        lip pixels.
    """
    frames, masks = pair_by_stem(frames_dir, masks_dir, ".png", "mask", "masks are PNG files with the frame's file stem")
    out = []
    for p in frames:
        image = read_image(p)
        mask = read_mask(masks[p.stem])
        if mask.shape != image.shape[:2]:
            raise DatasetError(f"{masks[p.stem]}: mask is {mask.shape[1]}x{mask.shape[0]}, "
                               f"its frame {p.name} is {image.shape[1]}x{image.shape[0]}")
        if not mask.any():
            raise DatasetError(f"{masks[p.stem]}: mask has no lip pixels (white = lip)")
        out.append(LabelledFrame(p.name, image, mask))
    return out
