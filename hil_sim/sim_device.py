"""The simulated device: a recording replayed through the same DepthAI graph as the OAK.

A :class:`ReplayNode` (a ``dai.node.ThreadedHostNode``) plays a recording's
frames as ``ImgFrame`` (BGR888i, sequence number = frame index, timestamp on
``dai.Clock``) into :func:`lipcap.firmware_pipeline.graph.build_graph`, whose
ImageManip runs on the host inside ``dai.Pipeline(False)``. No device is ever
looked for.

Timing: ``"recorded"`` paces frames at the recording's fps like a live camera;
``"fast"`` sends them as fast as the graph takes them (tests, batch work).

Fault injection (:class:`Faults`, each a named option): dropped frames,
duplicated frames, timestamp jitter, a projector-light sweep (brightness and
colour), a coloured light band moving across the frame
(:class:`lipcap.hil_sim.synth.LightBand`), a stall of T seconds, and a
disconnect followed by a reconnect.

A damaged frame is skipped and reported by name in :attr:`SimulatedDevice.errors`;
the rest of the recording still plays. A recording made by DepthAI's
``RecordVideo`` (:mod:`.depthai_recording`) is replayed with ``dai.node.ReplayVideo``
into the same graph (faults are not injected there).
"""
from __future__ import annotations

import datetime
import math
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from lipcap.errors import ConfigError
from lipcap.firmware_pipeline.config import PipelineConfig
from lipcap.firmware_pipeline.dai_import import bgr_frame, depthai
from lipcap.firmware_pipeline.graph import build_graph, check_crop_origin, crop_config, crop_origin
from lipcap.host.frame_source import iter_frames

from .recording import open_recording
from .synth import LightBand, apply_light_band


CACHE_BYTES = 512 * 2**20  # decoded frames a looped replay keeps (512 MiB)
# A looped replay sends each lap the ImgFrame messages it built on the first one, renumbered and
# restamped, when a lap is at least this long: the graph's queues hold a few messages, so a
# message is long out of the ImageManip when it comes round again.
REUSE_MIN_LAP = 32
_IN_MESSAGE = np.zeros((0, 0, 3), np.uint8)  # a cached frame whose image only its ImgFrame holds
# Output types the host ImageManip of depthai 3.12.0 cannot make safely (found here: NV12 output
# corrupted the heap within 9 start/stop cycles under glibc's malloc checks; BGR888i, RGB888i and
# GRAY8 ran 120 cycles clean). Planar types are refused by PipelineConfig itself.
HOST_BROKEN_TYPES = ("NV12",)

@dataclass(frozen=True)
class Faults:
    """Named faults the simulated device injects (all off by default)."""

    drop_every: int = 0  # drop every k-th frame (k >= 2)
    duplicate_every: int = 0  # send every k-th frame twice
    jitter_ms: float = 0.0  # uniform timestamp jitter, ± ms
    light_sweep: float = 0.0  # projector light: gain 1 + a·sin, with a warm/cool colour swing
    light_period_s: float = 4.0  # period of the sweep in recording time
    light_cycles: float = 0.0  # sweep periods before the light is steady again (0: the whole run)
    light_band: float = 0.0  # coloured light band moving across the frame: largest mix towards its colour
    light_band_colour: str = "yellow"  # yellow, green or white (hil_sim.synth.BAND_COLOURS)
    light_band_period_s: float = 4.0  # time the band takes to cross the frame
    light_band_cycles: float = 0.0  # crossings before the band is gone (0: the whole run)
    stall_at: int = -1  # frame index before which the device stalls …
    stall_s: float = 0.0  # … for this long
    disconnect_at: int = -1  # frame index at which the device drops off …
    reconnect_after_s: float = 0.0  # … and comes back after this long
    seed: int = 0

    def __post_init__(self) -> None:
        if self.light_band:
            try:
                LightBand.seeded(self.light_band, self.light_band_colour, self.light_band_period_s, self.seed)
            except ValueError as exc:
                raise ConfigError(f"light band: {exc}") from None


@dataclass(frozen=True)
class DeviceFrame:
    """A frame as the host receives it: ``image`` (H, W, 3) uint8 BGR (or (H, W) for GRAY8),
    ``seq``, ``timestamp_s`` on the device/host steady clock, ``latency_s`` when read."""

    image: np.ndarray
    seq: int
    timestamp_s: float
    latency_s: float
    frame_type: str
    #: Where the graph's crop of this frame starts in the sensor frame, (x, y), for a movable crop
    #: (``movable_crop``); None: the configured crop.
    crop_origin: tuple[int, int] | None = None


def sweep_light(img: np.ndarray, t: float, amplitude: float, period_s: float = 4.0) -> np.ndarray:
    """``img`` (H, W, 3) uint8 BGR under the projector sweep at time ``t`` (s): gain
    ``1 + a·sin(2πt/P)`` with a warm/cool swing of half that amplitude, the same over the frame."""
    phase = 2 * math.pi * t / max(period_s, 1e-6)
    gain = 1.0 + amplitude * math.sin(phase)
    warm = 0.5 * amplitude * math.sin(phase + 1.0)
    bgr_gain = np.array([gain * (1 - warm), gain, gain * (1 + warm)], np.float32)
    return np.clip(img.astype(np.float32) * bgr_gain + 0.5, 0, 255).astype(np.uint8)


def _lighting(img: np.ndarray, k: int, fps: float, f: Faults) -> np.ndarray:
    t = k / fps
    if f.light_sweep and (not f.light_cycles or k < f.light_cycles * f.light_period_s * fps):
        img = sweep_light(img, t, f.light_sweep, f.light_period_s)
    if f.light_band and (not f.light_band_cycles or t < f.light_band_cycles * f.light_band_period_s):
        band = LightBand.seeded(f.light_band, f.light_band_colour, f.light_band_period_s, seed=f.seed)
        img = apply_light_band(img if img.ndim == 3 else np.repeat(img[..., None], 3, -1), band, t)
    return img


class SimulatedDevice:
    """Same contract as the OAK source: ``name``, ``frame_size``, ``fps``, ``online``,
    ``start()``, ``get(timeout)``, ``stop()``.

    Parameters
    ----------
    recording : path
        A recording folder (``hil_sim/RECORDING.md``), a folder of images or a video.
    config : PipelineConfig, optional
        Default: no crop, the recording's own frame size.
    timing : "recorded" or "fast"
    faults : Faults
    loop : bool
        Start over at the end (a long HIL run).
    play_fps : float, optional
        Play an image recording at this rate instead of its own (a 60 Hz camera
        from a 15 fps recording); timestamps follow the new rate.
    movable_crop : bool
        The crop can be moved while the graph runs (:meth:`move_crop`, as on an OAK); each frame
        then says where its crop started (:attr:`DeviceFrame.crop_origin`).
    """

    def __init__(self, recording, config: PipelineConfig | None = None, timing: str = "fast",
                 faults: Faults = Faults(), loop: bool = False, play_fps: float | None = None,
                 movable_crop: bool = False) -> None:
        if play_fps is not None and not (0 < play_fps <= 1000):
            raise ConfigError(f"play_fps must be in (0, 1000], got {play_fps}")
        if timing not in ("recorded", "fast"):
            raise ConfigError(f"timing must be 'recorded' or 'fast', got {timing!r}")
        path = Path(recording)
        fps, frames_path = 15.0, path
        self._depthai_files = None
        self._depthai_last_seq = None
        self._sent = self._received = 0  # frames into the graph, frames taken out of it
        self._last_replay_seq = -1
        size = None
        if (path / "recording.json").is_file():
            rec = open_recording(path)
            fps, frames_path = rec.fps, rec.frames_dir
            if "depthai" in rec.meta:  # RecordVideo output: replayed by ReplayVideo
                d = rec.meta["depthai"]
                self._depthai_files = (path / d["video"], path / d["metadata"])
                self._depthai_last_seq = d.get("last_seq")
                for f in self._depthai_files:
                    if not f.is_file():
                        raise ConfigError(f"{f}: missing file of the DepthAI recording")
                if faults != Faults():
                    raise ConfigError("fault injection works on image recordings, not on DepthAI "
                                      "RecordVideo recordings")
                size = tuple(rec.meta["frame_size"])
        self._frames_path = frames_path
        if size is None:
            first = next(f for f in iter_frames(frames_path) if f.image is not None)
            size = (first.image.shape[1], first.image.shape[0])
        self.config = config or PipelineConfig.full_frame(size, fps)
        if self.config.frame_type in HOST_BROKEN_TYPES:
            raise ConfigError(f"{self.config.frame_type} output is refused in the simulated graph: depthai 3.12.0's "
                              "host ImageManip damages the heap when it converts to NV12 (the process then crashes "
                              "later; scripts/repro_depthai_heap.py --frame-type NV12). Use BGR888i, RGB888i or "
                              "GRAY8; an OAK converts on the device")
        if size != tuple(self.config.sensor_size):
            raise ConfigError(f"the recording's frames are {size[0]}x{size[1]}, the pipeline's sensor size "
                              f"is {self.config.sensor_size[0]}x{self.config.sensor_size[1]}")
        if play_fps is not None and self._depthai_files is not None:
            raise ConfigError("a DepthAI RecordVideo recording replays at its recorded rate; "
                              "fps can be changed for image recordings only")
        self.name = f"sim:{path}"
        self.fps = float(play_fps or fps)
        self.frame_size = tuple(self.config.output_size)
        self.timing, self.faults, self.loop = timing, faults, loop
        self.movable_crop = movable_crop
        self._config_in = None
        self.errors: list[str] = []
        self.events: list[tuple[float, str]] = []
        self.finished = threading.Event()
        self._halt = threading.Event()
        self.online = threading.Event()
        self._pipeline = None
        self._queue = None
        self._dai = depthai()
        self._type_names: dict = {}  # ImgFrame.Type → its name (str() of a pybind enum is slow)

    # --- the replay node -------------------------------------------------------------------
    def _make_node(self, pipeline):
        dai = self._dai
        device = self

        class ReplayNode(dai.node.ThreadedHostNode):
            def __init__(self) -> None:
                super().__init__()
                self.out = self.createOutput()

            def run(self) -> None:
                try:
                    device._play(self)
                finally:  # however the replay ends, say so (get() and stop() wait on it)
                    device.finished.set()

        return pipeline.create(ReplayNode)

    def _play(self, node) -> None:
        dai, f = self._dai, self.faults
        rng = np.random.default_rng(f.seed)
        period = 1.0 / self.fps
        start = time.monotonic()
        sent = 0
        lap_base = 0  # a looped recording keeps counting frames, as a camera does
        stop = self._halt  # stop() sets it: every wait below ends at once
        self.online.set()
        # A looped replay decodes each file once: decoding is the simulator's own cost (an OAK does
        # not pay it) and was a fifth of a 120 Hz run's CPU. Kept while the frames fit in memory.
        cache: list | None = [] if self.loop else None
        # ... and, where a frame goes out as it is (no light fault, not duplicated), the message
        # too: copying the image into a new ImgFrame was ~40 % of this thread's CPU at 120 Hz.
        reusable = not (f.light_sweep or f.light_band or f.duplicate_every >= 2)
        messages: dict[int, Any] = {}
        laps = 0
        try:
            while True:
                lap_frames = 0
                reuse = reusable and laps > 0 and cache is not None and len(cache) >= REUSE_MIN_LAP
                if reuse and laps == 1:  # the messages hold the images now: the decoded copies can go
                    cache = [replace(fr, image=_IN_MESSAGE) if fr.index in messages else fr for fr in cache]
                frames = cache if (laps and cache is not None) else iter_frames(self._frames_path)
                for frame in frames:
                    if cache is not None and laps == 0:
                        cache.append(frame)
                        if 2 * len(cache) * (frame.image.nbytes if frame.image is not None else 0) > CACHE_BYTES:
                            cache = None  # too long a recording: decode every lap
                            messages.clear()
                    lap_frames = frame.index + 1
                    if stop.is_set() or not node.isRunning():
                        return
                    k = frame.index
                    if frame.image is None:
                        if lap_base == 0:  # named once, not on every lap of a looped replay
                            self.errors.append(f"frame {k} ({frame.name or 'video'}): {frame.error}")
                        continue
                    if k == f.stall_at and f.stall_s > 0:
                        self.events.append((time.monotonic(), f"stall {f.stall_s:g} s"))
                        stop.wait(f.stall_s)
                        start += f.stall_s
                    if k == f.disconnect_at:
                        self.online.clear()
                        self.events.append((time.monotonic(), "disconnected"))
                        stop.wait(f.reconnect_after_s)
                        start += f.reconnect_after_s
                        self.online.set()
                        self.events.append((time.monotonic(), "reconnected"))
                    if self.timing == "recorded":
                        delay = start + sent * period - time.monotonic()
                        if delay > 0:
                            stop.wait(delay)
                    sent += 1
                    if f.drop_every >= 2 and k % f.drop_every == f.drop_every - 1:
                        continue
                    img = _lighting(frame.image, k, self.fps, f) if (f.light_sweep or f.light_band) else frame.image
                    copies = 2 if f.duplicate_every >= 2 and k % f.duplicate_every == 0 else 1
                    for _ in range(copies):
                        ts = dai.Clock.now()
                        if f.jitter_ms:
                            ts += datetime.timedelta(milliseconds=float(rng.uniform(-f.jitter_ms, f.jitter_ms)))
                        msg = messages.get(k) if reuse else None
                        if msg is None:
                            msg = bgr_frame(img, lap_base + k, ts)
                            if reusable and cache is not None and laps == 0:
                                messages[k] = msg
                                if len(cache) > REUSE_MIN_LAP:  # will be reused: the message holds the image
                                    cache[-1] = replace(frame, image=_IN_MESSAGE)
                        else:
                            msg.setSequenceNum(lap_base + k)
                            msg.setTimestamp(ts)
                        self._sent += 1
                        node.out.send(msg)
                if not self.loop:
                    return
                lap_base += lap_frames
                laps += 1
        finally:
            self.finished.set()

    # --- the source contract ---------------------------------------------------------------
    def start(self, host_processing=None) -> "SimulatedDevice":
        """Build and start the graph. ``host_processing(pipeline, frames_output)``, if given,
        attaches host nodes behind the ImageManip (e.g. :func:`lipcap.host.graph_node.attach_extraction`)."""
        dai = self._dai
        self._sent = self._received = 0
        self.finished.clear()
        self._halt.clear()
        self._pipeline = dai.Pipeline(False)
        if self._depthai_files is not None:
            node = self._pipeline.create(dai.node.ReplayVideo)
            node.setReplayVideoFile(str(self._depthai_files[0]))
            node.setReplayMetadataFile(str(self._depthai_files[1]))
            node.setOutFrameType(dai.ImgFrame.Type.BGR888i)
            # ReplayVideo shuts the graph down when its file ends, dropping the frame still in the
            # ImageManip; looping keeps it running, and get() ends the replay at the wrap instead.
            node.setLoop(True)
            self._last_replay_seq = -1
            self.online.set()
        else:
            node = self._make_node(self._pipeline)
        graph = build_graph(self._pipeline, node.out, self.config, run_on_host=True, movable=self.movable_crop)
        self._config_in = graph.config_in
        if host_processing is not None:
            host_processing(self._pipeline, graph.out)
        self._queue = graph.out.createOutputQueue(maxSize=8, blocking=True)
        self._pipeline.start()
        return self

    @property
    def pipeline(self) -> Any:
        return self._pipeline

    def get(self, timeout: float = 2.0) -> DeviceFrame | None:
        """The next frame, or None when none came within ``timeout`` seconds or the
        recording has ended (``finished`` is set) and every frame has been taken."""
        deadline = time.monotonic() + timeout
        closed = self._dai.MessageQueue.QueueException  # raised once the graph has shut down
        msg = None
        try:
            while msg is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                msg = self._queue.get(datetime.timedelta(seconds=min(left, 0.05)))
                # Ended once the replay finished and every frame it sent has come out of the graph.
                if msg is None and self.finished.is_set() and self._received >= self._sent:
                    return None
        except closed:  # the graph has shut down
            self.finished.set()
            return None
        self._received += 1
        seq = msg.getSequenceNum()
        if self._depthai_files is not None and not self.loop:
            last = self._depthai_last_seq
            # ReplayVideo looped round (it renumbers on) or restarted: the recording has ended.
            if seq <= self._last_replay_seq or (last is not None and seq > last):
                self.finished.set()
                return None
            self._last_replay_seq = seq
        dai = self._dai
        ts = msg.getTimestamp()
        latency = (dai.Clock.now() - ts).total_seconds()
        dtype = msg.getType()
        ftype = self._type_names.get(dtype)
        if ftype is None:
            ftype = self._type_names[dtype] = str(dtype).split(".")[-1]
        image = msg.getCvFrame() if ftype != "GRAY8" else msg.getFrame()
        # The host keeps frames longer than depthai keeps its buffers: an array that is not its
        # own copy is copied (depthai 3.12.0's getCvFrame/getFrame already return copies).
        if not image.flags.owndata:
            image = image.copy()
        return DeviceFrame(image, seq, ts.total_seconds(), latency, ftype,
                           crop_origin(msg) if self._config_in is not None else None)

    def move_crop(self, x: int, y: int) -> None:
        """Crop the next frames at ``(x, y)`` (same size; even, inside the sensor frame), as a
        runtime ImageManip configuration: frames already in the graph keep their crop."""
        check_crop_origin(self.config, x, y)
        if self._config_in is None:
            raise ConfigError("this simulated device's crop is fixed: open it with movable_crop=True")
        r = self.config.roi
        self._config_in.send(crop_config(self.config, (x, y, r.w, r.h)))

    def stop(self) -> None:
        if self._pipeline is not None:
            # The replay node may be blocked sending into a full queue nobody reads any more;
            # depthai's stop() does not always free it and wait() then hangs. Ask it to end and
            # empty the queue until it has.
            self._halt.set()
            if self._depthai_files is None:
                deadline = time.monotonic() + 5.0
                while not self.finished.is_set() and time.monotonic() < deadline:
                    try:
                        self._queue.tryGet()
                    except self._dai.MessageQueue.QueueException:
                        break
                    self.finished.wait(0.01)
            self._pipeline.stop()
            self._pipeline.wait()
            self._pipeline = None
        if self.errors:
            self.events.append((time.monotonic(), f"{len(self.errors)} damaged frame(s) skipped"))

    def __enter__(self) -> "SimulatedDevice":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
