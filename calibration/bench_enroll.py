"""``lipcap bench enroll``: enrolment from a simulated session against the truth.

A synthetic speaker follows the default schedule (:mod:`lipcap.hil_sim.session`); the
enrolment (automatic masks → thresholds → lip PCA → key frames → E_map) is then judged on
another stretch of the same speaker: how much of the true jaw opening the lip coefficients
explain (R² of a linear fit), and how the mapping's key residuals compare with a mapping fitted
from the speaker's hand-chosen key frames (the recording's ``keys/``, posed exactly).
"""
from __future__ import annotations

import argparse

import numpy as np

from lipcap.host.extract import Extractor

from .enroll import enroll
from .mapping import fit_mapping, key_frame_coefficients
from .schedule import DEFAULT_SCHEDULE


def jaw_r2(alphas: np.ndarray, opening: np.ndarray) -> float:
    """R² of the least-squares fit ``opening ≈ [α, 1] w``."""
    x = np.column_stack([alphas, np.ones(len(alphas))])
    w, *_ = np.linalg.lstsq(x, opening, rcond=None)
    res = opening - x @ w
    return float(1 - res.var() / opening.var())


def evaluate(subject: int = 1, seed: int = 3, fps: float = 15.0, test_frames: int = 200) -> dict:
    from lipcap.hil_sim.session import session_frames
    from lipcap.hil_sim.synth import generate_sequence, key_shape_poses, render, sequence_looks
    from lipcap.puppet.character import Character, default_character_path

    character = Character.load(default_character_path())
    images = [f.image for f, _ in session_frames(DEFAULT_SCHEDULE, fps, seed=seed, subject=subject)]
    e = enroll(images, fps, DEFAULT_SCHEDULE, character)
    ext = Extractor(e.calibration)
    test = list(generate_sequence(test_frames, seed=seed + 1000, subject=subject))
    alphas, opening = [], []
    for f in test:
        res = ext(f.image)
        if res.found:
            alphas.append(e.model.project(res.contour))
            opening.append(f.shape.opening)
    look = sequence_looks(1, seed=seed, subject=subject)[0]
    keyed = [(k, k, render(p, look, seed=seed + 7).image) for k, p in key_shape_poses().items()]
    a_lip, s = key_frame_coefficients(ext, e.model, keyed, character.key_names)
    hand = fit_mapping(a_lip, s, character.coefficients[:2])
    return {"jaw_r2": jaw_r2(np.array(alphas), np.array(opening)), "found": len(alphas) / test_frames,
            "enrolled_residual": list(e.mapping.meta["residual"]), "hand_residual": list(hand.meta["residual"]),
            "key_names": list(character.key_names), "report": e.report,
            "e_map_enrolled": e.mapping.e_map.tolist(), "e_map_hand": hand.e_map.tolist()}


def main_bench_enroll(args: argparse.Namespace) -> int:
    print(f"enrolment from a simulated session (default schedule, {DEFAULT_SCHEDULE.seconds:g} s at 15 fps), "
          f"judged on {args.frames} frames of another stretch of the same speaker:")
    for subject in args.subjects:
        r = evaluate(subject=subject, test_frames=args.frames)
        diff = np.abs(np.array(r["enrolled_residual"]) - np.array(r["hand_residual"]))
        print(f"subject {subject}: lips found {100 * r['found']:.0f} %; lip coefficients explain the true jaw "
              f"R² = {r['jaw_r2']:.4f}; mapped key residuals (SD) enrolled "
              f"{np.round(r['enrolled_residual'], 3).tolist()} vs hand-chosen "
              f"{np.round(r['hand_residual'], 3).tolist()} (largest difference {diff.max():.3f} SD)")
    return 0
