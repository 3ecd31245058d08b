"""Build the DepthAI graph around a source node, and describe a graph as text."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .config import PipelineConfig
from .dai_import import depthai


@dataclass
class Graph:
    """Handles of a built graph: the ImageManip node, its output (frames for the host) and, for a
    movable crop, the input queue its runtime configurations go to (None: a fixed crop)."""

    manip: Any
    out: Any
    config_in: Any = None


def _set_ops(cfg, config: PipelineConfig, roi: tuple[int, int, int, int]) -> None:
    """Crop ``roi`` (x, y, w, h), resize to ``config.output_size``, convert to its frame type."""
    dai = depthai()
    if tuple(roi) != (0, 0, *config.sensor_size):
        # depthai 3.12.0 on the host returns an all-zero image for a crop that is the whole
        # frame; no crop is the same thing and works.
        cfg.addCrop(*(int(v) for v in roi))
    cfg.setOutputSize(*config.output_size)
    cfg.setFrameType(getattr(dai.ImgFrame.Type, config.frame_type))


def crop_config(config: PipelineConfig, roi: tuple[int, int, int, int]):
    """A runtime ``dai.ImageManipConfig`` cropping ``roi`` instead of ``config.roi``: a whole
    configuration (a message replaces the node's configuration, it does not amend it)."""
    cfg = depthai().ImageManipConfig()
    _set_ops(cfg, config, roi)
    return cfg


def check_crop_origin(config: PipelineConfig, x: int, y: int) -> None:
    """Refuse a moved crop of ``config.roi``'s size at ``(x, y)`` that leaves the sensor frame or
    starts on an odd pixel (NV12's chroma is 2×2: the OAK's ImageManip crops on even pixels)."""
    r, (sw, sh) = config.roi, config.sensor_size
    if isinstance(x, bool) or isinstance(y, bool) or int(x) != x or int(y) != y:
        raise ValueError(f"a crop origin is two whole numbers, got ({x!r}, {y!r})")
    if x % 2 or y % 2 or not (0 <= x <= sw - r.w and 0 <= y <= sh - r.h):
        raise ValueError(f"a {r.w}x{r.h} crop of the {sw}x{sh} frame must start on even pixels within "
                         f"0..{sw - r.w} x 0..{sh - r.h}, got ({x}, {y})")


def crop_origin(msg) -> tuple[int, int]:
    """Where in the sensor frame the ImageManip's output ``msg`` (an ImgFrame) starts: its
    transformation's inverse at the output's pixel (0, 0), so a frame made before a runtime
    configuration arrived keeps the crop it was made with."""
    p = msg.getTransformation().invTransformPoint(depthai().Point2f(0.0, 0.0))
    return int(round(p.x)), int(round(p.y))


def build_graph(pipeline, source_output, config: PipelineConfig, run_on_host: bool,
                movable: bool = False) -> Graph:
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
    movable : bool
        Also open the ImageManip's configuration input (:attr:`Graph.config_in`): the crop can
        then be moved while the graph runs (:func:`crop_config`; ``--follow-roi``).
    """
    dai = depthai()
    manip = pipeline.create(dai.node.ImageManip)
    if run_on_host:
        manip.setRunOnHost(True)
    r = config.roi
    _set_ops(manip.initialConfig, config, (r.x, r.y, r.w, r.h))
    ow, oh = config.output_size
    # Room for 3 bytes per pixel plus row padding, so no output type can outgrow its buffer.
    manip.setMaxOutputFrameSize(2 * ow * oh * 3 + 65536)
    source_output.link(manip.inputImage)
    # Frames do not wait for a configuration: the initial one holds until one comes.
    return Graph(manip, manip.out, manip.inputConfig.createInputQueue() if movable else None)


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
