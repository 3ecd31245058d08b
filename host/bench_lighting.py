"""``lipcap bench lighting``: contour error under uniform and moving coloured light, per correction.

A synthetic speaking sequence with true outlines (subject 3, natural lips, 320×240, 15 fps) is
calibrated in plain light on 15 frames of another sequence, then extracted under

- no fault;
- the global projector sweep (gain 1 ± 0.45 with a warm/cool swing, the simulated device's
  ``--light-sweep``);
- a coloured band moving across the frame (``--light-band``), in each colour,

with no adaptation (the calibrated box/classifier as is), the global per-channel gains, and the
local correction (:class:`lipcap.host.lighting.LocalLightingAdapter`) in each of its models
(``band``, the default: the band's colour and weight fitted on the skin and undone exactly;
``offset``, ``gain``, ``mix``: the earlier models). With ``--bundled`` the test frames are the
bundled recording's instead (120 frames, its true outlines), calibrated as ``lipcap demo`` does
(automatic masks on 12 of its frames), under the simulated device's faults (``--light-band``:
the seeded band, tilt and phase from seed 0).
Printed per case: lips found (%), frames flagged uncorrectable, median / p95 / max contour error
(px, over the frames found), and the lighting step's time per frame (p50, ms; one pinned core).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import cv2
import numpy as np
from tqdm import tqdm

from lipcap.versioned_json import atomic_write

from .bench import _pin_one_core
from .extract import Extractor
from .lighting import LOCAL_MODELS
from .metrics import contour_error

SUBJECT = 3
FPS = 15.0
CONDITIONS = ("none", "sweep", "band yellow", "band green", "band white")
METHODS = ("fixed", "global") + tuple(f"local {m}" for m in LOCAL_MODELS)


def condition_frames(condition: str, n_frames: int, seed: int, strength: float = 0.45, size=(320, 240)):
    """``(images, outlines)`` of the test sequence under one lighting condition."""
    from lipcap.hil_sim.sim_device import sweep_light
    from lipcap.hil_sim.synth import LightBand, generate_sequence

    band = None
    if condition.startswith("band "):
        band = LightBand(strength=strength, colour=condition.split()[1])
    elif condition not in ("none", "sweep"):
        raise ValueError(f"unknown condition {condition!r}")
    images, outlines = [], []
    for k, f in enumerate(generate_sequence(n_frames, seed=seed, lips="natural", size=size, subject=SUBJECT,
                                            band=band, fps=FPS)):
        images.append(sweep_light(f.image, k / FPS, strength) if condition == "sweep" else f.image)
        outlines.append(f.outline)
    return images, outlines


def recording_frames(condition: str, strength: float = 0.45):
    """``(images, outlines, fps)`` of the bundled recording under one lighting condition, lit as
    the simulated device's faults light it (``--light-sweep`` / ``--light-band``, seed 0)."""
    from lipcap.hil_sim.recording import bundled_recording, open_recording
    from lipcap.hil_sim.sim_device import sweep_light
    from lipcap.hil_sim.synth import LightBand, apply_light_band

    from .frame_source import iter_frames

    rec = open_recording(bundled_recording())
    fps = rec.fps
    band = None
    if condition.startswith("band "):
        band = LightBand.seeded(strength, condition.split()[1], 4.0, seed=0)
    elif condition not in ("none", "sweep"):
        raise ValueError(f"unknown condition {condition!r}")
    images = []
    for k, f in enumerate(iter_frames(rec.frames_dir)):
        img = f.image
        if condition == "sweep":
            img = sweep_light(img, k / fps, strength)
        elif band is not None:
            img = apply_light_band(img, band, k / fps)
        images.append(img)
    return images, [np.asarray(t["outline"]) for t in rec.truth()], fps


def calibrate_recording(n_frames: int = 12):
    """The bundled recording calibrated as ``lipcap demo`` does: automatic lip masks on
    ``n_frames`` evenly spaced frames, no painting."""
    from lipcap.calibration.auto_masks import auto_labelled
    from lipcap.calibration.thresholds import calibrate_thresholds
    from lipcap.hil_sim.recording import bundled_recording, open_recording

    from .frame_source import iter_frames

    files = list(iter_frames(open_recording(bundled_recording()).frames_dir))
    step = max(1, len(files) // n_frames)
    idx = list(range(0, len(files), step))[:n_frames]
    samples, _ = auto_labelled([f"{k:04d}" for k in idx], [files[k].image for k in idx])
    return calibrate_thresholds(samples).calibration


def calibrate(n_frames: int = 15, seed: int = 101, size=(320, 240)):
    """The plain-light calibration the bench (and the lighting tests) use."""
    from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
    from lipcap.hil_sim.synth import generate_sequence

    frames = [LabelledFrame(f"{k:04d}", f.image, f.lip_mask)
              for k, f in enumerate(generate_sequence(n_frames, seed=seed, lips="natural", size=size,
                                                      subject=SUBJECT))]
    return calibrate_thresholds(frames).calibration


def make_extractor(calib, method: str) -> Extractor:
    """The extractor for one bench method (``fixed``, ``global`` or ``local MODEL``)."""
    if method == "fixed":
        return Extractor(calib, adapt_lighting=False)
    if method == "global":
        return Extractor(calib, local_lighting=False)
    model = method.split()[1]
    ex = Extractor(calib, local_lighting=True)
    ex.lighting.local.model = model
    return ex


def score(calib, method: str, images, outlines, fps: float = FPS) -> dict:
    """Run one method over a sequence; the figures of one table row."""
    ex = make_extractor(calib, method)
    errors, light_ms, chain_ms = [], [], []
    found = flagged = local = 0
    timings: dict = {}
    for k, (img, truth) in enumerate(zip(images, outlines)):
        t0 = time.perf_counter()
        res = ex(img, t=k / fps, timings=timings)
        chain_ms.append(1e3 * (time.perf_counter() - t0))
        light_ms.append(1e3 * timings.get("lighting", 0.0))
        flagged += res.light_uncorrectable
        local += res.light_local
        if res.found:
            found += 1
            errors.append(contour_error(res.contour, truth))
    e = np.asarray(errors) if errors else np.asarray([np.inf])
    return {"frames": len(images), "found_pct": round(100.0 * found / len(images), 2), "uncorrectable": flagged,
            "local_frames": local, "median_px": round(float(np.median(e)), 3),
            "p95_px": round(float(np.percentile(e, 95)), 3), "max_px": round(float(e.max()), 3),
            "mean_px": round(float(e.mean()), 3), "lighting_ms_p50": round(float(np.median(light_ms)), 3),
            "chain_ms_p50": round(float(np.median(chain_ms)), 3)}


def main_bench_lighting(args: argparse.Namespace) -> int:
    pinned = _pin_one_core()
    recording = getattr(args, "bundled", False)
    calib = calibrate_recording() if recording else calibrate()
    what = ("the bundled recording, calibrated as lipcap demo does (automatic masks on 12 frames); its "
            "120 frames per condition" if recording else
            f"calibrated in plain light on 15 frames; {args.frames} test frames per condition, 320x240 at {FPS:g} fps")
    print(f"{what} (ROI {calib.roi.w}x{calib.roi.h}, classifier "
          f"{'lab-gmm' if calib.classifier is not None else 'hsi-box'}, local mix bound "
          f"{calib.lighting.local_mix_max if calib.lighting else None}); light strength {args.strength}; "
          f"{pinned}, OpenCV threads {cv2.getNumThreads()}", file=sys.stderr)
    methods = args.methods or list(METHODS)
    rows = []
    for cond in tqdm(args.conditions, desc="conditions", unit="condition", file=sys.stderr, disable=None):
        if recording:
            images, outlines, fps = recording_frames(cond, strength=args.strength)
        else:
            (images, outlines), fps = condition_frames(cond, args.frames, seed=303, strength=args.strength), FPS
        for m in methods:
            rows.append({"condition": cond, "method": m, **score(calib, m, images, outlines, fps)})
    head = (f"{'condition':12s} {'method':13s} {'found %':>8s} {'flagged':>7s} {'local':>5s} {'median':>7s} "
            f"{'p95':>7s} {'max':>7s}  {'light ms':>8s} {'chain ms':>8s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['condition']:12s} {r['method']:13s} {r['found_pct']:8.1f} {r['uncorrectable']:7d} "
              f"{r['local_frames']:5d} {r['median_px']:7.2f} {r['p95_px']:7.2f} {r['max_px']:7.2f}  "
              f"{r['lighting_ms_p50']:8.3f} {r['chain_ms_p50']:8.3f}")
    print("(error in px over the frames found; flagged = uncorrectable light, reported without lips; "
          "local = frames the local correction acted on; ms = p50 per frame, one core)")
    if args.json:
        atomic_write(args.json, json.dumps({"recording": recording, "frames": args.frames, "strength": args.strength,
                                            "pinned": pinned,
                                            "roi": [calib.roi.w, calib.roi.h], "rows": rows}, indent=2) + "\n")
    return 0
