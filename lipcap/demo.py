"""``lipcap demo``: the embedded default, the whole product on the bundled recording, no OAK.

1. **Calibrate** from the recording (what a user does once per speaker): thresholds from
   automatic lip masks of a dozen frames (no painting; their IoU against the recording's
   true masks is printed), the lip shape model from every frame's contour (contour
   error scored against the true outlines on the frames not used for calibration), the
   mapping onto the bundled dog from the recording's key frames. With ``--profile`` (from
   ``lipcap enroll``) this step is skipped and the profile drives the run.
2. **Run live**: the simulated device plays the recording through its DepthAI graph into
   ``lipcap run``, which sends the dog's coefficients over a pty serial link at 115200
   baud to ``lipcap display`` in another process (:func:`lipcap.live.run_chain`). With
   no screen the display renders headless and the demo writes ``side_by_side.mp4``
   (the input frame with its extracted contour | the puppet as drawn); with a screen the
   window opens instead.
3. **Summarise** rates and latency (printed, and ``summary.json``).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from lipcap.calibration.dataset import read_mask
from lipcap.calibration.mapping import fit_mapping, key_frame_coefficients
from lipcap.calibration.shape import fit_shape_model
from lipcap.calibration.shape_report import shape_report
from lipcap.calibration.thresholds import calibrate_thresholds
from lipcap.calibration.auto_masks import auto_labelled
from lipcap.hil_sim.recording import bundled_recording, open_recording
from lipcap.host.extract import Extractor
from lipcap.host.frame_source import iter_frames, list_images, read_image
from lipcap.host.metrics import contour_error, mask_iou
from lipcap.live import CALIB, LIP_MODEL, MAPPING, drawn_frames, opening_pairs, run_chain
from lipcap.outputs import atomic_dir
from lipcap.puppet.character import Character, default_character_path

from .overlay import overlay

CALIBRATION_FRAMES = 12
LIP_COMPONENTS = 3


def _calibrate(rec, files):
    """Thresholds from automatic masks of a dozen frames (no painting), and the masks' IoU against
    the recording's true masks where it has them."""
    step = max(1, len(files) // CALIBRATION_FRAMES)
    idx = sorted(set(range(0, len(files), step)[:CALIBRATION_FRAMES]))
    samples, _ = auto_labelled([files[k].name for k in idx], [read_image(files[k]) for k in idx])
    ious = [mask_iou(f.mask, read_mask(rec.masks_dir / f"{Path(f.name).stem}.png")) for f in samples
            if (rec.masks_dir / f"{Path(f.name).stem}.png").is_file()]
    return calibrate_thresholds(samples, source=str(rec.path)), set(idx), ious


def _fit_mapping(rec, extractor, model, character):
    """The mapping from the recording's key frames, or None when it has none."""
    keyed = []
    for name in character.key_names:
        matches = sorted(rec.keys_dir.glob(f"{name}.*")) if rec.keys_dir.is_dir() else []
        if not matches:
            return None
        keyed.append((name, matches[0].name, read_image(matches[0])))
    a_lip, s = key_frame_coefficients(extractor, model, keyed, character.key_names)
    return fit_mapping(a_lip, s, character.coefficients[:2],
                       meta={"lip_model": model.identity(), "character": character.identity()})


def _plot_coefficients(path, alphas, characters, opening, found_idx):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True, constrained_layout=True)
    for i in range(alphas.shape[1]):
        axes[0].plot(found_idx, alphas[:, i], lw=1.2, label=f"α{i + 1}")
    axes[0].set_ylabel("lip coefficients (SD)")
    axes[0].legend(ncol=alphas.shape[1], fontsize=8)
    if characters is not None:
        for i in range(characters.shape[1]):
            axes[1].plot(found_idx, characters[:, i], lw=1.2, label=f"α_cg{i + 1} (dog)")
    if opening is not None:
        ax2 = axes[1].twinx()
        ax2.plot(np.arange(opening.size), opening, color="0.5", lw=1, ls="--", label="true opening (px)")
        ax2.set_ylabel("true lip opening (px)", color="0.4")
    axes[1].set_ylabel("character coefficients (SD)")
    axes[1].set_xlabel("frame")
    axes[1].legend(fontsize=8, loc="upper left")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _side_by_side(out: Path, live, files, truth, fps: float) -> int:
    """side_by_side.mp4 from the live run: the puppet as drawn beside the source frame whose pose
    it shows, with that frame's extracted contour. The display draws whenever a pose arrives, so
    its frames are resampled onto a steady ``fps`` clock by their draw times.
    Returns the number of video frames written."""
    drawn = list(drawn_frames(live))
    if not drawn:
        return 0
    writer = None
    n = 0
    i = -1
    source = puppet = None
    for k in range(int(drawn[-1][0]["t"] * fps) + 1):
        t = k / fps
        moved = False
        while i + 1 < len(drawn) and drawn[i + 1][0]["t"] <= t:
            i += 1
            moved = True
            line = drawn[i][2]
            if line is not None:
                j = line["frame"] % len(files)
                contour = np.array(line["contour"]) if "contour" in line else None
                source = overlay(read_image(files[j]), contour, truth.get(files[j].name), scale=2,
                                 label=f"frame {j}  {line['state']}")
        if i < 0:
            continue
        if moved:
            puppet = cv2.imread(str(drawn[i][1]))
        left = source if source is not None else np.zeros_like(puppet)  # nothing shown yet
        right = puppet if puppet.shape[:2] == left.shape[:2] else cv2.resize(puppet, (left.shape[1], left.shape[0]))
        if writer is None:
            writer = cv2.VideoWriter(str(out / "side_by_side.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                     (2 * left.shape[1], left.shape[0]))
        writer.write(np.hstack([left, right]))
        n += 1
    if writer is not None:
        writer.release()
    return n


def _truth(rec):
    """The recording's frame files, true outlines by file name, and true lip opening per frame."""
    lines = rec.truth()
    return (list_images(rec.frames_dir), {t["file"]: t["outline"] for t in lines},
            np.array([t.get("opening", np.nan) for t in lines], dtype=float))


def calibrate_from_recording(rec, out: Path):
    """Step 1: calibration, shape model and mapping from a recording with masks, true outlines
    and key frames; writes calib.json, lip_model.npz, mapping.json and figures into ``out``.
    Returns (model, mapping or None, a dict of figures for the summary)."""
    files, truth, opening = _truth(rec)
    result, calib_idx, auto_ious = _calibrate(rec, files)
    calib = result.calibration
    calib.save(out / CALIB)
    print(f"calibrated on {len(calib_idx)} frames with automatic masks"
          + (f" (IoU against the true masks: mean {np.mean(auto_ious):.3f}, min {np.min(auto_ious):.3f})"
             if auto_ious else "") + f"; thresholds reproduce them with mean IoU {calib.mean_iou:.3f}", file=sys.stderr)
    extractor = Extractor(calib)
    results, errors, sheet = [], [], []
    for frame in tqdm(iter_frames(rec.frames_dir), total=len(files), unit="frame",
                      file=sys.stderr, desc="calibrate", disable=None):
        if frame.image is None:
            continue
        res = extractor(frame.image, t=frame.index / rec.fps)
        results.append((frame, res))
        true = truth.get(frame.name)
        err = None
        if res.found and true is not None and frame.index not in calib_idx:
            err = contour_error(res.contour, true)
            errors.append(err)
        if frame.index % max(1, len(files) // 6) == 3 and len(sheet) < 6:  # held-out frames
            label = f"frame {frame.index}" + (f"  error {err:.2f} px" if err is not None else "")
            sheet.append(overlay(frame.image, res.contour, true, scale=2, label=label))
    if sheet:
        while len(sheet) % 3:
            sheet.append(np.zeros_like(sheet[0]))
        cv2.imwrite(str(out / "overlay.png"), np.vstack([np.hstack(sheet[i : i + 3]) for i in range(0, len(sheet), 3)]))

    found = [(f, r) for f, r in results if r.found]
    found_idx = np.array([f.index for f, _ in found])
    contours = np.stack([r.contour for _, r in found])
    model = fit_shape_model(contours, calib, n_components=LIP_COMPONENTS, source=str(rec.path))
    model.save(out / LIP_MODEL)
    shape_report(model, out / "lip_model.png")
    alphas = model.project_many(contours)
    character = Character.load(default_character_path())
    mapping = _fit_mapping(rec, extractor, model, character)
    characters = None
    if mapping is not None:
        mapping.save(out / MAPPING)
        characters = np.stack([mapping.apply(a) for a in alphas])
    _plot_coefficients(out / "coefficients.png", alphas, characters, opening, found_idx)
    e = np.asarray(errors)
    figures = {
        "calibration_frames": len(calib_idx),
        "auto_mask_iou_vs_true": {"mean": _r(np.mean(auto_ious)), "min": _r(np.min(auto_ious))} if auto_ious else None,
        "calibration_mean_iou": round(float(calib.mean_iou), 4),
        "lighting_follows": None if calib.lighting is None else
        [round(1 / calib.lighting.gain_max, 3), round(1 / calib.lighting.gain_min, 3)],
        "lips_found": len(found),
        "scored_frames": int(e.size),
        "contour_error_px": {"median": _r(np.median(e)) if e.size else None,
                             "p95": _r(np.percentile(e, 95)) if e.size else None,
                             "max": _r(e.max()) if e.size else None},
        "lip_model_explained_variance": [_r(v) for v in model.explained_variance_ratio[:LIP_COMPONENTS]],
        "mapping_key_residual_sd": None if mapping is None else [round(v, 3) for v in mapping.meta["residual"]],
    }
    if characters is not None and opening.size and np.isfinite(opening).all():
        # Offline, before any link or display: the mapped coefficient against the true opening.
        figures["pearson_r_dog_jaw_vs_true_opening"] = _r(np.corrcoef(characters[:, 0], opening[found_idx])[0, 1])
    return model, mapping, figures


def _r(v, nd=4):
    return round(float(v), nd)


def _screen() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _earlier_demo(folder: Path) -> bool:
    return (folder / "summary.json").is_file() or (folder / CALIB).is_file()


def main_demo(args: argparse.Namespace) -> int:
    rec = open_recording(args.recording or bundled_recording())
    # Written beside --out and put in place when complete: an interrupted re-run leaves the
    # earlier demo's folder as it was.
    with atomic_dir(args.out, looks_like_ours=_earlier_demo) as out:
        summary = _demo(args, rec, out)
    _print_summary(Path(args.out), summary)
    return 0


def _demo(args: argparse.Namespace, rec, out: Path) -> dict:
    files, truth, opening = _truth(rec)
    models = out
    if args.profile:
        from lipcap.host.mapping import Mapping
        from lipcap.profile import load_profile

        prof = load_profile(args.profile)
        models, mapping = prof.path, Mapping.load(prof.mapping)
        figures = {"profile": str(prof.path), **prof.meta.get("enrolment", {})}
    else:
        model, mapping, figures = calibrate_from_recording(rec, out)
    summary = {"recording": str(rec.path), "frames": len(files), "calibration": figures}
    if mapping is None:
        summary["live"] = "skipped: the recording has no key frames to map the dog from"
        print("live run skipped: the recording has no key frames (keys/) to fit the mapping onto the dog")
    else:
        headless = args.headless or not _screen()
        display_fps = 2 * rec.fps  # between poses the puppet is drawn at twice the camera rate
        live_dir = out / "live"
        shutil.rmtree(live_dir, ignore_errors=True)
        print(f"live: simulated device → lipcap run → pty serial 115200 baud → lipcap display "
              f"({'headless' if headless else 'window'}) …", file=sys.stderr)
        if headless:
            live = run_chain(models, live_dir, rec.path, run_args=["--contours"],
                             display_args=["--pace", "message", "--fps", f"{display_fps:g}", "--size", "640x480",
                                           "--out", str(live_dir / "frames")])
        else:  # the recording plays in a loop until the window is closed
            print("the puppet window is open: close it (or press Esc) to finish", file=sys.stderr)
            live = run_chain(models, live_dir, rec.path, run_args=["--loop"], display_args=["--fps", "60"],
                             headless=False, until="display", timeout_s=24 * 3600)
        summary["live"] = _live_figures(live, opening, display_fps, headless)
        if headless:
            n = _side_by_side(out, live, files, truth, display_fps)
            summary["live"]["side_by_side_frames"] = n
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _live_figures(live, opening, display_fps: float, headless: bool) -> dict:
    st = live.run_stats or {}
    lat = np.array([e["latency_ms"] for e in live.display_log if "latency_ms" in e])
    fig = {
        "display": "headless (EGL)" if headless else "window",
        "source_fps": st.get("source_fps"),
        "processed_fps": st.get("processed_fps"),
        "frames": st.get("frames"),
        "lips_found": st.get("lips_found"),
        "dropped": st.get("dropped"),
        "capture_to_sent_ms": st.get("capture_to_sent_ms"),
        "stage_ms": st.get("stage_ms"),
        "display_frames": len(live.display_log),
        "display_fps_target": display_fps,
        # The display draws each pose as it arrives; pixels = after the frame is read back.
        "capture_to_pixels_ms": {"p50": _r(np.median(lat), 2), "p99": _r(np.percentile(lat, 99), 2)}
        if lat.size else None,
        "non_finite_on_wire": int(sum(not np.all(np.isfinite(line.get("character", [0])))
                                      for line in live.run_lines)),
    }
    if headless and opening.size and np.isfinite(opening).all():  # recordings with a true opening
        rendered, true = opening_pairs(live, opening)
        if rendered.size > 2:
            fig["pearson_r_rendered_mouth_vs_true_opening"] = _r(np.corrcoef(rendered, true)[0, 1])
    return fig


def _print_summary(out: Path, summary: dict) -> None:
    c = summary["calibration"]
    if "profile" in c:
        print(f"calibration: the profile {c['profile']} (enrolled from {c.get('frames')} frames; lips found in "
              f"{100 * c.get('lips_found_share', 0):.1f} %, key residuals {c.get('mapping_key_residual_sd')} SD)")
    else:
        am = c.get("auto_mask_iou_vs_true")
        print(f"calibration: automatic lip masks on {c['calibration_frames']} frames"
              + (f" (IoU against the true masks mean {am['mean']}, min {am['min']})" if am else "")
              + f", thresholds reproduce them with IoU {c['calibration_mean_iou']}; contour "
              f"error on {c['scored_frames']} held-out frames median {c['contour_error_px']['median']} px, p95 "
              f"{c['contour_error_px']['p95']} px; lip model explains "
              + ", ".join(f"{100 * v:.1f} %" for v in c["lip_model_explained_variance"])
              + (f"; dog's first coefficient vs true opening r = {c['pearson_r_dog_jaw_vs_true_opening']:.3f}"
                 if "pearson_r_dog_jaw_vs_true_opening" in c else ""))
    live = summary["live"]
    if isinstance(live, dict):
        cs, cp = live["capture_to_sent_ms"] or {}, live["capture_to_pixels_ms"]
        pixels = ("capture→pixels not measured in a window (headless only)" if cp is None else
                  f"capture→pixels p50 {cp['p50']} / p99 {cp['p99']} ms (drawn as each pose arrives)")
        print(f"live ({live['display']}): {live['frames']} frames at {live['processed_fps']} fps "
              f"(source {live['source_fps']:g} fps), lips in {live['lips_found']}, dropped {live['dropped']}; "
              f"capture→sent p50 {cs.get('p50')} / p99 {cs.get('p99')} ms; {pixels}")
        if "pearson_r_rendered_mouth_vs_true_opening" in live:
            print(f"the dog's mouth, measured in the rendered frames, follows the true lip opening: "
                  f"Pearson r = {live['pearson_r_rendered_mouth_vs_true_opening']:.3f}")
        if "side_by_side_frames" in live:
            print(f"wrote {out / 'side_by_side.mp4'} ({live['side_by_side_frames']} frames: input | puppet)")
    models = ("" if "profile" in c else
              ", calib.json, lip_model.npz, mapping.json, overlay.png, coefficients.png, lip_model.png")
    print(f"wrote {out}/summary.json{models}" + (", live/ (run.jsonl, run_stats.json, display.jsonl, frames/)"
                              if isinstance(live, dict) else ""))
