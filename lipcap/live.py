"""The live chain as a user runs it, without hardware: ``lipcap display`` and ``lipcap run``, two
processes joined by a virtual serial cable (two real ptys paced at the baud rate).

simulated device (DepthAI graph, ``dai.Pipeline(False)``) → ``lipcap run`` → pty → ``lipcap display``

:func:`run_chain` starts both, optionally samples their CPU time and memory from ``/proc``, and
collects what each wrote. ``lipcap demo``, ``lipcap bench e2e`` and the HIL tests all use it.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

from lipcap.errors import LipcapError
from lipcap.link.virtual_pair import VirtualSerialPair

# The files ``lipcap demo`` writes and a chain reads (calibration, lip model, mapping).
CALIB, LIP_MODEL, MAPPING = "calib.json", "lip_model.npz", "mapping.json"


class ChainError(LipcapError):
    """One of the chain's processes failed; the message holds the end of its stderr."""


@dataclass(frozen=True)
class ProcessSample:
    """CPU time (user + system, seconds) and resident memory (KiB) of a process at time ``t``."""

    t: float
    cpu_s: float
    rss_kib: int


def sample_process(pid: int) -> Optional[ProcessSample]:
    """Read ``/proc/PID``; None when the process has gone (or this is not Linux)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
    ticks = os.sysconf("SC_CLK_TCK")
    cpu = (int(fields[11]) + int(fields[12])) / ticks  # utime, stime
    rss = next((int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS:")), None)
    if rss is None:  # exiting (a zombie has no memory to report): no sample, not an RSS of 0
        return None
    return ProcessSample(time.monotonic(), cpu, rss)


@dataclass
class ChainOutput:
    """What both processes left: stderr text, ``run --out`` lines, the display's frame log, the
    drawn frames (PNG paths), ``run --stats`` and the /proc samples of each process."""

    run_stderr: str
    display_stderr: str
    run_lines: list
    display_log: list
    frames: list
    run_stats: Optional[dict]
    samples: dict = field(default_factory=dict)
    link_trace: Optional[list] = None  # the cable's chunks (VirtualSerialPair.trace) with trace_link


class ChainControl:
    """What a scenario (``run_chain(during=…)``) acts through: the cable, both processes, and
    waits on what has happened, read from the display's frame log as it is written.

    Scenarios wait for events (N poses drawn, a state shown), never for wall-clock times, so a
    slow or loaded machine runs the same scenario, only slower.
    """

    def __init__(self, pair: VirtualSerialPair, run: subprocess.Popen, display: subprocess.Popen,
                 display_log: Optional[Path], run_err: Path, display_err: Path) -> None:
        self.pair, self.run, self.display = pair, run, display
        self._log_path, self._errs = display_log, (run_err, display_err)
        self._log: list[dict] = []
        self._offset = 0
        self._partial = b""

    def display_log(self) -> list[dict]:
        """The display's frame log so far (complete lines only; the display flushes each)."""
        if self._log_path is None:
            raise ChainError("the display keeps a frame log only when it renders headless")
        try:
            with self._log_path.open("rb") as fh:
                fh.seek(self._offset)
                data = fh.read()
        except FileNotFoundError:
            return self._log
        self._offset += len(data)
        *lines, self._partial = (self._partial + data).split(b"\n")
        self._log.extend(json.loads(line) for line in lines if line.strip())
        return self._log

    def wait_display(self, what: str, predicate: Callable[[list], bool], timeout_s: float = 60.0) -> list:
        """Wait until ``predicate(display log so far)`` holds; returns the log.

        Raises
        ------
        ChainError
            Naming ``what`` if it has not happened in ``timeout_s``, or if either process exits
            first.
        """
        deadline = time.monotonic() + timeout_s
        tick = threading.Event()
        while True:
            log = self.display_log()
            if predicate(log):
                return log
            for name, proc, err in (("run", self.run, self._errs[0]), ("display", self.display, self._errs[1])):
                if proc.poll() is not None:
                    raise ChainError(f"waiting for {what}: lipcap {name} exited with {proc.returncode}:\n"
                                     f"{_tail(err)}")
            if time.monotonic() > deadline:
                seen = [e["state"] for e in log[-5:]]
                raise ChainError(f"{what} did not happen in {timeout_s:g} s (display drew {len(log)} frames, "
                                 f"last states {seen}):\n{_tail(self._errs[0])}")
            tick.wait(0.02)  # the log grows by a frame every few ms; poll it, bounded by the deadline

    def stop(self, which: str = "run") -> None:
        """SIGTERM to ``"run"`` or ``"display"`` (a display window closed): both stop cleanly on it."""
        proc = self.run if which == "run" else self.display
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)


def count_state(log: Sequence[dict], state: str, since: int = 0) -> int:
    """How many display frames from index ``since`` on showed ``state`` (e.g. ``"tracking"``)."""
    return sum(1 for e in log[since:] if e["state"] == state)


def _tail(path: Path, n: int = 2000) -> str:
    text = path.read_text(errors="replace") if path.exists() else ""
    return text[-n:]


def _json_lines(path: Path) -> list:
    if not path.exists():
        return []
    return [json.loads(s) for s in path.read_text().splitlines() if s.strip()]


def _cli() -> list[str]:
    return [sys.executable, "-m", "lipcap.cli"]


def run_chain(models: Path, workdir: Path, recording: str | os.PathLike, run_args: Sequence[str] = (),
              display_args: Sequence[str] = (), display_seconds: Optional[float] = None,
              headless: bool = True, baud: int = 115200,
              during: Optional[Callable[[ChainControl], None]] = None,
              sample_every_s: Optional[float] = None, timeout_s: float = 900.0,
              grace_s: float = 1.0, on_sample: Optional[Callable[[], None]] = None,
              until: str = "run", trace_link: bool = False,
              display_env: Optional[dict] = None) -> ChainOutput:
    """Run display + run over a virtual serial pair until the run ends.

    Parameters
    ----------
    models : folder with ``calib.json``, ``lip_model.npz`` and ``mapping.json``
    workdir : folder for both processes' outputs (``run.jsonl``, ``display.jsonl``, ``frames/``, stderr)
    recording : what the simulated device plays
    run_args, display_args : extra options for ``lipcap run`` / ``lipcap display``
    display_seconds : the display's ``--seconds``; None: it is stopped (SIGTERM) ``grace_s``
        after the run has ended, so it shows the run's "shutting down"
    headless : render offscreen (else a window opens: needs a screen)
    during : a scenario, called with a :class:`ChainControl` once both processes started: it
        waits on events (poses drawn, states shown), unplugs/replugs the cable, stops a process
    sample_every_s : sample both processes' CPU and RSS this often
    on_sample : called after each sample (a progress bar)
    until : ``"run"``: the chain ends when the run does (the display follows ``grace_s`` later);
        ``"display"``: when the display does (a window the user closes), and the run is then
        stopped with SIGTERM (it tells the display "shutting down", flushes and exits)
    trace_link : keep what the cable carried and when (:attr:`ChainOutput.link_trace`)
    display_env : variables set in the display's environment (e.g. ``LP_NUM_THREADS``)

    Raises
    ------
    ChainError
        If a process exits with an error or does not finish in ``timeout_s``.
    """
    if until not in ("run", "display"):
        raise ValueError(f"until must be 'run' or 'display', got {until!r}")
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    run_err, display_err = workdir / "run.stderr", workdir / "display.stderr"
    samples: dict[str, list[ProcessSample]] = {"run": [], "display": []}
    with VirtualSerialPair(baud, trace=trace_link) as pair, run_err.open("w") as run_fh, display_err.open("w") as disp_fh:
        display_cmd = [*_cli(), "display", "--link", pair.b_path, "--baud", str(baud), *display_args]
        if headless:
            display_cmd += ["--headless", "--log", str(workdir / "display.jsonl")]
        if display_seconds is not None:
            display_cmd += ["--seconds", str(display_seconds)]
        run_cmd = [*_cli(), "run", "--source", f"sim:{recording}", "--calib", str(models / CALIB),
                   "--model", str(models / LIP_MODEL), "--mapping", str(models / MAPPING),
                   "--link", pair.a_path, "--baud", str(baud), "--out", str(workdir / "run.jsonl"),
                   "--stats", str(workdir / "run_stats.json"), *run_args]
        # stderr goes to files: a long soak prints more than a pipe holds.
        env = None if not display_env else {**os.environ, **display_env}
        display = subprocess.Popen(display_cmd, stdin=subprocess.DEVNULL, stdout=disp_fh, stderr=disp_fh, env=env)
        run = subprocess.Popen(run_cmd, stdin=subprocess.DEVNULL, stdout=run_fh, stderr=run_fh)
        try:
            if during is not None:
                during(ChainControl(pair, run, display, workdir / "display.jsonl" if headless else None,
                                    run_err, display_err))
            first, second = (run, display) if until == "run" else (display, run)
            deadline = time.monotonic() + timeout_s
            while True:
                if sample_every_s:
                    for name, proc in (("run", run), ("display", display)):
                        s = sample_process(proc.pid)
                        if s is not None and proc.poll() is None:
                            samples[name].append(s)
                    if on_sample is not None:
                        on_sample()
                try:
                    first.wait(timeout=sample_every_s or max(1.0, deadline - time.monotonic()))
                    break
                except subprocess.TimeoutExpired:
                    if time.monotonic() > deadline:
                        raise ChainError(f"the chain did not finish in {timeout_s:g} s:\n{_tail(run_err)}")
            wait = grace_s
            if second is display and display_seconds is not None:
                wait = display_seconds + 60.0
            try:
                second.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                second.send_signal(signal.SIGTERM)  # both stop cleanly on it (video flushed, STATUS sent)
                second.wait(timeout=60.0)
        finally:
            for proc in (run, display):
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    if run.returncode != 0:
        raise ChainError(f"lipcap run exited with {run.returncode}:\n{_tail(run_err)}")
    if display.returncode != 0:
        raise ChainError(f"lipcap display exited with {display.returncode}:\n{_tail(display_err)}")
    stats_path = workdir / "run_stats.json"
    frames_dir = workdir / "frames"
    return ChainOutput(
        run_stderr=run_err.read_text(errors="replace"),
        display_stderr=display_err.read_text(errors="replace"),
        run_lines=_json_lines(workdir / "run.jsonl"),
        display_log=_json_lines(workdir / "display.jsonl"),
        frames=sorted(frames_dir.glob("*.png")) if frames_dir.is_dir() else [],
        run_stats=json.loads(stats_path.read_text()) if stats_path.exists() else None,
        samples=samples,
        link_trace=pair.trace,
    )


def drawn_frames(out: ChainOutput):
    """``(display log entry, frame path, run line)`` for each frame the display drew; the run line
    is None unless the frame shows a tracked pose.

    COEFFS messages are numbered by processed frame, one ``run --out`` line each, so the
    sequence number a frame shows indexes the run's lines (and through them the source frame).
    """
    for entry, path in zip(out.display_log, out.frames):
        seq = entry.get("seq")
        tracked = entry["state"] == "tracking" and seq is not None and seq < len(out.run_lines)
        yield entry, path, (out.run_lines[seq] if tracked else None)


def opening_pairs(out: ChainOutput, true_opening: Sequence[float]):
    """Rendered mouth opening (px, measured in each drawn frame) beside the true lip opening of the
    source frame it shows; two arrays of equal length."""
    import numpy as np

    from lipcap.puppet.measure import frame_opening_px

    pairs = [(frame_opening_px(path), true_opening[line["frame"] % len(true_opening)])
             for _, path, line in drawn_frames(out) if line is not None]
    arr = np.array(pairs, dtype=float).reshape(-1, 2)
    return arr[:, 0], arr[:, 1]
