#!/usr/bin/env python3
"""Smoke test for a real OAK (run by a user with a device; NOT run in this project's CI).

    python scripts/oak_smoke.py [--device ID_OR_IP] [--config PIPELINE.json] [--seconds 10] [--out DIR]

Checks that frames arrive, cropped and converted as configured, and prints the
measured fps and latency (dai.Clock.now() - frame.getTimestamp()). Writes a
few frames to --out for a look. Then (as ``lipcap run --follow-roi`` does) moves the
device's crop by a few even pixels through a runtime ImageManipConfig and checks that
the frames' own transformations report the new crop origin within a second.
"""
import argparse
import sys
import time

import cv2
import numpy as np

from lipcap.firmware_pipeline.config import PipelineConfig
from lipcap.host.oak_source import OakSource


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", help="device id (MXID) or IP; default: the first found")
    ap.add_argument("--config", help="pipeline configuration JSON (default: built-in)")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--out", help="folder for a few sample frames")
    args = ap.parse_args()
    config = PipelineConfig.load(args.config) if args.config else PipelineConfig()
    frames, lat, seqs = 0, [], []
    with OakSource(config, args.device, give_up_s=10.0, movable_crop=True) as oak:
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.seconds:
            f = oak.get(timeout=2.0)
            if f is None:
                print("no frame within 2 s", file=sys.stderr)
                continue
            want = (config.output_size[1], config.output_size[0])
            if f.image.shape[:2] != want:
                print(f"FAIL: frame is {f.image.shape}, expected {want}", file=sys.stderr)
                return 1
            frames += 1
            lat.append(f.latency_s * 1e3)
            seqs.append(f.seq)
            if args.out and frames in (1, 10, 50):
                cv2.imwrite(f"{args.out}/oak_{frames:03d}.png", f.image)
        elapsed = time.monotonic() - t0
        moved = _check_crop_move(oak, config)
    gaps = int(np.sum(np.diff(seqs) - 1)) if len(seqs) > 1 else 0
    print(f"{frames} frames in {elapsed:.1f} s = {frames / elapsed:.1f} fps (configured {config.fps:g}); "
          f"latency median {np.median(lat):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms; {gaps} sequence gaps")
    return 0 if frames and moved else 1


def _check_crop_move(oak: OakSource, config: PipelineConfig) -> bool:
    """Move the crop 8 px (right, or left where the frame ends) and wait for a frame cut there."""
    r, (sw, _) = config.roi, config.sensor_size
    x = r.x + 8 if r.x + 8 <= sw - r.w else r.x - 8
    if x < 0:
        print("crop move: skipped (the ROI spans the sensor's width)")
        return True
    oak.move_crop(x, r.y)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:
        f = oak.get(timeout=1.0)
        if f is not None and f.crop_origin == (x, r.y):
            print(f"crop move: frames cut at ({x}, {r.y}) after {1e3 * (time.monotonic() - t0):.0f} ms")
            return True
    print(f"FAIL: crop move: no frame reported the crop at ({x}, {r.y}) within 1 s "
          f"(last: {None if f is None else f.crop_origin})", file=sys.stderr)
    return False


if __name__ == "__main__":
    sys.exit(main())
