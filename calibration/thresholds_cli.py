"""``lipcap calibrate thresholds``."""
from __future__ import annotations

import argparse
import sys

from lipcap.outputs import atomic_file

from .dataset import load_labelled
from .thresholds import calibrate_thresholds


def main_thresholds(args: argparse.Namespace) -> int:
    frames = load_labelled(args.frames, args.masks)
    print(f"calibrating on {len(frames)} labelled frames …", file=sys.stderr)
    result = calibrate_thresholds(frames, margin=args.margin, source=str(args.frames))
    calib = result.calibration
    t = calib.thresholds
    print(f"{'frame':<28} IoU")
    for f, v in zip(frames, result.per_frame_iou):
        print(f"{f.name:<28} {v:.3f}")
    print(f"{'mean':<28} {calib.mean_iou:.3f}")
    print(f"hue {t.hue_min:.1f}..{t.hue_max:.1f} deg  sat {t.sat_min:.3f}..{t.sat_max:.3f}  "
          f"int {t.int_min:.1f}..{t.int_max:.1f}  min_area {calib.min_area} px  "
          f"ROI x={calib.roi.x} y={calib.roi.y} {calib.roi.w}x{calib.roi.h}")
    lt = calib.lighting
    if lt is None:
        print("lighting: no skin band around the lips inside the ROI (widen --margin): thresholds stay fixed")
    else:
        print(f"lighting: adapted thresholds follow light ×{1 / lt.gain_max:.2f}..×{1 / lt.gain_min:.2f} "
              f"(the box alone ×{lt.raw_range[0]:.2f}..×{lt.raw_range[1]:.2f}); skin B/G/R "
              + "/".join(f"{v:.0f}" for v in lt.skin_bgr))
    calib.save(args.out)
    print(f"wrote {args.out}", file=sys.stderr)
    if args.report:
        from .report import calibration_sheet

        with atomic_file(args.report) as tmp:
            calibration_sheet(frames, calib, result.per_frame_iou, tmp)
        print(f"wrote {args.report}", file=sys.stderr)
    return 0
