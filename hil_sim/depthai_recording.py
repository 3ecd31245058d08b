"""DepthAI's own recording format: ``RecordVideo`` writes raw frames to ``video.avi`` plus
their metadata (sequence numbers, timestamps) to ``video.mcap``; ``ReplayVideo`` plays them.

A lipcap recording folder holding such a pair names it in ``recording.json``::

    "depthai": {"video": "video.avi", "metadata": "video.mcap"}

and the simulated device then replays it with ``dai.node.ReplayVideo`` instead of
reading image files.
"""
from __future__ import annotations

import threading
from pathlib import Path


from lipcap.errors import ConfigError
from lipcap.firmware_pipeline.dai_import import bgr_frame, depthai
from lipcap.host.frame_source import iter_frames

from .recording import open_recording, write_metadata

VIDEO, METADATA = "video.avi", "video.mcap"


def record_with_depthai(source: str | Path, out: str | Path, fps: float | None = None) -> int:
    """Write the frames of ``source`` (a recording folder, image folder or video) as a DepthAI
    recording (RecordVideo in ``dai.Pipeline(False)``) in the folder ``out``. Returns the frame count."""
    dai = depthai()
    source, out = Path(source), Path(out)
    frames_path = source
    if (source / "recording.json").is_file():
        rec = open_recording(source)
        frames_path, fps = rec.frames_dir, fps or rec.fps
    fps = fps or 15.0
    out.mkdir(parents=True, exist_ok=True)
    done = threading.Event()
    count = {"n": 0, "size": None, "last_seq": -1}

    class Frames(dai.node.ThreadedHostNode):
        def __init__(self) -> None:
            super().__init__()
            self.out = self.createOutput()

        def run(self) -> None:
            try:
                for f in iter_frames(frames_path):
                    if f.image is None:
                        continue
                    msg = bgr_frame(f.image, f.index)
                    self.out.send(msg)
                    count["n"] += 1
                    count["last_seq"] = f.index
                    count["size"] = (f.image.shape[1], f.image.shape[0])
            finally:
                done.set()

    with dai.Pipeline(False) as p:
        src = p.create(Frames)
        rec_node = p.create(dai.node.RecordVideo)
        rec_node.setFps(int(round(fps)))  # RecordVideo takes whole frames per second
        rec_node.setRecordVideoFile(str(out / VIDEO))
        rec_node.setRecordMetadataFile(str(out / METADATA))
        src.out.link(rec_node.input)
        p.start()
        if not done.wait(120.0):
            raise ConfigError(f"{source}: the recording node did not finish within 120 s")
        # RecordVideo drains its input before the pipeline stops.
        threading.Event().wait(0.5)
        p.stop()
        p.wait()
    if not count["n"]:
        raise ConfigError(f"{source}: no readable frames to record")
    write_metadata(out, fps, count["size"], source=f"depthai RecordVideo of {source}",
                   depthai={"video": VIDEO, "metadata": METADATA, "frames": count["n"],
                            "last_seq": count["last_seq"]})
    return count["n"]


def record_oak_with_depthai(config, device_id: str | None, out: str | Path, seconds: float) -> None:
    """Record an OAK's whole sensor frames with RecordVideo (on request only: opens hardware).

    NOT RUN ON HARDWARE in this project (no OAK was attached); the simulated path above is tested.
    """
    dai = depthai()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    device = dai.Device(dai.DeviceInfo(device_id)) if device_id else dai.Device()
    with dai.Pipeline(device) as p:
        cam = p.create(dai.node.Camera).build(getattr(dai.CameraBoardSocket, config.camera_socket))
        frames = cam.requestOutput(tuple(config.sensor_size), dai.ImgFrame.Type.NV12, fps=config.fps)
        rec_node = p.create(dai.node.RecordVideo)
        rec_node.setFps(int(round(config.fps)))
        rec_node.setRecordVideoFile(str(out / VIDEO))
        rec_node.setRecordMetadataFile(str(out / METADATA))
        frames.link(rec_node.input)
        p.start()
        threading.Event().wait(seconds)  # recording length, not synchronisation
        p.stop()
        p.wait()
    write_metadata(out, config.fps, config.sensor_size, source=f"oak:{device_id or 'first available'}",
                   depthai={"video": VIDEO, "metadata": METADATA})
