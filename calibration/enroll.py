"""Enrolment of a speaker from one session that followed a schedule (:mod:`.schedule`).

Steps, each of which names itself in the error when the session does not allow it:

1. **masks**: automatic lip masks (:mod:`.auto_masks`) on frames spread over the whole session
   (every key shape is among them, so the thresholds see open and closed lips);
2. **thresholds**: HSI box, area threshold, ROI and lighting reference from those masks;
3. **contours**: every frame extracted (lighting followed over time); a key step whose
   settled part shows lips in fewer than ``MIN_FOUND`` of its frames fails ("lips lost during e");
4. **lip model**: PCA of the session's contours (``components`` kept);
5. **key shapes**: in each key step the first ``SETTLE_FRACTION`` is skipped (the speaker reacts
   to the prompt and moves); of the rest, the ``KEY_FRAMES`` frames whose coefficients change
   least to their neighbours (the most stable stretch) stand for the key. The mouth must open
   more in ``open`` than in ``closed`` (``MIN_OPEN_RATIO`` of the contour's height), or the
   session is refused ("mouth never opened");
6. **mapping**: E_map onto the character from those frames (:func:`.mapping.fit_mapping`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from lipcap.errors import DatasetError
from lipcap.host.calib import LipCalibration
from lipcap.host.extract import Extractor
from lipcap.host.mapping import Mapping
from lipcap.host.shape_model import LipShapeModel

from .auto_masks import AutoMasks, NoLipsError, auto_labelled, evenly_spaced
from .mapping import correspondence_matrix, fit_mapping
from .schedule import Schedule, check_keys
from .shape import fit_shape_model
from .thresholds import calibrate_thresholds

MASK_FRAMES = 24
MIN_FOUND = 0.8
SETTLE_FRACTION = 0.4
KEY_FRAMES = 5
MIN_OPEN_RATIO = 1.25
COMPONENTS = 3


class EnrolmentError(DatasetError):
    """The session cannot enrol the speaker; the message names the step and what to redo."""


@dataclass
class Enrolment:
    """What an enrolment made, and how good it was (``report``: JSON-ready figures)."""

    calibration: LipCalibration
    model: LipShapeModel
    mapping: Mapping
    masks: AutoMasks
    mask_frames: list[int]
    key_frames: dict[str, list[int]]
    found: np.ndarray  # (K,) bool per session frame
    coefficients: np.ndarray  # (K, n) lip coefficients, NaN where no lips
    windows: list = field(default_factory=list)
    report: dict = field(default_factory=dict)


def _height(contour: np.ndarray) -> float:
    return float(contour[:, 1].max() - contour[:, 1].min())


def enroll(images: Sequence[np.ndarray], fps: float, schedule: Schedule, character,
           components: int = COMPONENTS, source: str = "", progress=None) -> Enrolment:
    """Enrol a speaker from a session's frames (BGR uint8, input-frame pixels, in order).

    Parameters
    ----------
    images : sequence of (H, W, 3) uint8 BGR arrays
        Every frame of the session, at ``fps``; frame 0 is the schedule's start.
    character : lipcap.puppet.character.Character
        Whose key shapes the schedule's key steps show.
    progress : callable, optional
        ``progress(iterable, total, desc)`` wrapping the per-frame loop (a tqdm bar).

    Raises
    ------
    EnrolmentError
        Naming the step: a session shorter than the schedule, frames of mixed sizes, no lips
        found, lips lost during a key step, a mouth that never opened.
    ConfigError
        If the schedule prompts no step for one of the character's key shapes.
    """
    check_keys(schedule, character.key_names)
    need = schedule.windows(fps)[-1][2]
    if len(images) < need:
        raise EnrolmentError(f"session: {len(images)} frames ({len(images) / fps:.1f} s at {fps:g} fps), the "
                             f"schedule lasts {schedule.seconds:g} s ({need} frames); record the whole schedule")
    size = images[0].shape[:2]
    bad = [k for k, im in enumerate(images) if im.shape[:2] != size]
    if bad:
        h, w = images[bad[0]].shape[:2]
        raise EnrolmentError(f"session: frame {bad[0]} is {w}x{h}, frame 0 {size[1]}x{size[0]}; one camera "
                             "mode for the whole session")

    # 1-2. Masks and thresholds from frames spread over the schedule.
    mask_idx = evenly_spaced(need, MASK_FRAMES)
    notes: list[str] = []
    try:
        labelled, masks = auto_labelled([f"frame {k}" for k in mask_idx], [images[k] for k in mask_idx], notes)
    except NoLipsError as exc:
        raise EnrolmentError(f"step 1 (automatic lip masks): {exc}") from None
    calib = calibrate_thresholds(labelled, source=source).calibration

    # 3. Contours of every frame.
    extractor = Extractor(calib)
    frames = range(len(images))
    if progress is not None:
        frames = progress(frames, len(images), "contours")
    contours = [None] * len(images)
    for k in frames:
        res = extractor(images[k], t=k / fps)
        if res.found:
            contours[k] = res.contour
    found = np.array([c is not None for c in contours])
    windows = schedule.windows(fps)
    for step, a, b in windows:
        if not step.key:
            continue
        settled = range(a + int(SETTLE_FRACTION * (b - a)), b)
        share = float(np.mean(found[list(settled)]))
        if share < MIN_FOUND:
            raise EnrolmentError(f"step 3 (contours): lips lost during '{step.name}' (found in {100 * share:.0f} % "
                                 f"of its settled frames {settled.start}-{settled.stop - 1}, "
                                 f"{100 * MIN_FOUND:.0f} % needed); keep the mouth in view and redo the session")

    # 4. The lip model.
    stack = np.stack([c for c in contours if c is not None])
    model = fit_shape_model(stack, calib, n_components=components, source=source)
    alphas = np.full((len(images), model.n_components), np.nan)
    alphas[found] = model.project_many(stack)

    # 5. Key frames: the most stable settled frames of each key step.
    key_frames: dict[str, list[int]] = {}
    heights: dict[str, float] = {}
    for step, a, b in windows:
        if not step.key:
            continue
        idx = np.array([k for k in range(a + int(SETTLE_FRACTION * (b - a)), b) if found[k]])
        prev = np.clip(idx - 1, 0, len(images) - 1)
        nxt = np.clip(idx + 1, 0, len(images) - 1)
        change = np.nan_to_num(np.linalg.norm(alphas[idx] - alphas[prev], axis=1), nan=1e9) \
            + np.nan_to_num(np.linalg.norm(alphas[nxt] - alphas[idx], axis=1), nan=1e9)
        chosen = sorted(int(v) for v in idx[np.argsort(change, kind="stable")[:KEY_FRAMES]])
        key_frames[step.key] = chosen
        heights[step.key] = float(np.median([_height(contours[k]) for k in chosen]))
    if "open" in heights and "closed" in heights and heights["open"] < MIN_OPEN_RATIO * heights["closed"]:
        raise EnrolmentError(
            f"step 5 (key shapes): the mouth never opened during 'open' (lip height {heights['open']:.1f} px, "
            f"at rest in 'closed' {heights['closed']:.1f} px; {MIN_OPEN_RATIO}× needed); open wide when prompted "
            "and redo the session")

    # 6. The mapping.
    keys = [k for k in character.key_names for _ in key_frames[k]]
    a_lip = np.stack([alphas[f] for k in character.key_names for f in key_frames[k]], axis=1)
    s = correspondence_matrix(keys, character.key_names)
    n_cg = min(2, character.n_components)
    mapping = fit_mapping(a_lip, s, character.coefficients[:n_cg], meta={
        "lip_model": model.identity(), "character": character.identity(), "character_name": character.name,
        "key_names": list(character.key_names),
        "key_frames": [f"{k}={f}" for k in character.key_names for f in key_frames[k]]})
    report = {
        "frames": len(images), "fps": fps, "schedule_s": schedule.seconds,
        "mask_frames": len(mask_idx), "mask_frames_used": len(labelled),
        "mask_confidence_min": round(float(min(masks.confidence)), 3),
        "mask_notes": notes,
        "calibration_mean_iou": round(float(calib.mean_iou), 4),
        "lips_found": int(found.sum()), "lips_found_share": round(float(found.mean()), 4),
        "lip_model_explained_variance": [round(float(v), 4) for v in model.explained_variance_ratio[:components]],
        "key_frames": key_frames,
        "key_lip_height_px": {k: round(v, 2) for k, v in heights.items()},
        "mapping_key_residual_sd": [round(float(v), 4) for v in mapping.meta["residual"]],
        "how_keys_were_chosen": f"per key step: skip the first {100 * SETTLE_FRACTION:.0f} %, then the "
                                f"{KEY_FRAMES} frames whose coefficients change least to their neighbours",
    }
    return Enrolment(calib, model, mapping, masks, mask_idx, key_frames, found, alphas, windows, report)
