"""``lipcap replay``: write the frames exactly as the simulated device delivers them."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
from tqdm import tqdm

from lipcap.firmware_pipeline.config import PipelineConfig
from lipcap.outputs import atomic_dir

from .sim_device import Faults, SimulatedDevice


def main_replay(args: argparse.Namespace) -> int:
    config = PipelineConfig.load(args.config) if args.config else None
    faults = Faults(drop_every=args.drop_every, duplicate_every=args.duplicate_every,
                    jitter_ms=args.jitter_ms, light_sweep=args.light_sweep, light_band=args.light_band,
                    light_band_colour=args.light_band_colour)
    with atomic_dir(args.out, looks_like_ours=lambda d: (d / "frames.jsonl").is_file()) as out:
        return _replay(args, config, faults, out)


def _replay(args, config, faults, out: Path) -> int:
    n = 0
    with SimulatedDevice(args.recording, config, timing=args.timing, faults=faults) as dev, \
            (out / "frames.jsonl").open("w") as log, \
            tqdm(unit="frame", file=sys.stderr, desc="replay", disable=None) as bar:
        while True:
            f = dev.get(timeout=5.0)
            if f is None:
                break
            name = f"{n:06d}_seq{f.seq:06d}.png"
            cv2.imwrite(str(out / name), f.image)
            log.write(json.dumps({"n": n, "seq": f.seq, "timestamp_s": round(f.timestamp_s, 6),
                                  "latency_ms": round(1e3 * f.latency_s, 3), "type": f.frame_type,
                                  "file": name}) + "\n")
            n += 1
            bar.update(1)
        errors = list(dev.errors)
    print(f"replayed {n} frames ({dev.config.output_size[0]}x{dev.config.output_size[1]} "
          f"{dev.config.frame_type}) → {args.out}", file=sys.stderr)
    for e in errors:
        print(f"lipcap replay: damaged input skipped: {e}", file=sys.stderr)
    return 0
