"""Reproduce the heap corruption seen with depthai 3.12.0's host ImageManip (see README, "The
device side"): start, drain and stop the simulated device's graph over and over, cropping the ROI
in the graph as ``lipcap run --source sim:`` does.

    LD_PRELOAD=/lib/x86_64-linux-gnu/libc_malloc_debug.so.0 MALLOC_CHECK_=3 \\
        .venv/bin/python scripts/repro_depthai_heap.py --cycles 200 [--no-crop]

Seen here: with ``--frame-type NV12`` glibc aborts within about 10 cycles (the reason the simulator
refuses NV12); with BGR888i once in about 500 cropped cycles (two or three of these beside
``stress-ng --cpu 2``), "corrupted double-linked list" at a later allocation; none in 120 cycles each
for GRAY8 and RGB888i. No device is looked for (``dai.Pipeline(False)``).
"""
from __future__ import annotations

import argparse
import faulthandler
import os

os.environ.setdefault("DEPTHAI_TELEMETRY", "0")
os.environ.setdefault("DEPTHAI_INSTALL_SIGNAL_HANDLER", "0")  # end at once, do not deadlock

from lipcap.firmware_pipeline.config import PipelineConfig  # noqa: E402
from lipcap.hil_sim.recording import bundled_recording  # noqa: E402
from lipcap.hil_sim import sim_device  # noqa: E402
from lipcap.hil_sim.sim_device import SimulatedDevice  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cycles", type=int, default=200)
    p.add_argument("--no-crop", action="store_true", help="whole frames through the ImageManip")
    p.add_argument("--frame-type", default="BGR888i", help="ImageManip output type (NV12: see below)")
    args = p.parse_args()
    faulthandler.enable()
    crop = (0, 0, 320, 240) if args.no_crop else (66, 78, 192, 102)
    config = PipelineConfig.cropping((320, 240), crop, frame_type=args.frame_type)
    if args.frame_type in sim_device.HOST_BROKEN_TYPES:
        sim_device.HOST_BROKEN_TYPES = ()  # the simulator refuses it; this script is here to show why
    for i in range(args.cycles):
        with SimulatedDevice(bundled_recording(), config, timing="fast") as dev:
            n = 0
            while dev.get(timeout=5) is not None:
                n += 1
        print(f"cycle {i}: {n} frames", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
