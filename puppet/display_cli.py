"""``lipcap display``: the lab monitor. Reads the link, animates the character, shows status.

Headless (``--headless``) renders offscreen at ``--fps`` and writes the frames
to ``--out`` (a folder of PNGs or an .mp4); windowed opens a glfw window
(fullscreen with ``--fullscreen``, Esc or closing it quits). Both stop on
Ctrl-C / SIGTERM, after ``--seconds`` if given, and keep running through bad
bytes and reconnects (the link's receiver reopens the port by itself).
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import sys
import threading
import time

from lipcap.errors import ConfigError
from lipcap.histogram import DurationHistogram
from lipcap.link.codec import COEFFS, FLAG_FOUND
from lipcap.link.transport import Receiver

from .character import Character, default_character_path
from .output import FrameSink, draw_status, parse_size
from .pose import PoseFollower
from .scene import PuppetScene


class LiveState:
    """Messages from the reader thread, applied in the render loop."""

    def __init__(self, character: Character, url: str, baud: int, hold_s: float = 0.5,
                 ease_s: float = 0.25, read_in_loop: bool = False) -> None:
        self.follower = PoseFollower(character, hold_s=hold_s, signal_timeout_s=hold_s, ease_tau_s=ease_s)
        self._queue: queue.Queue = queue.Queue(maxsize=1000)
        # read_in_loop: the render loop reads a device/pty link itself (wait(), step()), one wake-up
        # per pose instead of two (see Receiver's in_caller)
        self.receiver = Receiver(url, self._on_message, baudrate=baud, in_caller=read_in_loop,
                                 on_event=lambda k, d: print(f"lipcap display: link {k}: {d}", file=sys.stderr))
        self.shown = 0
        self.arrived = threading.Event()  # set on each message: a low-latency loop renders at once
        self.capture_us: int | None = None  # capture timestamp of the newest pose applied by step()
        self.received_ns: int | None = None  # when the reader decoded that pose (monotonic ns)
        self.last_pose_s: float | None = None  # step()'s ``now`` when it last applied a found pose

    def _on_message(self, msg, t_ns) -> None:
        try:
            self._queue.put_nowait((msg, t_ns))
        except queue.Full:  # the renderer stalled: the newest messages matter, drop the oldest
            self._queue.get_nowait()
            self._queue.put_nowait((msg, t_ns))
        self.arrived.set()

    def wait(self, timeout: float) -> None:
        """Until a message arrives (or ``timeout`` seconds): a low-latency loop draws then."""
        deadline = time.monotonic() + timeout
        if self.receiver.caller_reads:
            got = self.receiver.poll(timeout)
            for msg, t_ns in got:
                self._on_message(msg, t_ns)
            if got:
                return
        left = deadline - time.monotonic()
        if left > 0:  # the thread reads, or the port went (the thread reopens it): wait out the rest
            self.arrived.wait(left)

    def step(self, now: float):
        """Apply every waiting message, advance the pose to ``now``; returns (pose, latest arrival ns).
        ``capture_us`` is then the newest COEFFS capture timestamp applied (None if none)."""
        self.receiver.check_not_taken()  # another display holds the port: end, do not split its bytes
        for msg, t_ns in self.receiver.poll(0.0):  # what came since (when this loop reads the port)
            self._on_message(msg, t_ns)
        latest = None
        self.capture_us = self.received_ns = None
        self.arrived.clear()
        while True:
            try:
                msg, t_ns = self._queue.get_nowait()
            except queue.Empty:
                break
            self.follower.message(msg, now)
            latest = t_ns
            if msg.type == COEFFS:
                self.capture_us, self.received_ns = msg.timestamp_us, t_ns
                if msg.flags & FLAG_FOUND:
                    self.last_pose_s = now
        stats = self.receiver.decoder.stats
        self.follower.wrong_version(stats.bad_version if stats.frames == 0 else 0)
        pose = self.follower.update(now, self.receiver.connected.is_set(), stats.dropped + stats.seq_gaps)
        return pose, latest


def _loop_as_before() -> bool:
    return os.environ.get("LIPCAP_DISPLAY_LOOP") == "before"


def message_wait_s(state: LiveState, now: float, fps: float, hold_s: float, recording: bool) -> float:
    """How long a message-paced loop waits for the next message before drawing anyway: a frame
    period (easing, "no signal", a recorded status line), except while tracking with nothing
    recorded: the picture then changes only with the next message, or when the pose is due to be
    held (``hold_s`` after the last found pose). Redrawing the same pose at --fps in between cost
    CPU and, when a pose arrived during such a draw, delayed it (1 frame in 5 at 60 Hz)."""
    period = 1.0 / fps
    st = state.follower.status
    if (recording or st.state != "tracking" or st.error is not None or state.last_pose_s is None
            or _loop_as_before()):
        return period
    return max(period, min(state.last_pose_s + hold_s - now, hold_s))


def _stop_event() -> threading.Event:
    stop = threading.Event()

    def handler(signum, frame):
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    return stop


def software_gl_in_caller() -> None:
    """Have Mesa's software rasteriser (llvmpipe) draw in the display's own thread, unless the
    environment already says otherwise (``LP_NUM_THREADS``; other drivers ignore it). Handing each
    small frame to llvmpipe's raster threads (one per CPU) and waking them costs more than they
    gain here, and on a loaded machine each hand-over can wait for a core: at 320x240 on the 2
    loaded cores, draw + finish took p50 0.75-0.8 / p99 0.9-1.3 ms in the caller against
    0.9-1.1 / 3.4-8.7 ms threaded (p50 1.7-1.8 vs 2.0 ms at 640x480). Call before the context."""
    os.environ.setdefault("LP_NUM_THREADS", "0")


def run_headless(args, character, state: LiveState, stop: threading.Event) -> int:
    from .gl import Offscreen, headless_context, msaa_samples

    software_gl_in_caller()

    size = parse_size(args.size)
    if args.pace == "message" and args.out and str(args.out).endswith(".mp4"):
        raise ConfigError("--pace message draws at irregular times; write PNG frames (--out FOLDER) "
                          "or use --pace fixed for a video")
    ctx = headless_context()
    scene = PuppetScene(ctx, character)
    target = Offscreen(ctx, size, samples=msaa_samples(args.msaa, headless=True))
    sink = FrameSink(args.out, args.fps, size) if args.out else None
    log = open(args.log, "w", buffering=1) if args.log else None  # line-buffered: read while it runs
    start = time.monotonic()
    frame = 0
    latency = DurationHistogram()  # constant memory: a display runs for hours
    tick = threading.Event()
    try:
        while not stop.is_set():
            now = time.monotonic() - start
            if args.seconds and now >= args.seconds:
                break
            woke_us = time.monotonic_ns() // 1000
            pose, _ = state.step(now)
            target.use()
            scene.draw(pose, size)
            st = state.follower.status
            # The frame's pixels exist now: read back when they are written, else only waited for.
            pixels = target.read() if sink is not None else target.finish()
            drawn_us = time.monotonic_ns() // 1000
            entry = {"frame": frame, "t": round(now, 4), "drawn_us": drawn_us, "seq": st.last_seq,
                     "state": st.state, "pose": [round(float(v), 4) for v in pose]}
            if state.capture_us is not None:  # capture (camera timestamp) → pixels, same steady clock
                entry["latency_ms"] = round((drawn_us - state.capture_us) / 1e3, 3)
                # where the time went: the reader decoded it, the loop woke to draw it (same clock)
                entry.update(capture_us=state.capture_us, received_us=state.received_ns // 1000, woke_us=woke_us)
                latency.add(entry["latency_ms"])
            if sink is not None:
                sink.write(draw_status(pixels, st.line(), error=st.error is not None))
            if log is not None:
                log.write(json.dumps(entry) + "\n")
            frame += 1
            if args.pace == "message":
                # Draw as soon as a pose arrives, else at --fps (easing, "no signal").
                state.wait(message_wait_s(state, time.monotonic() - start, args.fps, args.hold, sink is not None))
            else:
                # Render at the display rate: wait for the next frame time.
                delay = start + frame / args.fps - time.monotonic()
                if delay > 0:
                    tick.wait(delay)
    except BaseException:
        if sink is not None:
            sink.abort()  # an earlier video or folder at --out stays as it was
        raise
    finally:
        if log is not None:
            log.close()
    if sink is not None:
        sink.close()
    lat = ""
    if len(latency):
        lat = (f"; capture→pixels p50 {latency.percentile(50):.1f} ms, p99 {latency.percentile(99):.1f} ms, "
               f"max {latency.max:.1f} ms over {len(latency)} new poses")
    print(f"lipcap display: {frame} frames{lat}; {state.follower.status.line()}", file=sys.stderr)
    return 0


def run_window(args, character, state: LiveState, stop: threading.Event) -> int:
    from .window import open_window

    return open_window(args, character, state, stop)


def main_display(args: argparse.Namespace) -> int:
    character = Character.load(args.character or default_character_path())
    # LIPCAP_DISPLAY_LOOP=before: a reader thread and a redraw at --fps, as before (for lipcap
    # bench e2e --compare)
    in_loop = args.headless and args.pace == "message" and not _loop_as_before()
    state = LiveState(character, args.link, args.baud, hold_s=args.hold, ease_s=args.ease, read_in_loop=in_loop)
    stop = _stop_event()
    state.receiver.start()
    try:
        return (run_headless if args.headless else run_window)(args, character, state, stop)
    finally:
        state.receiver.stop()
