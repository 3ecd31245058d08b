"""``lipcap synth``: write a synthetic recording with ground truth."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
from tqdm import tqdm

from lipcap.calibration.dataset import write_mask
from lipcap.errors import ConfigError
from lipcap.outputs import atomic_dir, is_recording

from .recording import write_metadata
from .synth import LightBand, generate_sequence, key_shape_poses, render, sequence_looks


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must look like 320x240, got {text!r}") from None
    if w < 64 or h < 48 or w % 2 or h % 2:
        raise ConfigError(f"--size must be even and at least 64x48, got {text!r}")
    return w, h


def write_synthetic(out: Path, n_frames: int, seed: int, lips: str, size: tuple[int, int],
                    fps: float, fmt: str, subject: int = 0, schedule=None, bad: str | None = None,
                    band: LightBand | None = None) -> None:
    """Render a synthetic sequence into a recording folder (see hil_sim/RECORDING.md).

    With ``schedule`` the sequence is an enrolment session following it (``n_frames`` is then
    the schedule's length at ``fps``; truth lines name each frame's step). ``band``: a coloured
    light band moving across the frames (truth and masks are those of the unlit frames)."""
    extra = {}
    if schedule is not None:
        from lipcap.calibration.schedule import schedule_json

        from .session import session_frames

        frames = session_frames(schedule, fps, seed=seed, subject=subject, size=size, bad=bad)
        n_frames = int(round(schedule.seconds * fps))
        extra["schedule"] = json.loads(schedule_json(schedule))
        if bad:
            extra["spoiled"] = bad
        if band is not None:
            raise ConfigError("--light-band lights a speaking sequence, not an enrolment session (--schedule)")
    else:
        if n_frames < 1:
            raise ConfigError(f"--frames must be >= 1, got {n_frames}")
        frames = ((f, None) for f in generate_sequence(n_frames, seed=seed, lips=lips, size=size, subject=subject,
                                                        band=band, fps=fps))
        if band is not None:
            extra["light_band"] = {"strength": band.strength, "colour": band.colour, "period_s": band.period_s,
                                   "tilt_deg": round(band.tilt_deg, 3), "phase": round(band.phase, 4)}
    (out / "frames").mkdir(parents=True, exist_ok=True)
    (out / "masks").mkdir(exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, 92] if fmt == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 9]
    with (out / "truth.jsonl").open("w") as truth:
        for k, (f, step) in enumerate(tqdm(frames, total=n_frames, unit="frame", file=sys.stderr,
                                           desc="synth", disable=None)):
            name = f"{k:06d}.{fmt}"
            cv2.imwrite(str(out / "frames" / name), f.image, params)
            write_mask(out / "masks" / f"{k:06d}.png", f.lip_mask)
            outline = [[round(float(x), 3), round(float(y), 3)] for x, y in f.outline[::2]]
            line = {"frame": k, "file": name, "outline": outline, "opening": round(f.shape.opening, 3)}
            if step is not None:
                line["step"] = step
            truth.write(json.dumps(line) + "\n")
    # The speaker's key shapes (for 'lipcap calibrate mapping'), under the first frame's light.
    (out / "keys").mkdir(exist_ok=True)
    look = sequence_looks(1, seed=seed, lips=lips, subject=subject)[0]
    for name, pose in key_shape_poses(size).items():
        cv2.imwrite(str(out / "keys" / f"{name}.{fmt}"), render(pose, look, size=size, seed=seed + 7).image,
                    params)
    write_metadata(out, fps, size, source="synthetic", lips=lips, seed=seed, subject=subject,
                   generator="lipcap.hil_sim.synth", **extra)


def main_synth(args: argparse.Namespace) -> int:
    size = parse_size(args.size)
    with atomic_dir(args.out, looks_like_ours=is_recording) as out:
        schedule = None
        if args.schedule is not None:
            from lipcap.calibration.schedule import load_schedule

            if args.lips != "natural":
                raise ConfigError("--schedule sessions have natural lips")
            schedule = load_schedule(None if args.schedule == "default" else args.schedule)
        elif args.bad:
            raise ConfigError("--bad spoils an enrolment session: give --schedule too")
        band = (LightBand.seeded(args.light_band, args.light_band_colour, args.light_band_period, seed=args.seed)
                if args.light_band else None)
        write_synthetic(out, args.frames, args.seed, args.lips, size, args.fps, args.format,
                        subject=args.subject, schedule=schedule, bad=args.bad, band=band)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0
