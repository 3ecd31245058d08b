"""Synthetic enrolment sessions: a speaker following an enrolment schedule.

Rest and the free-speech step are speaking poses (:func:`~lipcap.hil_sim.synth.sequence_poses`);
each key step moves from the previous pose to the speaker's version of that key shape
(:func:`~lipcap.hil_sim.synth.key_shape_poses`) over ``reaction_s`` (a speaker needs a
moment after the prompt) and then holds it with a little tremor. ``bad`` spoils a session
the way real ones go wrong, for the enrolment's error tests.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from lipcap.calibration.schedule import Schedule

from .synth import MouthShape, key_shape_poses, render, sequence_looks, sequence_poses

BAD_KINDS = ("never-opened", "lost-during-e")


def _blend(a: MouthShape, b: MouthShape, w: float) -> MouthShape:
    return MouthShape(**{f: (1 - w) * getattr(a, f) + w * getattr(b, f) for f in a.__dataclass_fields__})


def session_poses(schedule: Schedule, fps: float, seed: int = 0, size=(320, 240),
                  reaction_s: float = 0.5, bad: str | None = None) -> tuple[list[MouthShape], list[str]]:
    """Per-frame poses and the step each frame falls in."""
    if bad is not None and bad not in BAD_KINDS:
        raise ValueError(f"bad must be one of {BAD_KINDS}, got {bad!r}")
    rng = np.random.default_rng(seed + 31)
    keys = key_shape_poses(size)
    if bad == "never-opened":
        keys["open"] = replace(keys["open"], opening=keys["closed"].opening, half_width=keys["closed"].half_width)
    n_total = int(round(schedule.seconds * fps))
    speech = sequence_poses(n_total, seed, size)
    poses, steps = [], []
    prev = speech[0]
    for step, a, b in schedule.windows(fps):
        target = keys.get(step.key) if step.key else None
        for k in range(a, b):
            if target is None:
                pose = speech[k]
            else:
                w = min(1.0, (k - a + 1) / max(reaction_s * fps, 1.0))
                w = 0.5 - 0.5 * math.cos(math.pi * w)
                held = replace(target, opening=max(target.opening + rng.normal(0, 0.3), 0.0),
                               cx=target.cx + rng.normal(0, 0.2), cy=target.cy + rng.normal(0, 0.2))
                pose = _blend(prev, held, w)
            poses.append(pose)
            steps.append(step.name)
        prev = poses[-1]
    return poses, steps


def session_frames(schedule: Schedule, fps: float, seed: int = 0, subject: int = 0, size=(320, 240),
                   bad: str | None = None):
    """Yield ``(RenderedFrame, step name)`` for a whole session."""
    poses, steps = session_poses(schedule, fps, seed, size, bad=bad)
    looks = sequence_looks(len(poses), seed, "natural", subject)
    lost = [a for s, a, b in schedule.windows(fps) if s.key == "e"]
    for k, (pose, look, step) in enumerate(zip(poses, looks, steps)):
        f = render(pose, look, size=size, seed=seed * 100003 + k)
        if bad == "lost-during-e" and step == "e" and k >= lost[0] + 3:
            # The speaker's hand covers the mouth: skin colour over the middle of the frame.
            img = f.image.copy()
            h, w = img.shape[:2]
            img[h // 4 : 3 * h // 4, w // 6 : 5 * w // 6] = img[4:5, 4:5]
            f = replace(f, image=img, lip_mask=np.zeros_like(f.lip_mask))
        yield f, step
