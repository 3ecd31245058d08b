"""``lipcap record``: write a recording (hil_sim/RECORDING.md) from the simulated device or an OAK."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
from tqdm import tqdm

from lipcap.errors import ConfigError
from lipcap.firmware_pipeline.config import PipelineConfig
from lipcap.host.oak_source import OakSource, parse_source
from lipcap.outputs import atomic_dir, is_recording

from .recording import write_metadata
from .sim_device import SimulatedDevice


def main_record(args: argparse.Namespace) -> int:
    with atomic_dir(args.out, looks_like_ours=is_recording) as out:
        return _record(args, out)


def _record(args: argparse.Namespace, out: Path) -> int:
    kind, where = parse_source(args.source)
    if args.format == "depthai":
        from .depthai_recording import record_oak_with_depthai, record_with_depthai

        if kind == "sim":
            n = record_with_depthai(where, out)
            print(f"recorded {n} frames with RecordVideo → {args.out}", file=sys.stderr)
        else:
            if not args.seconds:
                raise ConfigError("--source oak --format depthai needs --seconds")
            base = PipelineConfig.load(args.config) if args.config else PipelineConfig()
            record_oak_with_depthai(base, where, out, args.seconds)
            print(f"recorded {args.seconds:g} s from the OAK with RecordVideo → {args.out}", file=sys.stderr)
        return 0
    (out / "frames").mkdir(parents=True, exist_ok=True)
    if kind == "sim":
        source = SimulatedDevice(where, timing="recorded" if args.seconds else "fast")
    else:
        # Whole sensor frames, no crop: a recording keeps what the camera saw.
        base = PipelineConfig.load(args.config) if args.config else PipelineConfig()
        source = OakSource(PipelineConfig.full_frame(base.sensor_size, base.fps), where)
    n, t0 = 0, time.monotonic()
    with source, tqdm(unit="frame", file=sys.stderr, desc="record", disable=None) as bar:
        while not args.seconds or time.monotonic() - t0 < args.seconds:
            f = source.get(timeout=5.0)
            if f is None:
                break
            if f.image.ndim != 3:
                raise ConfigError("recordings hold colour frames; use a BGR888i pipeline")
            cv2.imwrite(str(out / "frames" / f"{n:06d}.png"), f.image)
            n += 1
            bar.update(1)
    if n == 0:
        raise ConfigError(f"{args.source}: no frame arrived; nothing recorded")
    write_metadata(out, source.fps, source.frame_size, source=source.name)
    print(f"recorded {n} frames → {args.out}", file=sys.stderr)
    return 0
