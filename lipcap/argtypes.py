"""Numbers on the command line: argparse types that refuse what makes no sense before any work.

Every numeric option is one of these (tests/test_argtypes.py checks the parser): NaN and
infinities are always refused, and each type states its range, so ``--fps 0``, ``--fps nan``,
``--baud 1`` or ``--frames -3`` end with one line from argparse (exit 2), never a
ZeroDivisionError, a file of NaN or a run that never ends.
"""
from __future__ import annotations

import argparse
import math
from typing import Callable, Optional


def ranged(name: str, low: Optional[float] = None, high: Optional[float] = None, *, integer: bool = False,
           low_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number (an integer if ``integer``) in ``[low, high]``
    (``(low, high]`` with ``low_open``). ``low`` and ``high`` are attributes of the result."""
    kind = "an integer" if integer else "a number"

    def check(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if low is not None and (value <= low if low_open else value < low):
            raise argparse.ArgumentTypeError(f"must be {'>' if low_open else '>='} {low:g}, got {text}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be <= {high:g}, got {text}")
        return value

    check.__name__ = name
    check.low, check.high, check.low_open, check.integer = low, high, low_open, integer
    return check


count = ranged("count", 1, integer=True)  # frames, components, repeats: at least one
every = ranged("every", 0, integer=True)  # a fault every K frames; 0 = never
frame_index = ranged("frame_index", -1, integer=True)  # a frame number; -1 = never
seed = ranged("seed", 0, integer=True)
pixels = ranged("pixels", 0, 4096, integer=True)  # a margin in pixels
baud = ranged("baud", 1200, 12_000_000, integer=True)  # what USB serial adapters run at
rate = ranged("rate", 0, 1000, low_open=True)  # frames or messages per second
seconds = ranged("seconds", 0, 7 * 24 * 3600, low_open=True)  # a duration that must pass
delay = ranged("delay", 0, 3600)  # seconds that may be zero (hold, ease, warm-up)
fraction = ranged("fraction", 0, 1, low_open=True)  # (0, 1]: a share of the variance
strength = ranged("strength", 0, 0.95)  # [0, 0.95]: how far light swings (0 = off)
positive = ranged("positive", 0, low_open=True)  # any size > 0 (a step in SD)
non_negative = ranged("non_negative", 0)  # any size >= 0 (noise SD, jitter ms, light cycles)
samples = ranged("samples", 0, 16, integer=True)  # antialiasing samples per pixel (0 = none)

NUMBER_TYPES = (count, every, frame_index, seed, pixels, baud, rate, seconds, delay, fraction, strength,
                positive, non_negative, samples)
