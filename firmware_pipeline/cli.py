"""``lipcap pipeline show``: the graph built without a device (a dry run)."""
from __future__ import annotations

import argparse

from lipcap.errors import ConfigError

from .config import PipelineConfig
from .dai_import import depthai
from .graph import build_graph, describe


def main_show(args: argparse.Namespace) -> int:
    if args.calib and args.config:
        raise ConfigError("give --calib (the graph a run builds) or --config, not both")
    if args.calib:
        from lipcap.host.calib import LipCalibration
        from lipcap.host.run import device_config

        config = device_config(LipCalibration.load(args.calib))
        print(f"the graph 'lipcap run --calib {args.calib}' builds (the same on an OAK and in the simulator):")
    else:
        config = PipelineConfig.load(args.config) if args.config else PipelineConfig()
    dai = depthai()
    # dai.Pipeline(False) has no device, so no Camera node can exist in it: a host node
    # stands in for the camera's output, which is what the simulator feeds too.

    class CameraStandIn(dai.node.ThreadedHostNode):
        def __init__(self) -> None:
            super().__init__()
            self.out = self.createOutput()

        def run(self) -> None:
            pass

    with dai.Pipeline(False) as pipeline:  # never started; the context manager releases it cleanly
        src = pipeline.create(CameraStandIn)
        build_graph(pipeline, src.out, config, run_on_host=True)
        print(describe(pipeline, config, "CameraStandIn (dai.node.Camera on an OAK)"))
    print("on an OAK: Camera.build(socket).requestOutput(sensor_size, NV12, fps) feeds the ImageManip, "
          "which then runs on the device")
    return 0
