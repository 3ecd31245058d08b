"""``lipcap extract``: contours of every frame of a folder or video, as JSON lines."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tqdm import tqdm

from lipcap.errors import ConfigError

from .calib import LipCalibration
from .extract import Extractor
from .frame_source import count_frames, iter_frames
from .shape_model import LipShapeModel


def contour_line(index: int, name: str | None, found: bool, contour=None, error: str | None = None,
                 coefficients=None) -> dict:
    """One output line of ``lipcap extract`` (contour rounded to 1/1000 px)."""
    line = {"frame": index, "file": name, "found": bool(found)}
    if found:
        line["contour"] = [[round(float(x), 3), round(float(y), 3)] for x, y in contour]
        if coefficients is not None:
            line["coefficients"] = [round(float(a), 5) for a in coefficients]
    if error:
        line["error"] = error
    return line


def main_extract(args: argparse.Namespace) -> int:
    calib = LipCalibration.load(args.calib)
    model = LipShapeModel.load(args.model) if args.model else None
    if model is not None and model.n_points != args.points:
        raise ConfigError(f"{args.model} is a model of {model.n_points}-point contours; "
                          f"use --points {model.n_points}")
    extractor = Extractor(calib, n_points=args.points)
    total = count_frames(args.input)
    out = Path(args.out)
    n_found = n_bad = n = 0
    with out.open("w") as fh, tqdm(total=total, unit="frame", file=sys.stderr,
                                   desc="extract", disable=None) as bar:
        for frame in iter_frames(args.input):
            if frame.image is None:
                print(f"lipcap extract: frame {frame.index} ({frame.name or 'video'}): {frame.error}",
                      file=sys.stderr)
                line = contour_line(frame.index, frame.name, False, error=frame.error)
                n_bad += 1
            else:
                result = extractor(frame.image)
                coeffs = model.project(result.contour) if (model is not None and result.found) else None
                line = contour_line(frame.index, frame.name, result.found, result.contour,
                                    coefficients=coeffs)
                n_found += result.found
            fh.write(json.dumps(line) + "\n")
            n += 1
            bar.update(1)
    print(f"lipcap extract: {n} frames, lips found in {n_found}, unreadable {n_bad} → {out}",
          file=sys.stderr)
    return 0
