"""``lipcap bench sim``: the simulated device's throughput and added latency per frame."""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from lipcap.firmware_pipeline.config import CropRoi, PipelineConfig

from .sim_device import SimulatedDevice


def main_bench_sim(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.frames):
            img = cv2.GaussianBlur(rng.integers(0, 256, (400, 640, 3), dtype=np.uint8), (0, 0), 2)
            cv2.imwrite(str(Path(tmp) / f"{k:05d}.png"), img)
        print(f"lipcap bench sim — {args.frames} frames 640x400 → ROI 320x240, ImageManip on the host "
              f"in dai.Pipeline(False), timing 'fast'")
        for ftype in ("BGR888i", "GRAY8"):  # NV12: refused on the host (heap damage in depthai 3.12.0)
            cfg = PipelineConfig(sensor_size=(640, 400), roi=CropRoi(160, 80, 320, 240),
                                 output_size=(320, 240), frame_type=ftype)
            with SimulatedDevice(tmp, cfg) as dev:
                t0 = time.perf_counter()
                lat, n = [], 0
                while True:
                    f = dev.get(5.0)
                    if f is None:
                        break
                    lat.append(f.latency_s * 1e3)
                    n += 1
                dt = time.perf_counter() - t0
            print(f"  {ftype}: {n / dt:6.1f} frames/s (decode of PNG files included); latency from the "
                  f"frame's timestamp to the host: median {np.median(lat):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms")
    return 0
