"""The OAK source: a real Luxonis device, opened only when the user asks (``--source oak``
or ``oak:<device id or IP>``). Never used by the tests: creating a device broadcasts on
every network interface.

It builds the same graph as the simulator (:func:`lipcap.firmware_pipeline.graph.build_graph`)
around ``dai.node.Camera``; the ImageManip then runs on the OAK. It has the simulated
device's contract (``name``, ``frame_size``, ``fps``, ``online``, ``start()``,
``get(timeout)``, ``stop()``), and when the device drops off (XLink error, cable
pulled) ``get`` reports it, and :meth:`OakSource.get` retries opening with backoff
until the device is back, keeping the configuration.

NOT RUN ON HARDWARE in this project yet: no OAK was attached where it was written.
``scripts/oak_smoke.py`` is the check a user with a device runs first.
"""
from __future__ import annotations

import datetime
import logging
import threading
import time
from dataclasses import replace

import numpy as np

from lipcap.errors import LipcapError
from lipcap.firmware_pipeline.config import CropRoi, PipelineConfig
from lipcap.firmware_pipeline.dai_import import depthai
from lipcap.firmware_pipeline.graph import build_graph, check_crop_origin, crop_config, crop_origin
from lipcap.hil_sim.sim_device import DeviceFrame

log = logging.getLogger("lipcap.oak")


class DeviceLost(LipcapError):
    """The OAK went away (and did not come back within the retry budget)."""


def parse_source(text: str) -> tuple[str, str | None]:
    """``oak`` → ("oak", None); ``oak:1844301…`` or ``oak:192.168.1.44`` → ("oak", id);
    ``sim:REC`` → ("sim", REC)."""
    kind, _, rest = text.partition(":")
    if kind not in ("oak", "sim"):
        raise LipcapError(f"--source must be 'oak', 'oak:<device id or IP>' or 'sim:<recording>', got {text!r}")
    if kind == "sim" and not rest:
        raise LipcapError("--source sim:<recording folder or video>")
    return kind, rest or None


class OakSource:
    def __init__(self, config: PipelineConfig, device_id: str | None = None,
                 backoff: tuple[float, float] = (0.5, 8.0), give_up_s: float | None = None,
                 movable_crop: bool = False) -> None:
        self.config = config
        self.movable_crop = movable_crop
        self._config_in = None
        self.device_id = device_id
        self.name = f"oak:{device_id or 'first available'}"
        self.fps = config.fps
        self.frame_size = tuple(config.output_size)
        self.online = threading.Event()
        self._backoff, self._give_up_s = backoff, give_up_s
        self._dai = depthai()
        self._device = self._pipeline = self._queue = None

    def start(self) -> "OakSource":
        dai = self._dai
        # The only place lipcap looks for hardware, and only on request.
        self._device = dai.Device(dai.DeviceInfo(self.device_id)) if self.device_id else dai.Device()
        log.info("OAK opened: %s (%s)", self._device.getDeviceId(), self._device.getDeviceName())
        self._pipeline = dai.Pipeline(self._device)
        socket = getattr(dai.CameraBoardSocket, self.config.camera_socket)
        cam = self._pipeline.create(dai.node.Camera).build(socket)
        out = cam.requestOutput(tuple(self.config.sensor_size), dai.ImgFrame.Type.NV12, fps=self.config.fps)
        # A reopened device starts at the crop last asked for (self.config follows move_crop).
        graph = build_graph(self._pipeline, out, self.config, run_on_host=False, movable=self.movable_crop)
        self._config_in = graph.config_in
        self._queue = graph.out.createOutputQueue(maxSize=4, blocking=False)
        self._pipeline.start()
        self.online.set()
        log.info("OAK streaming %s %dx%d @ %g fps, ROI %s → %s", self.config.camera_socket,
                 *self.config.sensor_size, self.config.fps, self.config.roi, self.config.frame_type)
        return self

    def stop(self) -> None:
        self.online.clear()
        for closer in (lambda: self._pipeline.stop(), lambda: self._pipeline.wait(),
                       lambda: self._device.close()):
            try:
                closer()
            except Exception:  # noqa: BLE001 - a lost device fails to close; it is gone either way
                pass
        self._pipeline = self._device = self._queue = self._config_in = None

    def _reopen(self) -> None:
        self.stop()
        delay, t0 = self._backoff[0], time.monotonic()
        while True:
            try:
                self.start()
                log.warning("OAK back after %.1f s", time.monotonic() - t0)
                return
            except RuntimeError as exc:
                if self._give_up_s is not None and time.monotonic() - t0 > self._give_up_s:
                    raise DeviceLost(f"{self.name}: not back after {self._give_up_s:g} s ({exc})") from exc
                log.warning("OAK not available (%s); retrying in %.1f s", exc, delay)
                time.sleep(delay)  # waiting for hardware to come back, not synchronising with code
                delay = min(2 * delay, self._backoff[1])

    def get(self, timeout: float = 2.0) -> DeviceFrame | None:
        """The next frame; on a device error, report it, reopen with backoff, and return None."""
        dai = self._dai
        try:
            msg = self._queue.get(datetime.timedelta(seconds=timeout))
        # XLink errors surface as RuntimeError in depthai; a queue its stopped pipeline closed as
        # MessageQueue.QueueException (not a RuntimeError).
        except (RuntimeError, dai.MessageQueue.QueueException) as exc:
            log.error("OAK lost: %s", exc)
            self.online.clear()
            self._reopen()
            return None
        if msg is None:
            return None
        ts = msg.getTimestamp()
        ftype = str(msg.getType()).split(".")[-1]
        # Copy out of the message: the host keeps frames longer than depthai keeps its buffers.
        image = np.array(msg.getCvFrame() if ftype != "GRAY8" else msg.getFrame(), copy=True)
        return DeviceFrame(image, msg.getSequenceNum(), ts.total_seconds(),
                           (dai.Clock.now() - ts).total_seconds(), ftype,
                           crop_origin(msg) if self._config_in is not None else None)

    def move_crop(self, x: int, y: int) -> None:
        """Crop the next frames at ``(x, y)`` on the device (same size, even, inside the sensor
        frame); kept across a reconnect. NOT RUN ON HARDWARE: checked on the simulator's host
        ImageManip only."""
        check_crop_origin(self.config, x, y)
        if not self.movable_crop:
            raise LipcapError("this OAK source's crop is fixed: open it with movable_crop=True")
        r = self.config.roi
        self.config = replace(self.config, roi=CropRoi(int(x), int(y), r.w, r.h))
        if self._config_in is not None:
            try:
                self._config_in.send(crop_config(self.config, (x, y, r.w, r.h)))
            # The device went away (an XLink RuntimeError, or the closed queue's QueueException,
            # which derives from Exception only): the next get() reopens it, at this crop.
            except Exception as exc:  # noqa: BLE001
                log.warning("OAK: crop move not sent (%s); the reopened device starts at it", exc)

    def __enter__(self) -> "OakSource":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
