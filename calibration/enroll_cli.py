"""``lipcap enroll``: a speaker profile from one prompted session (see :mod:`.enroll`)."""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from lipcap import __version__
from lipcap.errors import ConfigError, DatasetError, LipcapError
from lipcap.outputs import atomic_dir, is_recording
from lipcap.preview import PreviewView
from lipcap.preview_live import open_preview
from lipcap.profile import FILES, is_profile, write_profile_json

from .auto_masks import evenly_spaced
from .dataset import write_mask
from .enroll import Enrolment, enroll
from .schedule import Schedule, load_schedule, schedule_from_json, schedule_json


def _bar(it, total, desc):
    return tqdm(it, total=total, desc=desc, unit="frame", file=sys.stderr, disable=None)


def session_path(profile: Path) -> Path:
    """Where a live session is recorded: beside the profile, ``<profile>.session``."""
    return profile.with_name(profile.name + ".session")


class ProvisionalContour:
    """The live contour of an enrolment preview, before the session has given a calibration.

    Called in the preview's thread with each view it shows (never in the recording loop). It
    keeps frames of the schedule's first step (at rest); when that step ends, a background thread
    finds their lip masks automatically and fits the HSI box to them (1.4 s on an idle 2-core
    machine, over 6 s beside two busy processes; :attr:`ready` is set when it ends, either way);
    from then on each view gets the contour extracted with that provisional calibration. If the
    rest frames show no lips, the preview says so once on stderr and shows no contour; the
    enrolment itself does not depend on it.
    """

    KEEP = 12  # frames kept from the first step; 3 of them, evenly spaced, are calibrated on

    def __init__(self, first_step: str) -> None:
        self.first_step = first_step
        self.images: list[np.ndarray] = []
        self.extractor = None
        self.note: str | None = None
        self.ready = threading.Event()  # set once the calibration has ended, either way
        self._thread: threading.Thread | None = None

    def _calibrate(self, images) -> None:
        from lipcap.host.extract import Extractor

        from .auto_masks import MIN_CONFIDENCE, AutoMaskConfig, auto_lip_masks
        from .thresholds import LabelledFrame, calibrate_thresholds

        try:
            # Quick settings (no GrabCut, the HSI box): under 2 s here, good enough to watch; the
            # enrolment fits its own masks and classifier on the whole session afterwards.
            found = auto_lip_masks(images, AutoMaskConfig(grabcut_iters=0))
            kept = [LabelledFrame(f"rest{k}", img, m) for k, (img, m, c)
                    in enumerate(zip(images, found.masks, found.confidence)) if c >= MIN_CONFIDENCE]
            if not kept:
                raise DatasetError(f"the rest step's lips were not found with confidence ≥ {MIN_CONFIDENCE}")
            ext = Extractor(calibrate_thresholds(kept, source="enrolment preview", classifier="hsi-box").calibration)
            ext(images[-1])  # builds the lookup table here, not in the preview's thread
            self.extractor = ext
        except LipcapError as exc:
            self.note = str(exc)
            print(f"lipcap enroll: preview: no provisional contour ({exc})", file=sys.stderr)
        finally:
            self.ready.set()

    def __call__(self, view: PreviewView) -> PreviewView:
        if self.extractor is None:
            if self._thread is None:
                if view.state == self.first_step:
                    if len(self.images) < self.KEEP:
                        self.images.append(view.image)
                elif self.images:
                    chosen = [self.images[k] for k in evenly_spaced(len(self.images), 3)]
                    self._thread = threading.Thread(target=self._calibrate, args=(chosen,), daemon=True,
                                                    name="lipcap-preview-calibration")
                    self._thread.start()
            return view
        res = self.extractor(view.image)
        return replace(view, contour=res.contour if res.found else None, light_gains=res.light_gains,
                       light_limited=res.light_limited, at_roi_edge=res.at_roi_edge)


def record_session(source, schedule: Schedule, out: Path, fps: float, prompt=print, preview=None) -> None:
    """Record a live session into the recording folder ``out``, prompting each step.

    Frames are placed on the schedule's clock by their timestamps: slot ``j`` (time ``j / fps``
    from the first frame) holds the latest frame taken by half a frame after it, so a dropped
    frame repeats the one before and the steps stay where the speaker was prompted.
    ``preview`` (a :class:`lipcap.preview_live.LivePreview`) gets every frame with its step's
    prompt and countdown; handing it over never waits.
    """
    need = schedule.windows(fps)[-1][2]
    (out / "frames").mkdir(parents=True)
    source.start()
    try:
        first = source.get(timeout=10.0)
        if first is None:
            raise DatasetError(f"{source.name}: no frame within 10 s; is the camera connected?")
        t0, slot, last_step, frame = first.timestamp_s, 0, None, first
        while slot < need:
            t = frame.timestamp_s - t0
            while slot < need and (slot - 0.5) / fps <= t:  # half a frame early: the clock jitters
                cv2.imwrite(str(out / "frames" / f"{slot:06d}.jpg"), frame.image, [cv2.IMWRITE_JPEG_QUALITY, 95])
                slot += 1
            now = schedule.step_at(t)
            if now is not None and now[0] is not last_step:
                last_step = now[0]
                prompt(f"[{now[0].name}] {now[0].prompt or now[0].name} — {now[0].seconds:g} s")
            if preview is not None and now is not None:
                preview.offer(PreviewView(frame.image, state=now[0].name, prompt=now[0].prompt or now[0].name,
                                          countdown_s=now[1], frame=slot, fps=fps))
            if slot >= need:
                break
            nxt = source.get(timeout=5.0)
            if nxt is None:
                raise DatasetError(f"{source.name}: frames stopped {t:.1f} s into the session (cable?); "
                                   "nothing was kept, redo the session")
            frame = nxt
    finally:
        source.stop()
    from lipcap.hil_sim.recording import write_metadata

    h, w = first.image.shape[:2]
    write_metadata(out, fps, (w, h), source=f"lipcap enroll ({source.name})",
                   schedule=json.loads(schedule_json(schedule)))


def _open_live(text: str, size: tuple[int, int], fps: float):
    from lipcap.firmware_pipeline.config import PipelineConfig
    from lipcap.host.oak_source import OakSource, parse_source

    kind, where = parse_source(text)
    if kind == "sim":
        from lipcap.hil_sim.recording import open_recording
        from lipcap.hil_sim.sim_device import SimulatedDevice

        rec = open_recording(where)
        config = PipelineConfig.full_frame(tuple(rec.meta["frame_size"]), rec.fps)
        return SimulatedDevice(where, config, timing="recorded"), rec.fps
    return OakSource(PipelineConfig.full_frame(size, fps), where), fps


def _figures(out: Path, e: Enrolment, images, character) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lipcap.overlay import overlay

    fps = e.report["fps"]
    t = np.arange(len(e.coefficients)) / fps
    fig, ax = plt.subplots(figsize=(11, 3.6), constrained_layout=True)
    for (step, a, b), shade in zip(e.windows, [0.93, 0.85] * len(e.windows)):
        ax.axvspan(a / fps, b / fps, color=str(shade), lw=0)
        ax.text((a + b) / 2 / fps, 1.0, step.name, ha="center", va="top", transform=ax.get_xaxis_transform())
    for i in range(e.coefficients.shape[1]):
        ax.plot(t, e.coefficients[:, i], lw=1.1, label=f"α{i + 1}")
    for key, frames in e.key_frames.items():
        ax.plot(np.array(frames) / fps, e.coefficients[frames, 0], "k.", ms=5)
    ax.set_xlabel("session time (s)")
    ax.set_ylabel("lip coefficients (SD)")
    ax.set_title("enrolment: steps shaded, key frames chosen marked ·")
    ax.legend(ncol=4, fontsize=8, loc="lower right")
    fig.savefig(out / "enrolment.png", dpi=90)
    plt.close(fig)
    from lipcap.host.extract import Extractor

    ext = Extractor(e.calibration)
    tiles = []
    for key in character.key_names:
        k = e.key_frames[key][len(e.key_frames[key]) // 2]
        res = ext(images[k])
        tiles.append(overlay(images[k], res.contour if res.found else None, scale=1, label=f"{key}: frame {k}"))
    cv2.imwrite(str(out / "key_frames.png"), np.hstack(tiles))


def write_profile(out: Path, e: Enrolment, images, character, session: str, speaker: str | None,
                  schedule: Schedule) -> None:
    e.calibration.save(out / FILES["calib"])
    e.model.save(out / FILES["model"])
    e.mapping.save(out / FILES["mapping"])
    (out / "masks").mkdir()
    for k, m in zip(e.mask_frames, e.masks.masks):
        write_mask(out / "masks" / f"{k:06d}.png", m)
    (out / "schedule.json").write_text(schedule_json(schedule))
    _figures(out, e, images, character)
    created = datetime.now(timezone.utc).isoformat(timespec="seconds")
    write_profile_json(out, lipcap_version=__version__, created=created, speaker=speaker, session=session,
                       character={"name": character.name, "identity": character.identity()},
                       lip_model=e.model.identity(), files=FILES, enrolment=e.report)


def main_enroll(args: argparse.Namespace) -> int:
    from lipcap.hil_sim.recording import open_recording
    from lipcap.host.frame_source import list_images, read_image
    from lipcap.host.oak_source import parse_source
    from lipcap.puppet.character import Character, default_character_path

    character = Character.load(args.character or default_character_path())
    kind, where = parse_source(args.source)
    out = Path(args.out)
    if kind == "oak" or args.live:
        schedule = load_schedule(args.schedule)
        source, fps = _open_live(args.source, (640, 480), args.fps)
        rec_dir = session_path(out)
        preview = open_preview(args, fps, prepare=ProvisionalContour(schedule.steps[0].name))
        print(f"recording the session into {rec_dir}: follow the prompts ({schedule.seconds:g} s)", file=sys.stderr)
        try:
            with atomic_dir(rec_dir, looks_like_ours=is_recording) as tmp:
                record_session(source, schedule, tmp, fps, prompt=lambda s: print(s, file=sys.stderr, flush=True),
                               preview=preview)
        except BaseException:
            if preview is not None:
                preview.stop(ok=False)
            raise
        if preview is not None:
            preview.stop(ok=True)
        where = str(rec_dir)
    elif args.preview or args.preview_out:
        raise ConfigError("--preview and --preview-out show a live session (oak, or sim:REC with --live); "
                          "a recorded session is enrolled without prompts")
    rec = open_recording(where)
    if args.schedule is None and "schedule" in rec.meta:
        schedule = schedule_from_json(rec.meta["schedule"], f"{where}/recording.json schedule")
    else:
        schedule = load_schedule(args.schedule)
    files = list_images(rec.frames_dir)
    images = [read_image(p) for p in _bar(files, len(files), "frames")]
    t = time.monotonic()
    e = enroll(images, rec.fps, schedule, character, source=str(rec.path), progress=_bar)
    with atomic_dir(out, looks_like_ours=is_profile) as tmp:
        write_profile(tmp, e, images, character, str(rec.path), args.speaker, schedule)
    r = e.report
    print(f"enrolled from {len(images)} frames in {time.monotonic() - t:.1f} s: masks "
          f"{r['mask_frames_used']}/{r['mask_frames']} (lowest confidence {r['mask_confidence_min']}), "
          f"thresholds IoU {r['calibration_mean_iou']}, lips found {100 * r['lips_found_share']:.1f} %, "
          f"lip model " + ", ".join(f"{100 * v:.1f} %" for v in r["lip_model_explained_variance"])
          + f"; key residuals (SD) {r['mapping_key_residual_sd']}")
    print(f"wrote {out}/ (profile.json, {', '.join(FILES.values())}, masks/, enrolment.png, key_frames.png)",
          file=sys.stderr)
    return 0


def main_profile_show(args: argparse.Namespace) -> int:
    from lipcap.profile import describe, load_profile

    print(describe(load_profile(args.profile)))
    return 0


