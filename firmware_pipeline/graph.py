"""Build the DepthAI graph around a source node, and describe a graph as text."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .config import PipelineConfig
from .dai_import import depthai


@dataclass
class Graph:
    """Handles of a built graph: the ImageManip node and its output (frames for the host)."""

    manip: Any
    out: Any


def build_graph(pipeline, source_output, config: PipelineConfig, run_on_host: bool) -> Graph:
    """source → ImageManip (crop ``config.roi``, resize to ``output_size``, convert to
    ``frame_type``) in ``pipeline``.

    Parameters
    ----------
    pipeline : dai.Pipeline
        ``dai.Pipeline(False)`` for the simulator, a device pipeline on an OAK.
    source_output : dai.Node.Output
        Full sensor frames: ``dai.node.Camera.requestOutput(...)`` on hardware, the
        simulated device's output in the simulator.
    run_on_host : bool
        Run the ImageManip on the host (required without a device).
    """
    dai = depthai()
    manip = pipeline.create(dai.node.ImageManip)
    if run_on_host:
        manip.setRunOnHost(True)
    r = config.roi
    full = (r.x, r.y, r.w, r.h) == (0, 0, *config.sensor_size)
    if not full:
        # depthai 3.12.0 on the host returns an all-zero image for a crop that is the whole
        # frame; no crop is the same thing and works.
        manip.initialConfig.addCrop(r.x, r.y, r.w, r.h)
    manip.initialConfig.setOutputSize(*config.output_size)
    manip.initialConfig.setFrameType(getattr(dai.ImgFrame.Type, config.frame_type))
    ow, oh = config.output_size
    # Room for 3 bytes per pixel plus row padding, so no output type can outgrow its buffer.
    manip.setMaxOutputFrameSize(2 * ow * oh * 3 + 65536)
    source_output.link(manip.inputImage)
    return Graph(manip, manip.out)


def describe(pipeline, config: PipelineConfig, source_name: str) -> str:
    """Nodes, links, crop and frame types of a built (not started) pipeline, as text."""
    nodes = {n.id: n.getName() for n in pipeline.getAllNodes()}
    lines = ["nodes:"]
    for nid, name in sorted(nodes.items()):
        lines.append(f"  [{nid}] {name}")
    lines.append("links:")
    for c in pipeline.getConnections():
        lines.append(f"  {nodes.get(c.outputId, c.outputId)}.{c.outputName} -> "
                     f"{nodes.get(c.inputId, c.inputId)}.{c.inputName}")
    r = config.roi
    sw, sh = config.sensor_size
    lines += [
        f"source: {source_name} ({config.camera_socket} on a device), {sw}x{sh} @ {config.fps:g} fps",
        f"ImageManip: crop x={r.x} y={r.y} {r.w}x{r.h} -> resize {config.output_size[0]}x"
        f"{config.output_size[1]} -> {config.frame_type}",
    ]
    return "\n".join(lines)
