"""The host's processing as a node of the DepthAI graph.

:func:`attach_extraction` links an :class:`~lipcap.host.extract.Extractor` behind the
graph's ImageManip as a ``dai.node.ThreadedHostNode``, so the DepthAI graph is the
backbone on the device and in the simulator alike: frames arrive already cropped
(``roi_applied``), each result goes to ``on_result(seq, timestamp_s, extraction)``.
"""
from __future__ import annotations

from typing import Callable

from lipcap.firmware_pipeline.dai_import import depthai

from .extract import Extraction, Extractor

ResultCallback = Callable[[int, float, Extraction], None]


def attach_extraction(pipeline, frames_output, extractor: Extractor, on_result: ResultCallback):
    """Create the extraction node in ``pipeline``, fed by ``frames_output`` (BGR888i ROI frames)."""
    dai = depthai()
    closed = dai.MessageQueue.QueueException

    class LipExtraction(dai.node.ThreadedHostNode):
        def __init__(self) -> None:
            super().__init__()
            self.input = self.createInput()

        def run(self) -> None:
            while self.isRunning():
                try:
                    msg = self.input.get()  # blocks; raises once the pipeline stops
                except closed:
                    return
                if msg is None:
                    continue
                t = msg.getTimestamp().total_seconds()
                result = extractor(msg.getCvFrame(), roi_applied=True, t=t)
                on_result(msg.getSequenceNum(), t, result)

    node = pipeline.create(LipExtraction)
    frames_output.link(node.input)
    return node
