"""``lipcap bench automasks``: automatic lip masks against true and hand-drawn ones.

Synthetic: for each subject, 15 frames of one sequence get automatic masks (IoU against
the true masks); thresholds calibrated from them and from the true masks are scored on
100 frames of another sequence (contour error, lips found). Real: the py-feat clip's
hand-annotated frames, cropped to the view a head rig would give (the annotations'
union, widened ×1.8, 4:3); each annotated frame is held out in turn and the others
calibrate it, once from the hand-drawn masks and once from automatic masks.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from lipcap.errors import DatasetError
from lipcap.host.extract import Extractor
from lipcap.host.metrics import contour_error, mask_iou

from .auto_masks import auto_lip_masks
from .thresholds import LabelledFrame, calibrate_thresholds


def _score(calib, frames):
    ext = Extractor(calib)
    errs = []
    for f in frames:
        res = ext(f.image)
        if res.found:
            errs.append(contour_error(res.contour, f.outline))
    return np.asarray(errs)


def synthetic_rows(subjects=(0, 1, 2, 3), n_calib=15, n_test=100):
    from lipcap.hil_sim.synth import generate_sequence

    rows = []
    for s in subjects:
        train = list(generate_sequence(n_calib, seed=101, subject=s))
        test = list(generate_sequence(n_test, seed=202, subject=s))
        auto = auto_lip_masks([f.image for f in train])
        ious = [mask_iou(a, f.lip_mask) for a, f in zip(auto.masks, train)]
        by_hand = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask) for k, f in enumerate(train)])
        by_auto = calibrate_thresholds([LabelledFrame(str(k), f.image, m) for k, (f, m) in
                                        enumerate(zip(train, auto.masks))])
        e_true, e_auto = _score(by_hand.calibration, test), _score(by_auto.calibration, test)
        rows.append({"subject": s, "iou_mean": float(np.mean(ious)), "iou_min": float(np.min(ious)),
                     "confidence_min": float(min(auto.confidence)),
                     "true_masks_median_px": float(np.median(e_true)), "true_masks_found": e_true.size / n_test,
                     "auto_masks_median_px": float(np.median(e_auto)), "auto_masks_found": e_auto.size / n_test})
    return rows


def rig_view(annotations, frame_shape):
    """The (x0, y0, w, h) window a head rig would show: the outlines' union widened ×1.8, 4:3."""
    pts = np.concatenate([a.outer for a in annotations])
    (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
    w = (x1 - x0) * 1.8
    h = w * 0.75
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    X0, Y0 = max(int(cx - w / 2), 0), max(int(cy - h / 2), 0)
    return X0, Y0, min(int(w), frame_shape[1] - X0), min(int(h), frame_shape[0] - Y0)


#: The real sets the bench scores (not the portraits: five people, one photo each, share no
#: calibration).
REAL_SETS = ("py-feat", "FG-NET", "selfie")


def load_real_set(name: str, cache=None):
    """``(frames, annotations)`` of one real set: the py-feat clip (frames by number), the FG-NET
    stills (rig-like views round the mouth, :func:`lipcap.hil_sim.footage.rig_views`) or the
    py-feat selfie's annotated frames (fetched on first use: DatasetError when that fails)."""
    from lipcap.hil_sim import footage

    if name == "py-feat":
        return footage.read_video(footage.fetch_clip(cache)), footage.load_annotations()
    if name == "FG-NET":
        return footage.rig_views(footage.read_stills(footage.fetch_stills(cache)),
                                 footage.load_annotations(footage.STILL_ANNOTATIONS))
    anns = footage.load_annotations(footage.SELFIE_ANNOTATIONS)
    return footage.read_frames(footage.fetch_selfie(cache), [a.frame for a in anns]), anns


def real_sets(cache=None):
    """``(name, frames, annotations)`` of each of :data:`REAL_SETS`."""
    for name in REAL_SETS:
        yield (name, *load_real_set(name, cache))


def real_rows(cache=None, sets=None):
    """Per annotated frame of each real set: the automatic mask's IoU against the hand-drawn one and
    the held-out contour error (% of the lip width) calibrated from hand and from automatic masks."""
    from lipcap.hil_sim.footage import by_placement, frame_shape

    rows = []
    for name, frames, all_anns in (sets if sets is not None else real_sets(cache)):
        shape = frame_shape(frames)
        for place, anns in by_placement(all_anns).items():
            if len(anns) < 2:
                continue  # nothing to calibrate on for a lone frame
            # One rig view per placement: the mouth sits elsewhere in another placement's frames.
            x0, y0, w, h = rig_view(anns, shape)
            auto = auto_lip_masks([frames[a.frame][y0 : y0 + h, x0 : x0 + w] for a in anns])
            auto_full = []
            for m in auto.masks:
                full = np.zeros(shape, bool)
                full[y0 : y0 + h, x0 : x0 + w] = m
                auto_full.append(full)
            for i, a in enumerate(anns):
                iou = mask_iou(auto_full[i], a.mask(shape))
                errs = {}
                for kind in ("hand", "auto"):
                    train = [LabelledFrame(str(b.frame), frames[b.frame],
                                           b.mask(shape) if kind == "hand" else auto_full[j])
                             for j, b in enumerate(anns) if j != i]
                    calib = calibrate_thresholds(train).calibration
                    res = Extractor(calib)(frames[a.frame])
                    errs[kind] = 100 * contour_error(res.contour, a.outer) / a.width if res.found else None
                rows.append({"set": name, "frame": a.frame, "placement": place, "iou": iou,
                             "confidence": auto.confidence[i], "hand_pct": errs["hand"], "auto_pct": errs["auto"]})
    return rows


def main_bench_automasks(args: argparse.Namespace) -> int:
    print("synthetic (15 calibration frames, 100 test frames of another sequence, per subject):")
    print(f"{'subject':>7} {'IoU mean':>9} {'IoU min':>8} {'true masks: median px':>22} {'found':>6} "
          f"{'auto masks: median px':>22} {'found':>6}")
    for r in synthetic_rows():
        print(f"{r['subject']:>7} {r['iou_mean']:9.3f} {r['iou_min']:8.3f} {r['true_masks_median_px']:22.3f} "
              f"{100 * r['true_masks_found']:5.0f}% {r['auto_masks_median_px']:22.3f} "
              f"{100 * r['auto_masks_found']:5.0f}%")
    if args.no_footage:
        return 0
    rows = []
    for name in REAL_SETS:  # a set that cannot be fetched is skipped, the others still scored
        try:
            loaded = load_real_set(name, args.cache)
        except DatasetError as exc:
            print(f"real footage {name} skipped: {exc}", file=sys.stderr)
            continue
        rows += real_rows(sets=[(name, *loaded)])
    if not rows:
        return 0
    print("real (py-feat clip, FG-NET stills and py-feat selfie, each annotated frame held out within its placement; "
          "error in % of the lip width against the annotators' consensus):")
    print(f"{'set':>7} {'frame':>5} {'placement':>9} {'IoU':>6} {'conf':>5} {'hand masks':>11} {'auto masks':>11}")
    fmt = lambda v: f"{v:10.2f}%" if v is not None else "  not found"  # noqa: E731
    for r in rows:
        print(f"{r['set']:>7} {r['frame']:>5} {r['placement']:>9} {r['iou']:6.3f} {r['confidence']:5.2f} "
              f"{fmt(r['hand_pct'])} {fmt(r['auto_pct'])}")
    for name in dict.fromkeys(r["set"] for r in rows):
        mine = [r for r in rows if r["set"] == name]
        hand = [r["hand_pct"] for r in mine if r["hand_pct"] is not None]
        auto = [r["auto_pct"] for r in mine if r["auto_pct"] is not None]
        if hand and auto:
            print(f"{name} mean: hand {np.mean(hand):.2f} %, auto {np.mean(auto):.2f} % of the lip width "
                  f"(ratio {np.mean(auto) / np.mean(hand):.2f}; found {len(hand)}/{len(mine)} vs "
                  f"{len(auto)}/{len(mine)}); auto mask IoU mean {np.mean([r['iou'] for r in mine]):.3f}")
    return 0
