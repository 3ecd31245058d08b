"""``lipcap run``: source → extraction → shape model → temporal filter → mapping → link, at camera rate.

The source is the simulated device (``sim:RECORDING``, paced like a camera) or an OAK
(``oak`` / ``oak:<id or IP>``, the only case that looks for hardware). With ``--link``
the run sends HELLO, then one COEFFS per frame with lips (flags: found / held) and a
"no lips" STATUS when they are lost; on Ctrl-C / SIGTERM it sends "shutting down",
flushes and closes. Statistics go to stderr every few seconds.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

from lipcap.errors import ConfigError, LipcapError
from lipcap.firmware_pipeline.config import PipelineConfig
from lipcap.histogram import DurationHistogram
from lipcap.link.codec import (FLAG_FOUND, FLAG_HELD, STATUS_NO_LIPS, STATUS_SHUTDOWN, coeffs, hello,
                               status)
from lipcap.outputs import PendingFile
from lipcap.preview import PreviewView
from lipcap.preview_live import open_preview
from lipcap.versioned_json import atomic_write

from .calib import LipCalibration, Roi
from .extract import Extractor
from .mapping import Mapping
from .oak_source import OakSource, parse_source
from .roi_follow import RoiFollower
from .run_osc import RunOsc, load_expressions
from .shape_model import LipShapeModel
from .temporal import CoefficientTracker, parse_tracker_options


class StageTimes:
    """Per-stage durations (ms), reported as p50/p99 (constant memory over any run length)."""

    def __init__(self) -> None:
        self.t: dict[str, DurationHistogram] = defaultdict(DurationHistogram)

    def add(self, name: str, seconds: float) -> None:
        self.t[name].add(seconds * 1e3)

    def line(self) -> str:
        return ", ".join(f"{k} {v.percentile(50):.2f}/{v.percentile(99):.2f}" for k, v in self.t.items() if len(v))


def device_config(calib: LipCalibration, fps: float = 15.0) -> PipelineConfig:
    """The graph a run builds from a calibration: the whole frame in, the calibration's ROI
    cropped by the ImageManip (on the OAK, or on the host in the simulator), BGR out.

    Raises
    ------
    ConfigError
        For an ROI the ImageManip cannot crop (odd origin: calibrations from before lipcap kept
        the ROI even).
    """
    r = calib.roi
    try:
        return PipelineConfig.cropping(calib.frame_size, (r.x, r.y, r.w, r.h), fps)
    except ValueError as exc:
        raise ConfigError(f"the calibration's ROI cannot be cropped by the ImageManip ({exc}); recalibrate "
                          "(lipcap calibrate thresholds keeps the ROI even)") from None


#: Frames after which a crop move no frame has shown yet is sent again (the graph's queues hold far
#: fewer; a move sent while the device was gone is otherwise lost).
RESEND_AFTER_FRAMES = 30


def _open_source(text: str, calib: LipCalibration, fast: bool, faults=None, play_fps=None, loop=False,
                 movable_crop: bool = False):
    """The source, and where its ROI is cropped: ``"graph"`` (the ImageManip, on the OAK or, in the
    simulator, on the host) or, with ``movable_crop`` (``--follow-roi``), ``"graph, followed"``:
    the same ImageManip, its crop moved by runtime configurations."""
    kind, where = parse_source(text)
    crop = "graph, followed" if movable_crop else "graph"
    if kind == "sim":
        from lipcap.hil_sim.recording import open_recording
        from lipcap.hil_sim.sim_device import Faults, SimulatedDevice

        fps = open_recording(where).fps if (Path(where) / "recording.json").is_file() else 15.0
        config = device_config(calib, min(fps, 240.0))  # the graph the OAK runs, on the host
        device = SimulatedDevice(where, config, timing="fast" if fast else "recorded", faults=faults or Faults(),
                                 loop=loop, play_fps=play_fps, movable_crop=movable_crop)
        return device, crop
    if faults is not None or play_fps is not None or loop:
        raise ConfigError("fault injection (--drop-every, --stall-at, …), --sim-fps and --loop are for "
                          "sim: sources only")
    return OakSource(device_config(calib), where, movable_crop=movable_crop), crop


def _pct(hist: DurationHistogram, q):
    return round(hist.percentile(q), 3) if len(hist) else None


def run_summary(n, found, at_edge, dropped, light_limited, elapsed_s, source, tracker, stages, e2e) -> dict:
    """What ``--stats`` writes at the end of a run: counts, rates, per-stage and end-to-end times."""
    return {
        "format": "lipcap.run-stats", "version": 1,
        "source": source.name, "source_fps": source.fps, "frames": n, "lips_found": found,
        "lips_at_roi_edge": at_edge,
        "dropped": dropped, "outliers_held": tracker.outliers, "poses_clipped": tracker.clamped,
        "light_beyond_calibration": light_limited,
        "seconds": round(elapsed_s, 3), "processed_fps": round(n / elapsed_s, 2),
        "stage_ms": {k: {"p50": _pct(v, 50), "p99": _pct(v, 99)} for k, v in stages.t.items()},
        "capture_to_sent_ms": {"p50": _pct(e2e, 50), "p99": _pct(e2e, 99), "max": _pct(e2e, 100)},
        "damaged_input": list(getattr(source, "errors", [])),
    }


def pose_message(seq: int, timestamp_us: int, alpha, character, flags: int, lip: bool = False,
                 compact: bool = True):
    """The COEFFS a frame's pose goes as: the character's coefficients (without a mapping, the lip
    coefficients stand in for them), followed by the lip coefficients only with ``lip`` (the
    display draws the character's); ``compact``: COEFFS16 where the values fit (docs/protocol.md)."""
    if character is None:
        return coeffs(seq, timestamp_us, alpha, (), flags, compact=compact)
    return coeffs(seq, timestamp_us, character, alpha if lip else (), flags, compact=compact)


def main_run(args: argparse.Namespace) -> int:
    import cv2

    from lipcap.profile import apply_profile

    # OpenCV's pool threads spin (sched_yield) after each parallel call; on a ~200x100 ROI they
    # gain nothing and cost ~0.3 ms of CPU per frame (a tenth of a 120 Hz run).
    cv2.setNumThreads(1)
    apply_profile(args, required=("calib", "model"))
    calib = LipCalibration.load(args.calib)
    model = LipShapeModel.load(args.model)
    mapping = Mapping.load(args.mapping) if args.mapping else None
    if mapping is not None and mapping.n_lip != model.n_components:
        raise ConfigError(f"{args.mapping} maps {mapping.n_lip} lip coefficients, {args.model} has "
                          f"{model.n_components}")
    if mapping is not None and mapping.meta.get("lip_model") not in (None, model.identity()):
        # Same size is not the same model: its coefficients would mean other mouth shapes.
        raise ConfigError(f"{args.mapping} was fitted to another lip model ({mapping.meta['lip_model']}, not "
                          f"{args.model}'s {model.identity()}); re-run 'lipcap calibrate mapping' with this model "
                          f"(mapping files written before identities became machine-independent need it too)")
    osc = RunOsc(args, load_expressions(args, mapping))  # refuses bad --osc options before anything opens
    extractor = Extractor(calib, n_points=model.n_points, adapt_lighting=not args.fixed_thresholds,
                          local_lighting=args.local_lighting, shape_model=None if args.unconstrained else model,
                          shape_prior=None if args.unconstrained else "calibrated")
    if extractor.lighting is None and not args.fixed_thresholds:
        print(f"lipcap run: {args.calib} has no lighting reference (written before lighting adaptation); "
              "thresholds stay fixed — recalibrate to follow lighting changes", file=sys.stderr)
    tracker = CoefficientTracker(model.n_components, parse_tracker_options(args.tracker, args.hold))
    faults = None
    if any((args.drop_every, args.light_sweep, args.light_band, args.stall_at >= 0, args.disconnect_at >= 0)):
        from lipcap.hil_sim.sim_device import Faults

        faults = Faults(drop_every=args.drop_every, light_sweep=args.light_sweep,
                        light_period_s=args.light_period, light_cycles=args.light_cycles,
                        light_band=args.light_band, light_band_colour=args.light_band_colour,
                        light_band_period_s=args.light_band_period, light_band_cycles=args.light_band_cycles,
                        stall_at=args.stall_at,
                        stall_s=args.stall_s, disconnect_at=args.disconnect_at,
                        reconnect_after_s=args.reconnect_after)
    source, crop = _open_source(args.source, calib, args.fast, faults, args.sim_fps, args.loop,
                                movable_crop=args.follow_roi)  # refuses an ROI the graph cannot crop
    roi_applied = True  # the graph crops, on the OAK as in the simulator
    # The graph crops on even pixels (NV12 on the OAK): the followed ROI moves in steps of 2.
    follower = RoiFollower(calib.roi, calib.frame_size, multiple=2) if args.follow_roi else None
    asked_seq = 0  # the frame after which the follower's ROI was last sent to the graph
    if follower is not None:
        print("lipcap run: --follow-roi: the graph's crop follows the lips (runtime ImageManip "
              "configurations)", file=sys.stderr)
    # Opened before anything starts: no screen for --preview ends the run here, with what to do.
    preview = open_preview(args, source.fps)
    origin = (calib.roi.x, calib.roi.y)  # of the frames the graph sends

    try:
        osc.start()
    except BaseException:
        if preview is not None:
            preview.stop(ok=False)
        raise
    sender = None
    if args.link:
        from lipcap.link.transport import Sender

        char_id = bytes.fromhex(mapping.meta["character"])[:8] if mapping and "character" in mapping.meta else b"\0" * 8
        n_char = mapping.e_map.shape[0] if mapping else model.n_components
        # The display draws the character's coefficients only: the lip ones cost 1 ms a pose at
        # 115200 baud and go only when asked for (--link-lip), e.g. for a capture of the cable.
        n_lip_sent = model.n_components if (mapping is not None and args.link_lip) else 0
        try:
            sender = Sender(args.link, baudrate=args.baud,
                            hello=lambda: hello(0, int(time.monotonic_ns() // 1000), char_id, n_char,
                                                n_lip_sent, source.fps),
                            on_event=lambda k, d: print(f"lipcap run: link {k}: {d}", file=sys.stderr)).start()
        except BaseException:
            osc.stop()
            if preview is not None:
                preview.stop(ok=False)
            raise

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, f: stop.set())
    pending = PendingFile(args.out, keep_partial=True) if args.out else None  # renamed into place at the end
    out = open(pending.tmp, "w") if pending else None
    stages, e2e = StageTimes(), DurationHistogram()
    n = found = dropped = light_limited = at_edge = 0
    parts: dict[str, float] = {}
    last_seq = None
    seq_out = 0
    t_start = time.monotonic()
    t_report = t_start
    t_prev, rate = None, None  # the processed rate the preview shows (smoothed over ~10 frames)
    try:
        source.start()
        print(f"lipcap run: {source.name}, {source.frame_size[0]}x{source.frame_size[1]} @ {source.fps:g} fps"
              + (f" → {args.link}" if args.link else ""), file=sys.stderr)
        while not stop.is_set():
            if args.seconds and time.monotonic() - t_start >= args.seconds:
                break
            if sender is not None:
                sender.check_not_taken()  # another program holds the port: end, say who
            t0 = time.perf_counter()
            frame = source.get(timeout=0.5)
            if frame is None:  # a stalled device: the display shows "no signal" after 0.5 s
                if getattr(source, "finished", None) is not None and source.finished.is_set():
                    break
                continue
            if last_seq is not None and frame.seq > last_seq + 1:
                dropped += frame.seq - last_seq - 1
            last_seq = frame.seq
            t1 = time.perf_counter()
            # A followed crop: the ROI this frame was cut with (frames in flight keep the old one).
            frame_roi = None
            if follower is not None:
                if frame.crop_origin is None:
                    raise LipcapError(f"{source.name} did not say where it cropped a frame: cannot follow the ROI")
                frame_roi = Roi(*frame.crop_origin, calib.roi.w, calib.roi.h)
            res = extractor(frame.image, roi_applied=roi_applied, t=frame.timestamp_s, timings=parts,
                            roi=frame_roi)
            if follower is not None:
                asked = follower.roi
                if follower.update(res.has_lip_regions, res.at_roi_edge, res.mask, roi=frame_roi) != asked:
                    source.move_crop(follower.roi.x, follower.roi.y)
                    asked_seq = frame.seq
                elif frame_roi != follower.roi and frame.seq - asked_seq > RESEND_AFTER_FRAMES:
                    source.move_crop(follower.roi.x, follower.roi.y)  # lost on the way (a reconnect)
                    asked_seq = frame.seq
            light_limited += res.light_limited
            at_edge += res.at_roi_edge
            t2 = time.perf_counter()
            alpha = model.project(res.contour) if res.found else None
            residual = model.residual_px(res.contour) if res.found else 0.0
            t3 = time.perf_counter()
            pose = tracker.update(alpha, frame.timestamp_s, residual)
            t4 = time.perf_counter()
            character = mapping.apply(pose.alpha) if (mapping is not None and pose.alpha is not None) else None
            t5 = time.perf_counter()
            # OSC expressions; /lipcap/hold freezes what goes out from here on (alpha, character)
            alpha, character, expressions, held = osc.frame(n, frame.timestamp_s, pose.alpha, character)
            t5b = time.perf_counter()
            ts_us = int(frame.timestamp_s * 1e6)
            if sender is not None:
                if alpha is not None:
                    flags = FLAG_FOUND | (FLAG_HELD if (pose.state == "held" or held) else 0)
                    sender.send(pose_message(seq_out % 65536, ts_us, alpha, character, flags,
                                             lip=bool(n_lip_sent), compact=not args.link_float32))
                else:
                    sender.send(status(seq_out % 65536, ts_us, STATUS_NO_LIPS))
                seq_out += 1
            t6 = time.perf_counter()
            if sender is None or sender.connected.is_set():  # no capture→sent over a link that is not up
                e2e.add((time.monotonic() - frame.timestamp_s) * 1e3)
            # The crop and colour conversion ran in the device graph (ImageManip): "get" waits for it;
            # "device": capture → the frame in this loop (graph, queue, this thread's wake-up)
            stages.add("get", t1 - t0)
            stages.add("device", frame.latency_s)
            for name in ("lighting", "threshold", "regions", "contour", "shape_fit"):
                if name in parts:  # shape_fit: only frames with lips, and a model
                    stages.add(name, parts[name])
            for name, a, b in (("pca", t2, t3), ("filter", t3, t4), ("mapping", t4, t5), ("osc", t5, t5b),
                               ("send", t5b, t6)):
                stages.add(name, b - a)
            n += 1
            found += res.found
            if preview is not None:  # a hand-over only: the preview's thread composes and shows it
                now = time.monotonic()
                if t_prev is not None and now > t_prev:
                    rate = 1.0 / (now - t_prev) if rate is None else 0.9 * rate + 0.1 / (now - t_prev)
                t_prev = now
                preview.offer(PreviewView(
                    frame.image, origin if frame_roi is None else (frame_roi.x, frame_roi.y),
                    res.contour if res.found else None, pose.state, res.light_gains,
                    res.light_limited, pose.alpha, character, rate, frame.seq, at_roi_edge=res.at_roi_edge))
            if out is not None:
                line = {"frame": frame.seq, "timestamp": round(frame.timestamp_s, 6), "found": bool(res.found),
                        "state": pose.state}
                if res.at_roi_edge:
                    line["at_roi_edge"] = True
                if res.light_gains is not None:
                    line["light_gains"] = [round(g, 4) for g in res.light_gains]
                if held:
                    line["hold"] = True
                if alpha is not None:
                    line["coefficients"] = [round(float(v), 5) for v in alpha]
                if character is not None:
                    line["character"] = [round(float(v), 5) for v in character]
                if expressions is not None:
                    line["expressions"] = {k: round(v, 5) for k, v in expressions.items()}
                if args.contours and res.found:
                    line["contour"] = [[round(float(x), 2), round(float(y), 2)] for x, y in res.contour]
                out.write(json.dumps(line) + "\n")
            now = time.monotonic()
            if now - t_report >= args.report_every:
                t_report = now
                el = now - t_start
                light = ("" if res.light_gains is None else
                         " light gains B/G/R " + "/".join(f"{g:.2f}" for g in res.light_gains)
                         + (f" (beyond calibration in {light_limited} frames)" if light_limited else "") + ";")
                print(f"lipcap run: input {(n + dropped) / el:.1f} fps, {n / el:.1f} fps processed, "
                      f"lips in {found}/{n}" + (f" ({at_edge} at the ROI edge: recalibrate with a wider "
                                                f"margin)" if at_edge else "") + f", dropped {dropped}, "
                      f"outliers held {tracker.outliers}, poses clipped {tracker.clamped};{light}"
                      + ("" if follower is None else f" ROI moved by {follower.offset};") + " ms p50/p99: "
                      f"{stages.line()}; capture→sent "
                      + (f"p50 {e2e.percentile(50):.1f} p99 {e2e.percentile(99):.1f} ms" if len(e2e) else
                         "none (the link is not up)"), file=sys.stderr)
    except BaseException:
        if pending is not None:
            out.close()
            pending.abort()
        if preview is not None:
            preview.stop(ok=False)
        raise
    finally:
        osc.stop()
        if sender is not None:
            try:
                sender.send(status(seq_out % 65536, int(time.monotonic_ns() // 1000), STATUS_SHUTDOWN))
                sender.flush(2.0)
            finally:
                sender.stop()
        if out is not None:
            out.close()
        source.stop()
    if pending is not None:
        pending.commit()
    if preview is not None:
        preview.stop(ok=True)
        print(f"lipcap run: preview: {preview.shown} frames shown ({preview.composed} composed, the rest "
              "dropped or repeated at the preview's pace)" + (f" in {args.preview_out}" if args.preview_out else "")
              + (f"; {preview.skipped} video frames skipped (the preview fell behind)" if preview.skipped else ""),
              file=sys.stderr)
    for e in getattr(source, "errors", []):
        print(f"lipcap run: damaged input skipped: {e}", file=sys.stderr)
    el = max(time.monotonic() - t_start, 1e-9)
    if args.stats:
        summary = run_summary(n, found, at_edge, dropped, light_limited, el, source, tracker, stages, e2e)
        summary["crop"] = crop
        if follower is not None:  # where the followed crop ended, from the calibration's ROI
            summary["roi_offset"], summary["roi_moves"] = list(follower.offset), follower.moves
        if osc.senders or osc.control is not None:
            summary["osc"] = osc.stats()
        atomic_write(args.stats, json.dumps(summary, indent=2) + "\n")
    print(f"lipcap run: done: {n} frames ({n / el:.1f} fps), lips in {found}, dropped {dropped}, outliers held "
          f"{tracker.outliers}" + (f"; capture→sent p50 {e2e.percentile(50):.1f} ms, p99 "
                                   f"{e2e.percentile(99):.1f} ms" if len(e2e) else ""), file=sys.stderr)
    for text in osc.report():
        print(f"lipcap run: {text}", file=sys.stderr)
    return 0
