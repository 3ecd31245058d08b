"""``lipcap calibrate shape``: contours of sample frames → lip shape model + PNG report."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lipcap.errors import ConfigError
from lipcap.host.calib import LipCalibration
from lipcap.host.extract import Extractor
from lipcap.host.frame_source import count_frames, iter_frames
from lipcap.outputs import atomic_file

from .shape import fit_shape_model
from .shape_report import shape_report


def extract_all(source, calib: LipCalibration, n_points: int, desc: str = "extract") -> tuple[np.ndarray, list[int]]:
    """Contours (K, N, 2) of the frames of ``source`` where lips were found, and their indices."""
    extractor = Extractor(calib, n_points=n_points)
    contours, found = [], []
    for frame in tqdm(iter_frames(source), total=count_frames(source), unit="frame", file=sys.stderr,
                      desc=desc, disable=None):
        if frame.image is None:
            print(f"lipcap: frame {frame.index}: {frame.error}", file=sys.stderr)
            continue
        res = extractor(frame.image)
        if res.found:
            contours.append(res.contour)
            found.append(frame.index)
    return (np.stack(contours) if contours else np.zeros((0, n_points, 2))), found


def main_shape(args: argparse.Namespace) -> int:
    calib = LipCalibration.load(args.calib)
    contours, found = extract_all(args.frames, calib, args.points)
    print(f"lips found in {len(found)} frames", file=sys.stderr)
    model = fit_shape_model(contours, calib, n_components=args.components, variance=args.variance,
                            source=str(args.frames), normalisation=args.normalisation)
    cum = np.cumsum(model.explained_variance_ratio)
    print(f"{'component':>9} {'explained':>10} {'cumulative':>11} {'SD (px)':>8}")
    for i in range(model.n_components):
        print(f"{i + 1:>9} {100 * model.explained_variance_ratio[i]:>9.2f}% {100 * cum[i]:>10.2f}% "
              f"{model.std[i]:>8.2f}")
    report = Path(args.report) if args.report else Path(args.out).with_suffix(".png")
    if report.resolve() in (Path(args.frames).resolve(), Path(args.calib).resolve(), Path(args.out).resolve()):
        raise ConfigError(f"the report {report} would overwrite an input or the model; give --report")
    model.save(args.out)
    with atomic_file(report) as tmp:
        shape_report(model, tmp)
    print(f"wrote {args.out} and {report}", file=sys.stderr)
    return 0
