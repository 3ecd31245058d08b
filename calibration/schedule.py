"""The enrolment schedule: what the speaker is asked to do, and when.

Default (which recordings made elsewhere can follow): 2 s at rest, then 3 s each of
``closed``, ``open`` (wide), ``clenched`` (teeth together, lips apart) and ``e`` (the
vowel), then 10 s of free speech. A step with ``key`` set is the window in which the
speaker holds that key shape of the character; times are seconds from the session's
first frame, turned into frame indices with the recording's own rate.

A schedule file is JSON: ``{"format": "lipcap.schedule", "version": 1, "steps":
[{"name": "rest", "seconds": 2, "prompt": "relax"}, {"name": "open", "seconds": 3,
"key": "open", "prompt": "open wide"}, …]}``.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass

from lipcap.errors import ConfigError
from lipcap.typedconfig import from_dict, to_dict
from lipcap.versioned_json import read_versioned

FORMAT, VERSION = "lipcap.schedule", 1


@dataclass(frozen=True)
class Step:
    """One prompted step: ``seconds`` long; ``key`` names the character key shape it shows."""

    name: str
    seconds: float
    prompt: str = ""
    key: str | None = None

    def __post_init__(self):
        if not (math.isfinite(self.seconds) and 0 < self.seconds <= 600):
            raise ValueError(f"step {self.name!r}: seconds must be in (0, 600], got {self.seconds}")


@dataclass(frozen=True)
class Schedule:
    steps: tuple[Step, ...]

    def __post_init__(self):
        if not self.steps:
            raise ValueError("a schedule needs at least one step")
        keys = [s.key for s in self.steps if s.key]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise ValueError(f"key shape(s) {', '.join(dup)} appear in more than one step")

    @property
    def seconds(self) -> float:
        return sum(s.seconds for s in self.steps)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(s.key for s in self.steps if s.key)

    def windows(self, fps: float) -> list[tuple[Step, int, int]]:
        """``(step, first frame, end frame)`` per step at ``fps`` (end exclusive)."""
        out, t = [], 0.0
        for s in self.steps:
            out.append((s, int(round(t * fps)), int(round((t + s.seconds) * fps))))
            t += s.seconds
        return out

    def step_at(self, seconds: float) -> tuple[Step, float] | None:
        """The step running ``seconds`` after the start and the time left in it, or None after the end."""
        t = 0.0
        for s in self.steps:
            if seconds < t + s.seconds:
                return s, t + s.seconds - seconds
            t += s.seconds
        return None


DEFAULT_SCHEDULE = Schedule((
    Step("rest", 2.0, "relax, lips at rest"),
    Step("closed", 3.0, "close your lips", key="closed"),
    Step("open", 3.0, "open your mouth wide", key="open"),
    Step("clenched", 3.0, "teeth together, lips apart", key="clenched"),
    Step("e", 3.0, "say 'eee' and hold it", key="e"),
    Step("speech", 10.0, "speak freely: count, read a sentence"),
))


def load_schedule(path: str | os.PathLike | None) -> Schedule:
    """The schedule in ``path``, or the default one when ``path`` is None.

    Raises
    ------
    FileFormatError
        If the file is not a lipcap schedule of this version.
    ConfigError
        On unknown keys or invalid steps (naming them).
    """
    if path is None:
        return DEFAULT_SCHEDULE
    return schedule_from_json(read_versioned(path, FORMAT, VERSION, "schedule file"), str(path))


def schedule_from_json(data: dict, where: str) -> Schedule:
    """A schedule from its JSON object (``format``/``version`` already checked or absent).

    Raises
    ------
    ConfigError
        On unknown keys or invalid steps, naming ``where``.
    """
    return from_dict(Schedule, {k: v for k, v in data.items() if k not in ("format", "version")}, where=where)


def schedule_json(schedule: Schedule) -> str:
    return json.dumps({"format": FORMAT, "version": VERSION, **to_dict(schedule)}, indent=2) + "\n"


def check_keys(schedule: Schedule, key_names) -> None:
    """Refuse a schedule that does not prompt every key shape of the character."""
    missing = [k for k in key_names if k not in schedule.keys]
    if missing:
        raise ConfigError(f"the schedule prompts no step for the character's key shape(s) "
                          f"{', '.join(missing)}; add steps with \"key\": \"{missing[0]}\"")
