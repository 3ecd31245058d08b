"""``lipcap bench motion``: motion-to-photon — how long after the mouth moves the puppet's mouth has
moved, through the whole chain: simulated device → extraction → shape model → temporal filter →
mapping → pty serial link → display, measured in the pixels the display drew.

A step recording alternates the speaker's closed and wide-open key shapes (rendered like the
bundled recording), each held ``--hold`` seconds. For every step, the time from the capture
timestamp of its first frame until the drawn mouth opening (measured in each drawn frame) has
covered 50 % and 90 % of the step, from the opening before it to the opening at the end of the
phase. ``lipcap bench e2e`` times one pose's trip; this includes the filter's delay, which is what
a viewer sees.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from lipcap.hil_sim.recording import bundled_recording, open_recording, write_metadata
from lipcap.hil_sim.synth import key_shape_poses, render, sequence_looks
from lipcap.live import ChainOutput, run_chain
from lipcap.versioned_json import atomic_write


def write_step_recording(out: Path, fps: float, hold_s: float, steps: int) -> list[int]:
    """Closed, open, closed, … each held ``hold_s`` seconds (``steps`` changes); returns the index
    of the first frame of each step. Frames as in the bundled recording (seed 0's light)."""
    poses = key_shape_poses()
    look = sequence_looks(1, seed=0)[0]
    images = {name: render(poses[name], look, seed=11).image for name in ("closed", "open")}
    per_phase = max(2, int(round(hold_s * fps)))
    (out / "frames").mkdir(parents=True)
    k, starts = 0, []
    for phase in range(steps + 1):
        if phase:
            starts.append(k)
        for _ in range(per_phase):
            cv2.imwrite(str(out / "frames" / f"{k:06d}.png"), images["open" if phase % 2 else "closed"])
            k += 1
    write_metadata(out, fps, (320, 240), source="synthetic steps", generator="lipcap.bench_motion")
    return starts


def step_delays(out: ChainOutput, starts: list[int], n_frames: int) -> list[dict]:
    """Per step: direction, and milliseconds from its first frame's capture to the drawn mouth
    covering 50 % and 90 % of the step (None if it never did)."""
    from lipcap.puppet.measure import frame_opening_px

    captured = {ln["frame"]: ln["timestamp"] for ln in out.run_lines}
    drawn = np.array([(e["drawn_us"] / 1e6, frame_opening_px(p)) for e, p in zip(out.display_log, out.frames)])
    bounds = [*starts, n_frames]
    rows = []
    for i, k in enumerate(starts):
        if k not in captured or bounds[i + 1] - 1 not in captured:
            continue
        t0, t_end = captured[k], captured[bounds[i + 1] - 1]
        prev_start = captured.get(bounds[i - 1] if i else 0, t0 - 1.0)
        half = 0.5 * min(t0 - prev_start, t_end - t0)
        before = drawn[(drawn[:, 0] > t0 - half) & (drawn[:, 0] <= t0), 1]
        after = drawn[(drawn[:, 0] > t_end - half) & (drawn[:, 0] <= t_end), 1]
        if before.size == 0 or after.size == 0:
            continue
        a, b = float(np.median(before)), float(np.median(after))
        row = {"step": i, "direction": "opening" if b > a else "closing", "from_px": a, "to_px": b}
        moving = drawn[(drawn[:, 0] >= t0) & (drawn[:, 0] <= t_end)]
        for frac in (0.5, 0.9):
            target = a + frac * (b - a)
            hit = moving[(moving[:, 1] >= target) if b > a else (moving[:, 1] <= target)]
            row[f"ms_to_{int(frac * 100)}"] = None if hit.size == 0 else round(1e3 * (hit[0, 0] - t0), 2)
        rows.append(row)
    return rows


def main_bench_motion(args: argparse.Namespace) -> int:
    from lipcap.demo import calibrate_from_recording

    with tempfile.TemporaryDirectory(prefix="lipcap-motion-") as tmp:
        tmp = Path(tmp)
        models = tmp / "models"
        models.mkdir()
        print("calibrating on the bundled recording …", file=sys.stderr)
        calibrate_from_recording(open_recording(bundled_recording()), models)
        rec = tmp / "steps"
        starts = write_step_recording(rec, args.rate, args.hold, args.steps)
        n_frames = (args.steps + 1) * max(2, int(round(args.hold * args.rate)))
        print(f"lipcap bench motion — {args.steps} steps closed ↔ open, each held {args.hold:g} s, camera "
              f"{args.rate:g} Hz, {args.baud} baud pty, display 320x240 headless drawing on arrival",
              file=sys.stderr)
        out = run_chain(models, tmp / "chain", rec, run_args=["--sim-fps", f"{args.rate:g}"],
                        display_args=["--pace", "message", "--fps", f"{2 * args.rate:g}", "--size", "320x240",
                                      "--msaa", "0", "--out", str(tmp / "chain" / "frames")],
                        baud=args.baud, timeout_s=120 + n_frames / args.rate)
        rows = step_delays(out, starts, n_frames)
    frame_ms = 1e3 / args.rate
    print(f"  {'step':>4} {'direction':<9} {'mouth px':>13} {'50 % ms':>8} {'(frames)':>8} {'90 % ms':>8} {'(frames)':>8}")
    for r in rows:
        cells = [f"{r[k]:>8.1f} {r[k] / frame_ms:>8.2f}" if r[k] is not None else f"{'never':>8} {'':>8}"
                 for k in ("ms_to_50", "ms_to_90")]
        print(f"  {r['step']:>4} {r['direction']:<9} {r['from_px']:>5.1f} → {r['to_px']:>5.1f} {cells[0]} {cells[1]}")
    summary = {"rate_hz": args.rate, "baud": args.baud, "hold_s": args.hold, "steps": rows}
    for direction in ("opening", "closing"):
        for key in ("ms_to_50", "ms_to_90"):
            vals = [r[key] for r in rows if r["direction"] == direction and r[key] is not None]
            summary[f"{direction}_median_{key}"] = float(np.median(vals)) if vals else None
            if vals:
                print(f"  {direction}, {key.replace('ms_to_', '')} %: median {np.median(vals):.1f} ms = "
                      f"{np.median(vals) / frame_ms:.2f} camera frames (over {len(vals)} steps)")
    if args.json:
        atomic_write(args.json, json.dumps(summary, indent=2) + "\n")
    return 0
