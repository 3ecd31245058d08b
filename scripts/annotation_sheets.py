"""Enlargements to draw lip outlines from, and to check a drawn outline against.

How lipcap's annotators draw (the protocol in ``hil_sim/footage/*.json``'s ``"about"``): each
reads a frame's mouth off an enlargement with a labelled grid through pixel centres (a plain and
a contrast-stretched view), writes the outline's points in the frame's own pixels, then draws
that outline over the enlargement (``--outline``) and corrects it. No automatic segmentation is
shown: the outlines are the truth that lipcap's contours are scored against.

    python scripts/annotation_sheets.py IMAGE --box X0 Y0 W H --out DIR [--scale 7]
        [--frame-index N] [--outline FILE.json --name NAME]

IMAGE is a picture or a video (``--frame-index`` picks the frame, decoded in order from 0).
Writes ``DIR/NAME_plain.png``, ``DIR/NAME_stretch.png`` and ``DIR/NAME_context.png`` (the whole
frame, the box drawn); with ``--outline`` (a JSON object ``{"outer": [[x, y], ...], "inner":
[[x, y], ...] or null}`` in the frame's pixels) only ``DIR/NAME_check.png``: the outline over the
plain enlargement, its points numbered.

Coordinates: ``x`` = column, ``y`` = row, pixel centres at integers, in the whole frame. A grid
line is drawn through the centres of every 5th pixel column and row (brighter every 10th,
labelled with its frame coordinate in the margins).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

MARGIN = 40  # px of the enlargement kept for the labels


def read_frame(path: Path, index: int) -> np.ndarray:
    """BGR (H, W, 3) of a picture, or of frame ``index`` of a video."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is not None:
        return img
    # Decoded in order, not sought: in the py-feat selfie video OpenCV's seek is exact to frame 42,
    # then lands 4-7 frames late.
    if index < 0:
        sys.exit(f"--frame-index must be 0 or more, got {index}")
    cap = cv2.VideoCapture(str(path))
    ok = True
    for _ in range(index + 1):
        ok, img = cap.read()
        if not ok:
            break
    cap.release()
    if not ok:
        sys.exit(f"{path}: neither a readable picture nor a video with a frame {index}")
    return img


def stretched(crop: np.ndarray) -> np.ndarray:
    """Each channel stretched from its 1st to its 99th percentile (pale lips stand out)."""
    out = np.empty_like(crop)
    for c in range(3):
        lo, hi = np.percentile(crop[..., c], (1, 99))
        out[..., c] = np.clip((crop[..., c].astype(np.float64) - lo) * 255.0 / max(hi - lo, 1.0), 0, 255)
    return out


def enlarge(crop: np.ndarray, box: tuple[int, int, int, int], scale: int) -> np.ndarray:
    """The crop blown up ``scale`` times (nearest pixel), with the grid and its labels."""
    x0, y0, w, h = box
    big = cv2.resize(crop, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    canvas = np.full((h * scale + 2 * MARGIN, w * scale + 2 * MARGIN, 3), 255, np.uint8)
    canvas[MARGIN:-MARGIN, MARGIN:-MARGIN] = big
    for x in range(x0, x0 + w):
        if x % 5:
            continue
        u = MARGIN + int((x - x0 + 0.5) * scale)
        strong = x % 10 == 0
        cv2.line(canvas, (u, MARGIN), (u, MARGIN + h * scale - 1), (0, 255, 255) if strong else (160, 160, 0), 1)
        if strong:
            for v in (MARGIN - 8, canvas.shape[0] - 4):
                cv2.putText(canvas, str(x), (u - 12, v), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    for y in range(y0, y0 + h):
        if y % 5:
            continue
        v = MARGIN + int((y - y0 + 0.5) * scale)
        strong = y % 10 == 0
        cv2.line(canvas, (MARGIN, v), (MARGIN + w * scale - 1, v), (0, 255, 255) if strong else (160, 160, 0), 1)
        if strong:
            for u in (2, canvas.shape[1] - MARGIN + 4):
                cv2.putText(canvas, str(y), (u, v + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    return canvas


def draw_outline(canvas: np.ndarray, box: tuple[int, int, int, int], scale: int, outline: dict) -> np.ndarray:
    """The outline's polygons over an enlargement: outer green, inner magenta, points numbered."""
    x0, y0 = box[:2]
    out = canvas.copy()
    for key, colour in (("outer", (0, 255, 0)), ("inner", (255, 0, 255))):
        pts = outline.get(key)
        if not pts:
            continue
        p = np.asarray(pts, np.float64)
        uv = (MARGIN + (p - [x0, y0] + 0.5) * scale).astype(np.int32)  # as the grid lines are placed
        cv2.polylines(out, [uv], True, colour, 1, cv2.LINE_AA)
        for i, (u, v) in enumerate(uv):
            cv2.circle(out, (int(u), int(v)), 2, colour, -1)
            cv2.putText(out, str(i), (int(u) + 3, int(v) - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.3, colour, 1, cv2.LINE_AA)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("image", type=Path, help="picture or video file")
    p.add_argument("--box", type=int, nargs=4, metavar=("X0", "Y0", "W", "H"), required=True,
                   help="the part of the frame to enlarge, in its pixels")
    p.add_argument("--out", type=Path, required=True, help="folder for the PNGs")
    p.add_argument("--scale", type=int, default=7, help="enlargement (default 7)")
    p.add_argument("--frame-index", type=int, default=0, help="frame of a video (default 0)")
    p.add_argument("--name", default=None, help="file name stem (default the image's)")
    p.add_argument("--outline", type=Path, default=None, help="JSON outline to draw over the enlargement")
    args = p.parse_args(argv)
    img = read_frame(args.image, args.frame_index)
    x0, y0, w, h = args.box
    if x0 < 0 or y0 < 0 or w < 1 or h < 1 or x0 + w > img.shape[1] or y0 + h > img.shape[0]:
        sys.exit(f"--box {args.box} does not fit the {img.shape[1]}x{img.shape[0]} frame")
    box = (x0, y0, w, h)
    crop = img[y0 : y0 + h, x0 : x0 + w]
    name = args.name or args.image.stem
    args.out.mkdir(parents=True, exist_ok=True)
    plain = enlarge(crop, box, args.scale)
    if args.outline is not None:
        cv2.imwrite(str(args.out / f"{name}_check.png"), draw_outline(plain, box, args.scale,
                                                                     json.loads(args.outline.read_text())))
        return 0
    cv2.imwrite(str(args.out / f"{name}_plain.png"), plain)
    cv2.imwrite(str(args.out / f"{name}_stretch.png"), enlarge(stretched(crop), box, args.scale))
    ctx = img.copy()
    cv2.rectangle(ctx, (x0, y0), (x0 + w - 1, y0 + h - 1), (0, 255, 0), 1)
    cv2.imwrite(str(args.out / f"{name}_context.png"), ctx)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
