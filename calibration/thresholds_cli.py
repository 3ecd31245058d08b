"""``lipcap calibrate thresholds``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from lipcap.errors import ConfigError
from lipcap.host.frame_source import list_images, read_image
from lipcap.outputs import atomic_dir, atomic_file

from .auto_masks import auto_labelled, evenly_spaced
from .dataset import load_labelled, write_mask
from .outlines import load_outlined
from .thresholds import calibrate_thresholds


def _auto_frames(args: argparse.Namespace):
    files = list_images(args.frames)
    idx = evenly_spaced(len(files), args.auto_frames)
    images = [read_image(files[k]) for k in tqdm(idx, desc="frames", unit="frame", file=sys.stderr, disable=None)]
    names = [files[k].name for k in idx]
    print(f"finding lips automatically in {len(idx)} of {len(files)} frames …", file=sys.stderr)
    notes: list[str] = []
    frames, found = auto_labelled(names, images, notes)
    print(f"{'frame':<28} confidence  d'")
    for n, c, d in zip(names, found.confidence, found.separation):
        print(f"{n:<28} {c:10.2f}  {d:.2f}")
    for n in notes:
        print(n)
    if args.masks_out:
        with atomic_dir(args.masks_out, looks_like_ours=lambda d: all(p.suffix == ".png" for p in d.iterdir())) as d:
            for f in frames:
                write_mask(d / f"{Path(f.name).stem}.png", f.mask)
        print(f"wrote {len(frames)} masks to {args.masks_out} (fix any in an image editor, then rerun "
              f"with --masks {args.masks_out})", file=sys.stderr)
    return frames, dict(zip(names, found.confidence))


def profiles_line(result) -> str:
    """What calibration decided about edge profiles (lipcap.host.edge_profiles), in one line."""
    errors = result.profiles_error_px
    if errors is None:
        return "edge profiles: not tried (the HSI box, or fewer than 3 frames with lips found)"
    verdict = "kept" if result.calibration.profiles is not None else "left out (too little gain)"
    return (f"edge profiles: {verdict}: the frames' contours {errors[0]:.3f} px from their outlines, "
            f"{errors[1]:.3f} px refined by profiles learnt from the other frames")


def prior_line(result) -> str:
    """What calibration decided about the shape prior (lipcap.host.shape_prior), in one line."""
    errors = result.shape_prior_error_px
    if errors is None:
        return "shape prior: not tried (the HSI box, or fewer than 4 frames with lips found)"
    prior = result.calibration.shape_prior
    verdict = (f"kept ({len(prior.std)} shape directions from {prior.n_frames} outlines)" if prior is not None
               else "left out (it moved the contours away from their outlines)")
    return (f"shape prior: {verdict}: the frames' contours {errors[0]:.3f} px from their outlines, "
            f"{errors[1]:.3f} px constrained by a prior of the other frames")


def main_thresholds(args: argparse.Namespace) -> int:
    if not args.auto and args.masks_out:
        raise ConfigError("--masks-out goes with --auto (the masks of --masks, or the outlines of --outlines, "
                          "are already files)")
    confidence = None
    if args.auto:
        frames, confidence = _auto_frames(args)
    elif args.outlines:
        frames = load_outlined(args.frames, args.outlines)
    else:
        frames = load_labelled(args.frames, args.masks)
    how = "automatically labelled" if args.auto else "outlined" if args.outlines else "labelled"
    print(f"calibrating on {len(frames)} {how} frames …", file=sys.stderr)
    result = calibrate_thresholds(frames, margin=args.margin, source=str(args.frames),
                                  classifier=args.classifier)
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
    print(prior_line(result))
    print(profiles_line(result))
    calib.save(args.out)
    print(f"wrote {args.out}", file=sys.stderr)
    if args.report:
        from .report import calibration_sheet

        with atomic_file(args.report) as tmp:
            calibration_sheet(frames, calib, result.per_frame_iou, tmp,
                              mask_label="automatic mask" if args.auto else
                              "clicked outline" if args.outlines else "hand-made mask",
                              confidence=confidence)
        print(f"wrote {args.report}", file=sys.stderr)
    return 0
