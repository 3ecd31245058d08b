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
import queue
import signal
import sys
import threading
import time


from lipcap.link.transport import Receiver

from .character import Character, default_character_path
from .output import FrameSink, draw_status, parse_size
from .pose import PoseFollower
from .scene import PuppetScene


class LiveState:
    """Messages from the reader thread, applied in the render loop."""

    def __init__(self, character: Character, url: str, baud: int) -> None:
        self.follower = PoseFollower(character)
        self._queue: queue.Queue = queue.Queue(maxsize=1000)
        self.receiver = Receiver(url, self._on_message, baudrate=baud,
                                 on_event=lambda k, d: print(f"lipcap display: link {k}: {d}", file=sys.stderr))
        self.shown = 0

    def _on_message(self, msg, t_ns) -> None:
        try:
            self._queue.put_nowait((msg, t_ns))
        except queue.Full:  # the renderer stalled: the newest messages matter, drop the oldest
            self._queue.get_nowait()
            self._queue.put_nowait((msg, t_ns))

    def step(self, now: float):
        """Apply every waiting message, advance the pose to ``now``; returns (pose, latest arrival ns)."""
        latest = None
        while True:
            try:
                msg, t_ns = self._queue.get_nowait()
            except queue.Empty:
                break
            self.follower.message(msg, now)
            latest = t_ns
        stats = self.receiver.decoder.stats
        self.follower.wrong_version(stats.bad_version if stats.frames == 0 else 0)
        pose = self.follower.update(now, self.receiver.connected.is_set(), stats.dropped + stats.seq_gaps)
        return pose, latest


def _stop_event() -> threading.Event:
    stop = threading.Event()

    def handler(signum, frame):
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    return stop


def run_headless(args, character, state: LiveState, stop: threading.Event) -> int:
    from .gl import Offscreen, headless_context

    size = parse_size(args.size)
    ctx = headless_context()
    scene = PuppetScene(ctx, character)
    target = Offscreen(ctx, size)
    sink = FrameSink(args.out, args.fps, size) if args.out else None
    log = open(args.log, "w") if args.log else None
    start = time.monotonic()
    frame = 0
    tick = threading.Event()
    try:
        while not stop.is_set():
            now = time.monotonic() - start
            if args.seconds and now >= args.seconds:
                break
            pose, _ = state.step(now)
            target.use()
            scene.draw(pose, size)
            st = state.follower.status
            if sink is not None:
                sink.write(draw_status(target.read(), st.line(), error=st.error is not None))
            if log is not None:
                log.write(json.dumps({"frame": frame, "t": round(now, 4), "seq": st.last_seq,
                                      "state": st.state, "pose": [round(float(v), 4) for v in pose]}) + "\n")
            frame += 1
            # Render at the display rate: wait for the next frame time.
            delay = start + frame / args.fps - time.monotonic()
            if delay > 0:
                tick.wait(delay)
    finally:
        if sink is not None:
            sink.close()
        if log is not None:
            log.close()
    print(f"lipcap display: {frame} frames; {state.follower.status.line()}", file=sys.stderr)
    return 0


def run_window(args, character, state: LiveState, stop: threading.Event) -> int:
    from .window import open_window

    return open_window(args, character, state, stop)


def main_display(args: argparse.Namespace) -> int:
    character = Character.load(args.character or default_character_path())
    state = LiveState(character, args.link, args.baud)
    stop = _stop_event()
    state.receiver.start()
    try:
        return (run_headless if args.headless else run_window)(args, character, state, stop)
    finally:
        state.receiver.stop()
