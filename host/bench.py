"""``lipcap bench extract``: host time per frame of the extraction chain.

Runs on one core (the process is pinned to one CPU and OpenCV to one thread)
over synthetic 320×240 frames with the ROI set to the whole frame, and beside
it a straightforward NumPy reference of the same steps in the same process:
float64 HSI by the formula, comparisons on H, S, I, OpenCV's default labelling
with statistics, and pixel-level contours. Prints what it measured.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time

import cv2
import numpy as np
from tqdm import tqdm

from lipcap.versioned_json import atomic_write

from .calib import Roi
from .extract import Extractor, crop_roi
from .hsi import bgr_to_hsi
from .metrics import contour_error
from .threshold import threshold_hsi


def _reference_contour(kept: np.ndarray, n_points: int) -> np.ndarray | None:
    """Pixel-level outer contour in plain NumPy: column scan by ``argmax``, left corner → upper
    edge → right corner → lower edge, each half resampled by arc length with ``np.interp``
    (what :func:`lipcap.host.contour.outer_contour` computes with ``subpixel=False``)."""
    has = kept.any(axis=0)
    cols = np.flatnonzero(has)
    if cols.size < 2:
        return None
    top = kept.argmax(axis=0)[cols].astype(np.float64)
    bottom = (kept.shape[0] - 1 - kept[::-1].argmax(axis=0))[cols].astype(np.float64)
    x = cols.astype(np.float64)
    left, right = (x[0], 0.5 * (top[0] + bottom[0])), (x[-1], 0.5 * (top[-1] + bottom[-1]))
    xs = np.concatenate([[left[0]], x, [right[0]], x[::-1], [left[0]]])
    ys = np.concatenate([[left[1]], top, [right[1]], bottom[::-1], [left[1]]])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(ys)))])
    half, split = n_points // 2, s[x.size + 1]
    frac = np.arange(half) / half
    t = np.concatenate([frac * split, split + frac * (s[-1] - split)])
    return np.stack([np.interp(t, s, xs), np.interp(t, s, ys)], axis=1)


def reference_chain(image: np.ndarray, calib) -> np.ndarray | None:
    """The same steps written plainly in NumPy and OpenCV, nothing compiled of lipcap's own (the
    baseline the fast chain is compared with)."""
    crop = crop_roi(image, calib.roi)
    mask = threshold_hsi(bgr_to_hsi(crop), calib.thresholds).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= calib.min_area
    kept = keep[labels]
    if not kept.any():
        return None
    return _reference_contour(kept, 200)


def _pin_one_core() -> str:
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        pinned = f"pinned to CPU {cpu}"
    except (AttributeError, OSError):
        pinned = "not pinned (no sched_setaffinity)"
    cv2.setNumThreads(1)
    return pinned


def _time(fn, frames, repeat: int) -> np.ndarray:
    times = []
    for _ in range(repeat):
        for img in frames:
            t0 = time.perf_counter()
            fn(img)
            times.append(time.perf_counter() - t0)
    return np.asarray(times)


def main_bench_extract(args: argparse.Namespace) -> int:
    from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
    from lipcap.hil_sim.synth import generate_sequence

    pinned = _pin_one_core()
    rendered = list(tqdm(generate_sequence(args.frames, seed=42), total=args.frames, unit="frame",
                         file=sys.stderr, desc="frames", disable=None))
    calib = calibrate_thresholds(
        [LabelledFrame(str(k), f.image, f.lip_mask) for k, f in enumerate(rendered[:15])]
    ).calibration
    calib = dataclasses.replace(calib, roi=Roi(0, 0, 320, 240))
    frames = [f.image for f in rendered]
    from .classifier import _TABLES

    _TABLES.clear()  # calibration built this classifier's table already: time a build of our own
    t_build = time.perf_counter()
    extractor = Extractor(calib)
    t_build = time.perf_counter() - t_build
    fixed = Extractor(calib, adapt_lighting=False)
    for img in frames[:10]:  # warm caches and lazy initialisation of all three
        extractor(img)
        fixed(img)
        reference_chain(img, calib)
    # Interleave passes so drift in machine load hits all alike.
    fast, still, ref = [], [], []
    for _ in range(args.repeat):
        fast.append(_time(extractor, frames, 1))
        still.append(_time(fixed, frames, 1))
        ref.append(_time(lambda im: reference_chain(im, calib), frames, 1))
    fast, still, ref = (np.concatenate(t) * 1e3 for t in (fast, still, ref))
    found = sum(extractor(img).found for img in frames)

    def row(name, t):
        med = float(np.median(t))
        return {"chain": name, "median_ms": round(med, 4), "p99_ms": round(float(np.percentile(t, 99)), 4),
                "fps_at_median": round(1000.0 / med, 1)}

    kind = "classifier" if calib.classifier is not None else "HSI box"
    rows = [row(f"lipcap ({kind} LUT, sub-pixel contour)", fast),
            row("NumPy reference (float HSI, pixel contour)", ref),
            row("lipcap, fixed thresholds (no lighting adaptation)", still)]
    print(f"lipcap bench extract — {len(frames)} synthetic 320x240 frames x {args.repeat} passes, "
          f"ROI 320x240, N=200, one core ({pinned}), {platform.processor() or platform.machine()}")
    print(f"  {'chain':<50}{'median ms':>10}{'p99 ms':>10}{'fps':>9}")
    for r in rows:
        print(f"  {r['chain']:<50}{r['median_ms']:>10.3f}{r['p99_ms']:>10.3f}{r['fps_at_median']:>9.0f}")
    speedup = rows[1]["median_ms"] / rows[0]["median_ms"]
    print(f"  lighting adaptation costs {rows[0]['median_ms'] - rows[2]['median_ms']:.3f} ms/frame (median)")
    print(f"  speed-up over the reference (median): {speedup:.1f}x; lips found in {found}/{len(frames)}; "
          f"lookup table built once in {t_build * 1e3:.0f} ms")
    proj_us, map_us = _bench_projection_and_mapping(extractor, frames, calib)
    print(f"  shape-model projection (n=3, N=200): median {proj_us:.1f} us/frame; "
          f"E_map mapping: median {map_us:.1f} us/frame")
    real = _bench_real(args.repeat, args.cache) if args.real else None
    if args.json:
        atomic_write(args.json, json.dumps({
            "rows": rows, "speedup": round(speedup, 2), "frames": len(frames), "repeat": args.repeat,
            "pinning": pinned, "lut_build_ms": round(t_build * 1e3, 1), "projection_us": round(proj_us, 2),
            "mapping_us": round(map_us, 2), "real": real}, indent=2) + "\n")
    return 0


# ROI margin around the annotated lips that makes the real ROI about 320x240 (the clip is 640x360).
_REAL_MARGIN = 105


def _bench_real(repeat: int, cache) -> dict:
    """The whole host chain on the real clip, calibrated on its 'closed' placement with a ~320x240
    ROI: per-stage and total medians beside the NumPy reference on the same frames."""
    from pathlib import Path

    from lipcap.calibration.shape import fit_shape_model
    from lipcap.calibration.thresholds import calibrate_thresholds
    from lipcap.hil_sim.footage import by_placement, fetch_clip, labelled_frames, load_annotations, read_video

    from .shape_prior import fit_shape_prior

    frames = read_video(fetch_clip(Path(cache) if cache else None))
    anns = by_placement(load_annotations())["closed"]
    labelled = list(labelled_frames(frames, anns).values())
    calib = calibrate_thresholds(labelled, margin=_REAL_MARGIN).calibration
    plain = Extractor(calib, shape_prior=None)
    contours = [r.contour for r in (plain(f) for f in frames) if r.found]
    model = fit_shape_model(np.stack(contours), calib, n_components=3)
    # With this wide ROI the calibration may leave its prior out; timed all the same (as the
    # calibrations of the evaluation's narrower ROIs keep it), learnt from the same outlines.
    prior = calib.shape_prior or fit_shape_prior([f.outline for f in labelled])
    chains = {"classifier + gains + contour + shape fit": Extractor(calib, shape_model=model),
              "classifier + gains + contour + shape prior": Extractor(calib, shape_prior=prior),
              "classifier + gains + contour": plain,
              "classifier + local lighting + contour + shape fit": Extractor(calib, shape_model=model,
                                                                              local_lighting=True)}
    for ex in chains.values():
        for f in frames[:10]:
            ex(f)
    times = {name: [] for name in chains}
    stages = {name: {} for name in chains}
    ref = []
    for _ in range(repeat):  # interleaved, so drift in machine load hits all alike
        for name, ex in chains.items():
            for f in frames:
                parts: dict[str, float] = {}
                t0 = time.perf_counter()
                ex(f, timings=parts)
                times[name].append(time.perf_counter() - t0)
                for k, v in parts.items():
                    stages[name].setdefault(k, []).append(v)
        ref.append(_time(lambda im: reference_chain(im, calib), frames, 1))
    ref_ms = float(np.median(np.concatenate(ref)) * 1e3)
    r = calib.roi
    print(f"  real frames: the py-feat clip, {len(frames)} frames x {repeat} passes, ROI {r.w}x{r.h} calibrated "
          f"on its 'closed' frames; lips found in {len(contours)}/{len(frames)}")
    print(f"  {'chain':<52}{'median ms':>10}{'p99 ms':>9}  stages (median ms)")
    out = {"frames": len(frames), "roi": [r.w, r.h], "found": len(contours), "reference_median_ms": round(ref_ms, 4),
           "chains": {}}
    for name in chains:
        t = np.asarray(times[name]) * 1e3
        # Without a model the "shape_fit" span holds the prior's fit, or only the outline's resampling.
        span = ("shape_fit" if chains[name].shape_model is not None
                else "shape_prior" if chains[name].shape_prior is not None else "outline")
        label = (lambda k, span=span: span if k == "shape_fit" else k)
        st = {label(k): round(float(np.median(v)) * 1e3, 3) for k, v in stages[name].items()}
        out["chains"][name] = {"median_ms": round(float(np.median(t)), 4),
                               "p99_ms": round(float(np.percentile(t, 99)), 4), "stages_ms": st}
        print(f"  {name:<52}{np.median(t):>10.3f}{np.percentile(t, 99):>9.3f}  "
              + ", ".join(f"{k} {v:.2f}" for k, v in st.items()))
    print(f"  {'NumPy reference (float HSI, pixel contour)':<52}{ref_ms:>10.3f}")
    return out


def _bench_projection_and_mapping(extractor, frames, calib) -> tuple[float, float]:
    """Median per-frame time (µs) of α = U_nᵀ(f − μ)/σ and of α_cg = E_map X α."""
    from lipcap.calibration.mapping import fit_mapping, key_frame_coefficients
    from lipcap.calibration.shape import fit_shape_model
    from lipcap.hil_sim.synth import Look, NATURAL_LIPS, SKIN, key_shape_poses, render
    from lipcap.puppet.character import Character, default_character_path

    contours = [r.contour for r in (extractor(img) for img in frames) if r.found]
    model = fit_shape_model(np.stack(contours), calib, n_components=3)
    dog = Character.load(default_character_path())
    keyed = [(name, name, render(pose, Look(NATURAL_LIPS, SKIN), seed=1).image)
             for name, pose in key_shape_poses().items()]
    mapping = fit_mapping(*key_frame_coefficients(extractor, model, keyed, dog.key_names),
                          dog.coefficients[:2])
    t_proj, t_map = [], []
    for c in contours * 5:
        t0 = time.perf_counter()
        a = model.project(c)
        t1 = time.perf_counter()
        mapping.apply(a)
        t2 = time.perf_counter()
        t_proj.append(t1 - t0)
        t_map.append(t2 - t1)
    return float(np.median(t_proj) * 1e6), float(np.median(t_map) * 1e6)


def main_bench_accuracy(args: argparse.Namespace) -> int:
    from lipcap.hil_sim.evaluate import score_synthetic

    print(f"lipcap bench accuracy — synthetic 320x240, calibrated on {args.calib_frames} frames of one "
          f"sequence, scored on {args.frames} frames of another (same subject); classifier {args.classifier}")
    print(f"  {'lips':<9}{'median px':>10}{'p95 px':>9}{'max px':>9}{'found':>8}{'pixel-level median':>20}")
    out = {}
    for lips in args.lips:
        s = score_synthetic(lips, n_calib=args.calib_frames, n_test=args.frames, classifier=args.classifier)
        e = s.errors
        row = {"median_px": float(np.median(e)), "p95_px": float(np.percentile(e, 95)),
               "max_px": float(e.max()), "found": s.found_fraction,
               "pixel_level_median_px": float(np.median(s.pixel_errors))}
        out[lips] = row
        print(f"  {lips:<9}{row['median_px']:>10.3f}{row['p95_px']:>9.3f}{row['max_px']:>9.3f}"
              f"{100 * row['found']:>7.0f}%{row['pixel_level_median_px']:>20.3f}")
    if args.json:
        atomic_write(args.json, json.dumps(out, indent=2) + "\n")
    return 0


def main_bench_link(args: argparse.Namespace) -> int:
    """Encode+decode throughput and what fits common baud rates, for the pose as ``lipcap run``
    sends it (COEFFS16, the character's coefficients) and the float32 COEFFS with the lip ones."""
    from lipcap.link.codec import Decoder, coeffs, encode

    rng = np.random.default_rng(0)
    ok = True
    print(f"lipcap bench link — {args.messages} poses of each kind")
    for label, lip, compact in (("COEFFS16, 2 character values (lipcap run's default)", 0, True),
                                ("COEFFS, 2 character + 3 lip float32 (--link-lip --link-float32)", 3, False)):
        msgs = [coeffs(i % 65536, i * 66_667, rng.normal(size=2), rng.normal(size=lip), compact=compact)
                for i in range(args.messages)]
        t0 = time.perf_counter()
        frames = [encode(m) for m in msgs]
        t_enc = time.perf_counter() - t0
        stream = b"".join(frames)
        t0 = time.perf_counter()
        n = sum(1 for _ in Decoder().feed(stream))
        t_dec = time.perf_counter() - t0
        size = len(stream) / len(frames)
        print(f"  {label}: {size:.0f} bytes per frame on the wire")
        print(f"    encode {len(msgs) / t_enc:,.0f} msg/s, decode {n / t_dec:,.0f} msg/s "
              f"({len(stream) / t_dec / 1e6:.1f} MB/s)")
        for baud in (115200, 921600):
            print(f"    {baud:>7} baud (8N1, {baud // 10} bytes/s): {size * 10 / baud * 1e3:.2f} ms a frame, "
                  f"at most {baud / 10 / size:,.0f} messages/s")
        ok &= n == len(msgs)
    return 0 if ok else 1


def spiked(image: np.ndarray, outline: np.ndarray, lip_mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A copy of a synthetic frame with a lip-coloured blob (radius 3-5 px) touching its lower lip
    from below, somewhere in the middle 80 % of its width: a red shadow or a crumb, not lip."""
    img = image.copy()
    colour = tuple(float(v) for v in np.median(img[lip_mask], axis=0))
    lower = outline[outline[:, 1] > outline[:, 1].mean()]
    x0, x1 = outline[:, 0].min(), outline[:, 0].max()
    x = x0 + rng.uniform(0.1, 0.9) * (x1 - x0)
    y = lower[np.argmin(np.abs(lower[:, 0] - x)), 1]
    radius = int(rng.integers(3, 6))
    cv2.circle(img, (int(round(x)), int(round(y + radius - 1))), radius, colour, -1, cv2.LINE_AA)
    return img


def main_bench_shapefit(args: argparse.Namespace) -> int:
    """Contours without and with the calibration's shape prior and the lip shape model, on clean frames
    and frames with a spike."""
    from lipcap.calibration.shape import fit_shape_model
    from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
    from lipcap.hil_sim.synth import generate_sequence

    from .metrics import point_to_polyline_distance

    train = list(generate_sequence(40, seed=101, subject=args.subject))
    calib = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask)
                                  for k, f in enumerate(train[:15])]).calibration
    plain = Extractor(calib, adapt_lighting=False, shape_prior=None)
    prior = Extractor(calib, adapt_lighting=False)  # the calibration's shape prior, if it kept one
    model = fit_shape_model([plain(f.image).contour for f in train], calib, n_components=3)
    fitted = Extractor(calib, adapt_lighting=False, shape_model=model)
    rng = np.random.default_rng(5)
    chains = [("column scan", plain)] + ([("shape prior", prior)] if calib.shape_prior is not None else []) + [
        ("shape model", fitted)]
    scores = {(n, kind): ([], []) for n, _ in chains for kind in ("clean", "spiked")}
    fit_ms = {"shape prior": [], "shape model": []}
    test = generate_sequence(args.frames, seed=202, subject=args.subject)
    for f in tqdm(test, total=args.frames, unit="frame", file=sys.stderr, desc="frames", disable=None):
        for kind, img in (("clean", f.image), ("spiked", spiked(f.image, f.outline, f.lip_mask, rng))):
            for name, ex in chains:
                parts: dict = {}
                r = ex(img, timings=parts)
                if not r.found:
                    continue
                scores[(name, kind)][0].append(contour_error(r.contour, f.outline))
                scores[(name, kind)][1].append(point_to_polyline_distance(r.contour, f.outline).max())
                if "shape_fit" in parts and name in fit_ms:
                    fit_ms[name].append(parts["shape_fit"] * 1e3)
    print(f"lipcap bench shapefit — synthetic subject {args.subject}, {args.frames} test frames, each also with "
          "a lip-coloured blob touching the lower lip; model: 3 components from 40 frames of another sequence; "
          + (f"prior: {len(calib.shape_prior.std)} directions from the 15 calibration frames' mask outlines"
             if calib.shape_prior is not None else "the calibration kept no shape prior"))
    print(f"  {'contour':<13}{'frames':<8}{'median px':>10}{'worst point p50':>17}{'p95':>8}{'max':>8}")
    out = {}
    for (name, kind), (err, worst) in scores.items():
        e, w = np.asarray(err), np.asarray(worst)
        row = {"median_px": float(np.median(e)), "worst_p50_px": float(np.median(w)),
               "worst_p95_px": float(np.percentile(w, 95)), "worst_max_px": float(w.max()), "found": int(e.size)}
        out[f"{name}/{kind}"] = row
        print(f"  {name:<13}{kind:<8}{row['median_px']:>10.3f}{row['worst_p50_px']:>17.2f}"
              f"{row['worst_p95_px']:>8.2f}{row['worst_max_px']:>8.2f}")
    ms = {k: float(np.median(v)) for k, v in fit_ms.items() if v}
    print("  fit: " + ", ".join(f"{k} median {v:.3f} ms/frame" for k, v in ms.items()))
    if args.json:
        atomic_write(args.json, json.dumps({"rows": out, "shape_fit_ms": ms.get("shape model"),
                                            "shape_prior_ms": ms.get("shape prior")}, indent=2) + "\n")
    return 0
