"""``lipcap demo``: the embedded default, run on the bundled recording with no OAK.

At this stage of the project this is the host extraction chain alone (no
serial link or puppet yet): calibrate thresholds on a few of the recording's
masks, extract every frame, score the contours against the recording's true
outlines (on the frames not used for calibration), and write what a person
wants to look at into the output folder.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from lipcap.calibration.dataset import read_mask
from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
from lipcap.hil_sim.recording import bundled_recording, open_recording
from lipcap.host.extract import Extractor
from lipcap.host.extract_cli import contour_line
from lipcap.host.frame_source import iter_frames, list_images
from lipcap.host.metrics import contour_error

from .overlay import overlay

CALIBRATION_FRAMES = 12


def main_demo(args: argparse.Namespace) -> int:
    rec = open_recording(args.recording or bundled_recording())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = list_images(rec.frames_dir)
    truth = {t["file"]: t["outline"] for t in rec.truth()}

    # Calibrate on frames spread over the recording, like a user labelling a few samples.
    step = max(1, len(files) // CALIBRATION_FRAMES)
    calib_idx = set(range(0, len(files), step)[:CALIBRATION_FRAMES])
    samples = []
    for k in sorted(calib_idx):
        image = cv2.imread(str(files[k]))
        samples.append(LabelledFrame(files[k].name, image, read_mask(rec.masks_dir / f"{files[k].stem}.png")))
    result = calibrate_thresholds(samples, source=str(rec.path))
    calib = result.calibration
    calib.save(out / "calib.json")
    print(f"calibrated on {len(samples)} frames: mean IoU {calib.mean_iou:.3f}", file=sys.stderr)

    extractor = Extractor(calib)
    writer = None
    errors, times, found = [], [], 0
    sheet = []
    with (out / "contours.jsonl").open("w") as fh:
        for frame in tqdm(iter_frames(rec.frames_dir), total=len(files), unit="frame",
                          file=sys.stderr, desc="demo", disable=None):
            if frame.image is None:
                fh.write(json.dumps(contour_line(frame.index, frame.name, False, error=frame.error)) + "\n")
                continue
            t0 = time.perf_counter()
            res = extractor(frame.image)
            times.append(time.perf_counter() - t0)
            fh.write(json.dumps(contour_line(frame.index, frame.name, res.found, res.contour)) + "\n")
            true = truth.get(frame.name)
            err = None
            if res.found:
                found += 1
                if true is not None and frame.index not in calib_idx:
                    err = contour_error(res.contour, true)
                    errors.append(err)
            label = f"frame {frame.index}" + (f"  error {err:.2f} px" if err is not None else "")
            if not res.found:
                label += "  no lips"
            img = overlay(frame.image, res.contour, true, scale=2, label=label)
            if writer is None:
                h, w = img.shape[:2]
                writer = cv2.VideoWriter(str(out / "overlay.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                                         rec.fps, (w, h))
            writer.write(img)
            if frame.index % max(1, len(files) // 6) == 3 and len(sheet) < 6:  # held-out frames
                sheet.append(img)
    if writer is not None:
        writer.release()
    if sheet:
        while len(sheet) % 3:
            sheet.append(np.zeros_like(sheet[0]))
        cv2.imwrite(str(out / "overlay.png"),
                    np.vstack([np.hstack(sheet[i : i + 3]) for i in range(0, len(sheet), 3)]))

    e = np.asarray(errors)
    t = np.asarray(times) * 1e3
    summary = {
        "recording": str(rec.path),
        "frames": len(files),
        "lips_found": found,
        "calibration_frames": len(calib_idx),
        "calibration_mean_iou": round(float(calib.mean_iou), 4),
        "scored_frames": int(e.size),
        "contour_error_px": {"median": round(float(np.median(e)), 4) if e.size else None,
                             "p95": round(float(np.percentile(e, 95)), 4) if e.size else None,
                             "max": round(float(e.max()), 4) if e.size else None},
        "host_ms_per_frame": {"median": round(float(np.median(t)), 3) if t.size else None,
                              "p99": round(float(np.percentile(t, 99)), 3) if t.size else None},
        "stage": "extraction only: serial link and puppet display are not built yet",
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"frames {summary['frames']}, lips found in {found}; contour error on {e.size} held-out "
          f"frames: median {summary['contour_error_px']['median']} px, p95 "
          f"{summary['contour_error_px']['p95']} px; host time median "
          f"{summary['host_ms_per_frame']['median']} ms/frame (this process, not a benchmark)")
    print(f"wrote {out}/overlay.mp4, overlay.png, contours.jsonl, calib.json, summary.json")
    return 0
