"""``lipcap demo``: the embedded default, run on the bundled recording with no OAK.

At this stage of the project this is the host side alone (no DepthAI graph,
serial link or puppet display yet):

1. calibrate thresholds on a few of the recording's masks;
2. extract the outer contour of every frame and score it against the true
   outlines (on the frames not used for calibration);
3. fit the lip shape model on the extracted contours;
4. fit the mapping onto the bundled dog from the recording's key frames;
5. write what a person wants to look at into the output folder.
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
from lipcap.calibration.mapping import fit_mapping, key_frame_coefficients
from lipcap.calibration.shape import fit_shape_model
from lipcap.calibration.shape_report import shape_report
from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
from lipcap.hil_sim.recording import bundled_recording, open_recording
from lipcap.host.extract import Extractor
from lipcap.host.extract_cli import contour_line
from lipcap.host.frame_source import iter_frames, list_images, read_image
from lipcap.host.metrics import contour_error
from lipcap.puppet.character import Character, default_character_path

from .overlay import overlay

CALIBRATION_FRAMES = 12
LIP_COMPONENTS = 3


def _calibrate(rec, files):
    step = max(1, len(files) // CALIBRATION_FRAMES)
    idx = sorted(set(range(0, len(files), step)[:CALIBRATION_FRAMES]))
    samples = [LabelledFrame(files[k].name, read_image(files[k]),
                             read_mask(rec.masks_dir / f"{files[k].stem}.png")) for k in idx]
    return calibrate_thresholds(samples, source=str(rec.path)), set(idx)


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


def _side_by_side(out, rec, results, by_index, characters, character, truth) -> str:
    """Write side_by_side.mp4 (the frame with its contour | the dog); a reason when it cannot."""
    if characters is None:
        return "no mapping (the recording has no key frames)"
    from lipcap.puppet.gl import DisplayError, Offscreen, headless_context
    from lipcap.puppet.scene import PuppetScene

    try:
        ctx = headless_context()
    except DisplayError as exc:
        return str(exc)
    scene = PuppetScene(ctx, character)
    writer = None
    pose = character.neutral_coefficients
    for frame, res in results:
        if res is None:
            continue
        k = by_index.get(frame.index)
        if k is not None:
            pose = characters[k]
        left = overlay(frame.image, res.contour, truth.get(frame.name), scale=2, label=f"frame {frame.index}")
        size = (left.shape[1], left.shape[0])
        if writer is None:
            target = Offscreen(ctx, size)
            writer = cv2.VideoWriter(str(out / "side_by_side.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                                     rec.fps, (2 * size[0], size[1]))
        target.use()
        scene.draw(pose, size)
        writer.write(np.hstack([left, cv2.cvtColor(target.read(), cv2.COLOR_RGB2BGR)]))
    if writer is not None:
        writer.release()
    return "side_by_side.mp4"


def main_demo(args: argparse.Namespace) -> int:
    rec = open_recording(args.recording or bundled_recording())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = list_images(rec.frames_dir)
    truth_lines = rec.truth()
    truth = {t["file"]: t["outline"] for t in truth_lines}
    opening = np.array([t.get("opening", np.nan) for t in truth_lines], dtype=float)

    result, calib_idx = _calibrate(rec, files)
    calib = result.calibration
    calib.save(out / "calib.json")
    print(f"calibrated on {len(calib_idx)} frames: mean IoU {calib.mean_iou:.3f}", file=sys.stderr)

    extractor = Extractor(calib)
    results, errors, times, sheet = [], [], [], []
    writer = None
    for frame in tqdm(iter_frames(rec.frames_dir), total=len(files), unit="frame",
                      file=sys.stderr, desc="demo", disable=None):
        if frame.image is None:
            results.append((frame, None))
            continue
        t0 = time.perf_counter()
        res = extractor(frame.image)
        times.append(time.perf_counter() - t0)
        results.append((frame, res))
        true = truth.get(frame.name)
        err = None
        if res.found and true is not None and frame.index not in calib_idx:
            err = contour_error(res.contour, true)
            errors.append(err)
        label = f"frame {frame.index}" + (f"  error {err:.2f} px" if err is not None else "")
        if not res.found:
            label += "  no lips"
        img = overlay(frame.image, res.contour, true, scale=2, label=label)
        if writer is None:
            h, w = img.shape[:2]
            writer = cv2.VideoWriter(str(out / "overlay.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), rec.fps, (w, h))
        writer.write(img)
        if frame.index % max(1, len(files) // 6) == 3 and len(sheet) < 6:  # held-out frames
            sheet.append(img)
    if writer is not None:
        writer.release()
    if sheet:
        while len(sheet) % 3:
            sheet.append(np.zeros_like(sheet[0]))
        cv2.imwrite(str(out / "overlay.png"), np.vstack([np.hstack(sheet[i : i + 3]) for i in range(0, len(sheet), 3)]))

    # Shape model and mapping onto the dog.
    found = [(f, r) for f, r in results if r is not None and r.found]
    found_idx = np.array([f.index for f, _ in found])
    contours = np.stack([r.contour for _, r in found])
    model = fit_shape_model(contours, calib, n_components=LIP_COMPONENTS, source=str(rec.path))
    model.save(out / "lip_model.npz")
    shape_report(model, out / "lip_model.png")
    alphas = model.project_many(contours)
    character = Character.load(default_character_path())
    mapping = _fit_mapping(rec, extractor, model, character)
    characters = None
    if mapping is not None:
        mapping.save(out / "mapping.json")
        characters = np.stack([mapping.apply(a) for a in alphas])
    by_index = {int(i): k for k, i in enumerate(found_idx)}
    with (out / "contours.jsonl").open("w") as fh:
        for frame, res in results:
            if res is None:
                fh.write(json.dumps(contour_line(frame.index, frame.name, False, error=frame.error)) + "\n")
                continue
            k = by_index.get(frame.index)
            line = contour_line(frame.index, frame.name, res.found, res.contour,
                                coefficients=None if k is None else alphas[k])
            if k is not None and characters is not None:
                line["character"] = [round(float(v), 5) for v in characters[k]]
            fh.write(json.dumps(line) + "\n")
    _plot_coefficients(out / "coefficients.png", alphas, characters, opening, found_idx)
    puppet_note = _side_by_side(out, rec, results, by_index, characters, character, truth)
    r_open = None
    if characters is not None and np.isfinite(opening).all():
        r_open = float(np.corrcoef(characters[:, 0], opening[found_idx])[0, 1])

    e = np.asarray(errors)
    t = np.asarray(times) * 1e3
    summary = {
        "recording": str(rec.path),
        "frames": len(files),
        "lips_found": len(found),
        "calibration_frames": len(calib_idx),
        "calibration_mean_iou": round(float(calib.mean_iou), 4),
        "scored_frames": int(e.size),
        "contour_error_px": {"median": round(float(np.median(e)), 4) if e.size else None,
                             "p95": round(float(np.percentile(e, 95)), 4) if e.size else None,
                             "max": round(float(e.max()), 4) if e.size else None},
        "lip_model_explained_variance": [round(float(v), 4) for v in model.explained_variance_ratio[:LIP_COMPONENTS]],
        "mapping_key_residual_sd": None if mapping is None else [round(v, 3) for v in mapping.meta["residual"]],
        "pearson_r_dog_jaw_vs_true_opening": None if r_open is None else round(r_open, 4),
        "host_ms_per_frame": {"median": round(float(np.median(t)), 3) if t.size else None,
                              "p99": round(float(np.percentile(t, 99)), 3) if t.size else None},
        "puppet_video": puppet_note,
        "stage": "offline: frames are read from files and the puppet is rendered from the mapped "
                 "coefficients; the live chain through the simulated device and a pty is not joined yet",
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"frames {summary['frames']}, lips found in {len(found)}; contour error on {e.size} held-out "
          f"frames: median {summary['contour_error_px']['median']} px, p95 "
          f"{summary['contour_error_px']['p95']} px; host time median "
          f"{summary['host_ms_per_frame']['median']} ms/frame (this process, not a benchmark)")
    if r_open is not None:
        print(f"lip model explains {', '.join(f'{100 * v:.1f} %' for v in summary['lip_model_explained_variance'])}; "
              f"the dog's first coefficient follows the true lip opening with Pearson r = {r_open:.3f}")
    print(f"wrote {out}/side_by_side.mp4, overlay.mp4, overlay.png, coefficients.png, lip_model.png, "
          "contours.jsonl, calib.json, lip_model.npz, mapping.json, summary.json"
          if puppet_note == "side_by_side.mp4" else f"puppet video skipped: {puppet_note}")
    return 0
