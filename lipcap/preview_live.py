"""The preview beside a live loop: the camera loop hands over views, a thread shows them.

The loop calls :meth:`LivePreview.offer` once per frame; that only stores the view (a lock held
for an assignment), so the loop never waits for the preview. The preview's own thread takes
the latest view at its own pace, composes it (:func:`lipcap.preview.compose_preview`) and shows
it on its output; views that arrive in between are dropped.

Outputs: :class:`PreviewVideo` (``--preview-out FILE.mp4``, one frame per tick of a fixed
rate: a stalled camera shows as a frozen picture of the right length) and
:class:`lipcap.preview_window.PreviewWindow` (``--preview``, a glfw window redrawn when a new
view arrives).
"""
from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from lipcap.errors import ConfigError

from .preview import PreviewView, compose_preview

PREVIEW_SIZE = (640, 480)


class PreviewVideo:
    """``--preview-out``: the preview as an mp4 at ``fps`` frames per second of wall time.

    Written beside ``path`` and renamed into place by ``close(ok=True)`` only (a crash or an
    error leaves no half video under the final name; an earlier file there stays as it was).
    """

    fixed_rate = True

    def __init__(self, path: str, fps: float, size: tuple[int, int] = PREVIEW_SIZE) -> None:
        if Path(path).suffix.lower() != ".mp4":
            raise ConfigError(f"--preview-out {path}: the preview is written as an .mp4 video; give FILE.mp4")
        self.path, self.fps, self.size = Path(path), float(fps), size
        self.sink = None
        self.frames = 0

    def open(self) -> None:
        from lipcap.puppet.output import FrameSink

        self.sink = FrameSink(str(self.path), self.fps, self.size)

    def show(self, image: np.ndarray, view: PreviewView) -> None:
        self.sink.write(image)
        self.frames += 1

    def poll(self) -> bool:
        return True

    def close(self, ok: bool) -> None:
        if self.sink is not None:
            self.sink.close() if ok else self.sink.abort()
            self.sink = None


class LivePreview:
    """A latest-only hand-off from a live loop to a preview output shown by its own thread.

    Parameters
    ----------
    output : PreviewVideo or PreviewWindow
        ``open()`` (in the preview thread; a failure is raised by :meth:`start`), ``show(image,
        view)``, ``poll()`` (False once the user closed it), ``close(ok)``; ``fixed_rate`` outputs
        get a frame every ``1 / output.fps`` s, the others when a new view arrives (at most
        ``max_fps``).
    prepare : callable, optional
        ``view -> view``, run in the preview thread before composing (enrolment adds the
        provisional contour there, off the camera loop).
    """

    def __init__(self, output, size: tuple[int, int] = PREVIEW_SIZE,
                 prepare: Callable[[PreviewView], PreviewView] | None = None, max_fps: float = 30.0) -> None:
        self.output, self.size, self.prepare, self.max_fps = output, size, prepare, max_fps
        self._lock = threading.Lock()
        self._new = threading.Event()
        self._view: PreviewView | None = None
        self._version = 0
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._commit = False
        self.composed = self.shown = self.skipped = 0
        self.closed_by_user = False

    # -- the camera loop's side -------------------------------------------------------------
    def offer(self, view: PreviewView) -> None:
        """Hand over the newest view; returns at once (an older view not yet shown is dropped)."""
        with self._lock:
            self._view = view
            self._version += 1
        self._new.set()

    def start(self, timeout: float = 20.0) -> LivePreview:
        """Start the preview thread and wait until its output is open.

        Raises
        ------
        LipcapError
            What the output raised while opening (no screen, a video that cannot be written).
        """
        self._thread = threading.Thread(target=self._run, name="lipcap-preview", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            self._stop.set()
            raise ConfigError(f"the preview did not open within {timeout:g} s")
        if self._error is not None:
            raise self._error
        return self

    def stop(self, ok: bool = True, timeout: float = 10.0) -> None:
        """Stop the thread; the output is finished (``ok``) or discarded."""
        self._commit = ok
        self._stop.set()
        self._new.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                print("lipcap: the preview did not stop within 10 s", file=sys.stderr)
        if self._error is not None and ok:
            raise self._error

    # -- the preview thread -----------------------------------------------------------------
    def _latest(self):
        with self._lock:
            self._new.clear()
            return self._view, self._version

    def _compose(self, view):
        if self.prepare is not None:
            view = self.prepare(view)
        self.composed += 1
        return compose_preview(view, self.size), view

    def _run(self) -> None:
        try:
            self.output.open()
        except BaseException as exc:  # noqa: BLE001 (handed to start()'s caller)
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            if getattr(self.output, "fixed_rate", False):
                self._run_fixed(1.0 / self.output.fps)
            else:
                self._run_on_new(1.0 / self.max_fps)
        except BaseException as exc:  # noqa: BLE001 (raised again by stop())
            self._error = exc
            print(f"lipcap: the preview stopped: {exc}", file=sys.stderr)
        finally:
            try:
                self.output.close(self._commit and self._error is None)
            except BaseException as exc:  # noqa: BLE001 (raised again by stop())
                self._error = self._error or exc

    def _run_fixed(self, period: float) -> None:
        shown_version, image, view, next_t = 0, None, None, None
        while not self._stop.is_set():
            if next_t is None:  # nothing yet: the video starts with the first view
                self._new.wait(0.5)
                if self._latest()[0] is None:
                    continue
                next_t = time.monotonic()
            else:
                self._stop.wait(max(0.0, next_t - time.monotonic()))
                if self._stop.is_set():
                    break
            v, version = self._latest()
            if version != shown_version:
                image, view = self._compose(v)
                shown_version = version
            self.output.show(image, view)
            self.shown += 1
            next_t += period
            late = time.monotonic() - next_t
            if late > period:  # fell behind (a slow encoder, a busy machine): skip ticks, stay live
                self.skipped += int(late / period)
                next_t += int(late / period) * period

    def _run_on_new(self, min_period: float) -> None:
        shown_version, last = 0, 0.0
        while not self._stop.is_set():
            self._new.wait(min_period)
            if not self.output.poll():
                self.closed_by_user = True
                print("lipcap: the preview window was closed; the run goes on (Ctrl-C stops it)",
                      file=sys.stderr)
                break
            v, version = self._latest()
            if v is None or version == shown_version:
                continue
            wait = last + min_period - time.monotonic()
            if wait > 0:
                self._stop.wait(wait)
                v, version = self._latest()  # the newest after the wait
            image, view = self._compose(v)
            shown_version = version
            self.output.show(image, view)
            self.shown += 1
            last = time.monotonic()


def open_preview(args, fps: float, prepare=None) -> LivePreview | None:
    """The preview the options ask for (``--preview``, ``--preview-out``), started; None if none.

    Raises
    ------
    DisplayError
        ``--preview`` without a screen (the message suggests ``--preview-out``).
    ConfigError
        Both options at once, or a ``--preview-out`` that is not an .mp4.
    """
    window, video = getattr(args, "preview", False), getattr(args, "preview_out", None)
    if window and video:
        raise ConfigError("--preview and --preview-out: choose one (a window, or a video without a screen)")
    if getattr(args, "preview_screenshot", None) and not window:
        raise ConfigError("--preview-screenshot saves a frame of the --preview window; give --preview too")
    if video:
        output = PreviewVideo(video, min(fps, 30.0))
    elif window:
        from .preview_window import PreviewWindow

        output = PreviewWindow(PREVIEW_SIZE, screenshot=getattr(args, "preview_screenshot", None))
    else:
        return None
    return LivePreview(output, prepare=prepare).start()
