"""``lipcap bench tracker``: how much the temporal filter lags speech and how much it jitters.

Three measurements, each for the current defaults beside the previous ones (``BEFORE``):

- **speech**: a rendered speaking sequence (synthetic, 15 fps, syllables every 3-6 frames)
  goes through extraction and a lip model fitted to it; R² of the true jaw opening explained by
  the coefficients, per frame (``--independent``) and tracked. A filter that lags loses R².
- **lag**: a step of ``--step`` SD (a fast opening) with per-frame noise: frames after the step
  until the output reaches 50 % and 90 % of it (0 = in the step's own frame).
- **jitter**: a still mouth with the same noise: SD of the output over SD of the input.

Pure functions (:func:`step_lag`, :func:`still_jitter`, :func:`speech_r2`) so tests use them.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import asdict

import numpy as np

from lipcap.host.temporal import CoefficientTracker, TrackerConfig
from lipcap.versioned_json import atomic_write

# The defaults before the speech tuning (jump-size holds, slow derivative): the baseline.
BEFORE = TrackerConfig(min_cutoff_hz=2.0, beta=0.3, d_cutoff_hz=1.0, max_jump_sd=3.0, accept_after=3,
                       max_residual_px=4.0, jump_residual_px=0.0)


def _track(config: TrackerConfig, alphas: np.ndarray, fps: float, residuals=None) -> np.ndarray:
    """Tracked coefficients (K, n) of per-frame coefficients (K, n) at ``fps``."""
    tr = CoefficientTracker(alphas.shape[1], config)
    res = np.zeros(len(alphas)) if residuals is None else residuals
    out = []
    for k, (a, r) in enumerate(zip(alphas, res)):
        pose = tr.update(a, k / fps, float(r))
        out.append(pose.alpha if pose.alpha is not None else np.full(alphas.shape[1], np.nan))
    return np.array(out)


def step_lag(config: TrackerConfig, fps: float, step_sd: float = 3.0, noise_sd: float = 0.05,
             trials: int = 20, seed: int = 0) -> tuple[float, float]:
    """Mean frames after a step of ``step_sd`` until the output reaches 50 % and 90 % of it.

    The coefficient rests at 0 for 1 s, then jumps to ``step_sd`` (one coefficient; a second one
    stays at 0), with Gaussian noise of ``noise_sd`` on both. Frame 0 is the step's own frame.
    """
    rng = np.random.default_rng(seed)
    rest, after = int(fps), int(fps)
    lags = []
    for _ in range(trials):
        clean = np.zeros((rest + after, 2))
        clean[rest:, 0] = step_sd
        out = _track(config, clean + rng.normal(0, noise_sd, clean.shape), fps)[rest:, 0]
        lags.append([int(np.argmax(out >= f * step_sd)) if (out >= f * step_sd).any() else after
                     for f in (0.5, 0.9)])
    return tuple(np.mean(lags, axis=0))


def still_jitter(config: TrackerConfig, fps: float, noise_sd: float = 0.05, seconds: float = 10.0,
                 seed: int = 1) -> float:
    """SD of the tracked output over SD of the input on a still mouth with per-frame noise."""
    rng = np.random.default_rng(seed)
    noisy = rng.normal(0, noise_sd, (int(seconds * fps), 2)) + [0.5, -0.3]
    out = _track(config, noisy, fps)[int(fps):]  # after the first second
    return float(out.std(axis=0).mean() / noisy[int(fps):].std(axis=0).mean())


def _r2(features: np.ndarray, target: np.ndarray) -> float:
    """R² of ``target`` (K,) explained linearly (with intercept) by ``features`` (K, n)."""
    x = np.column_stack([features, np.ones(len(target))])
    coef, *_ = np.linalg.lstsq(x, target, rcond=None)
    resid = target - x @ coef
    return float(1.0 - resid.var() / target.var())


def speech_sequence(n_frames: int = 150, seed: int = 5):
    """Per-frame coefficients, residuals (px) and true openings of a rendered speaking sequence.

    Calibrated on 12 masked frames of another sequence of the same subject; the lip model
    (3 components) is fitted on this sequence's own contours, as a user fits it on theirs.
    """
    from lipcap.calibration.shape import fit_shape_model
    from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
    from lipcap.hil_sim.synth import generate_sequence
    from lipcap.host.extract import Extractor

    calib_frames = list(generate_sequence(12, seed=seed + 1000))
    calib = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask)
                                  for k, f in enumerate(calib_frames)]).calibration
    frames = list(generate_sequence(n_frames, seed=seed))
    ex = Extractor(calib)
    results = [ex(f.image) for f in frames]
    keep = np.array([r.found for r in results])
    contours = np.stack([r.contour for r, k in zip(results, keep) if k])
    model = fit_shape_model(contours, calib, n_components=3)
    alphas = np.full((n_frames, 3), np.nan)
    residuals = np.zeros(n_frames)
    for i, r in enumerate(results):
        if r.found:
            alphas[i] = model.project(r.contour)
            residuals[i] = model.residual_px(r.contour)
    opening = np.array([f.shape.opening for f in frames])
    return alphas, residuals, opening


def speech_r2(config: TrackerConfig, alphas: np.ndarray, residuals: np.ndarray, opening: np.ndarray,
              fps: float = 15.0) -> tuple[float, float]:
    """(per-frame R², tracked R²) of the true opening from the coefficients (frames with lips)."""
    tracked = _track(config, np.nan_to_num(alphas, nan=np.nan), fps, residuals)
    ok = np.isfinite(alphas).all(axis=1) & np.isfinite(tracked).all(axis=1)
    return _r2(alphas[ok], opening[ok]), _r2(tracked[ok], opening[ok])


def main_bench_tracker(args: argparse.Namespace) -> int:
    configs = {"now": TrackerConfig(), "before": BEFORE}
    print("lipcap bench tracker — the temporal filter on speech: lag, jitter and R² (defaults now vs before)")
    print(f"  now:    {TrackerConfig()}")
    print(f"  before: {BEFORE}")
    alphas, residuals, opening = speech_sequence(args.frames)
    out: dict = {"configs": {k: asdict(c) for k, c in configs.items()}, "noise_sd": args.noise, "step_sd": args.step}
    print(f"\n  speech ({args.frames} rendered frames at 15 fps): R² of the true opening from the coefficients")
    for name, c in configs.items():
        per_frame, tracked = speech_r2(c, alphas, residuals, opening)
        out[f"speech_{name}"] = {"per_frame_r2": per_frame, "tracked_r2": tracked}
        print(f"    {name:<7} per frame {per_frame:.4f}, tracked {tracked:.4f} ({tracked - per_frame:+.4f})")
    print(f"\n  step of {args.step:g} SD with noise {args.noise:g} SD: frames to 50 % / 90 % "
          f"(0 = the step's own frame); still mouth: output SD / input SD")
    print(f"    {'fps':>5}  {'now 50%':>8} {'now 90%':>8} {'jitter':>7}   {'before 50%':>10} {'90%':>5} {'jitter':>7}")
    for fps in args.fps:
        row = {}
        for name, c in configs.items():
            l50, l90 = step_lag(c, fps, args.step, args.noise)
            row[name] = {"lag50_frames": l50, "lag90_frames": l90, "jitter_ratio": still_jitter(c, fps, args.noise)}
        out[f"fps_{fps:g}"] = row
        n, b = row["now"], row["before"]
        print(f"    {fps:>5g}  {n['lag50_frames']:>8.2f} {n['lag90_frames']:>8.2f} {n['jitter_ratio']:>7.2f}   "
              f"{b['lag50_frames']:>10.2f} {b['lag90_frames']:>5.2f} {b['jitter_ratio']:>7.2f}")
    if args.json:
        atomic_write(args.json, json.dumps(out, indent=2) + "\n")
    return 0
