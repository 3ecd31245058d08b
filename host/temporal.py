"""Temporal filtering of the lip coefficients (the paper's own future work: frames are not independent).

:class:`CoefficientTracker` takes one frame's coefficients (or "no lips") with its
timestamp and returns what to send:

- a **One Euro filter** per coefficient (Casiez, Roussel and Vogel, CHI 2012): a
  low-pass whose cut-off rises with the speed of change, so a still mouth does
  not jitter and a fast opening does not lag. ``min_cutoff_hz`` sets the
  smoothing at rest, ``beta`` how quickly it opens up with speed;
- **outlier rejection by evidence**: a frame whose contour the shape model cannot
  explain (reconstruction error above ``max_residual_px``) is held (not sent as a
  new pose). A jump of more than ``max_jump_sd`` standard deviations from the
  filtered pose is held only when its evidence is also weak (reconstruction error
  at or above ``jump_residual_px``), unless it persists for ``accept_after``
  frames: a fast opening the model explains well is followed at once, as speech
  needs; a jump to a shape the model barely explains waits for confirmation;
- **lost lips**: the last pose is held for ``hold_s``, then the state becomes
  ``"lost"`` (the display eases to its neutral pose);
- **plausible range**: the filtered pose is clipped to ``±max_abs_sd``
  standard deviations (the model's data spans about ±3), so a shape the model
  never saw drives the puppet to its extreme, not beyond it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lipcap.errors import ConfigError
from lipcap.typedconfig import from_dict


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters (``--tracker key=value,…``); ``lipcap bench tracker`` measures them."""

    # Speech: at rest a 1 Hz low-pass halves per-frame noise; the cut-off opens with speed
    # (beta, SD/s → Hz), judged from a derivative smoothed at 8 Hz, so a fast opening passes
    # within its own frame at 15 fps (2 Hz / 0.3 / 1 Hz before lagged it by 1-3 frames).
    min_cutoff_hz: float = 1.0
    beta: float = 1.5
    d_cutoff_hz: float = 8.0
    max_jump_sd: float = 3.0
    accept_after: int = 3
    max_residual_px: float = 4.0
    # A jump is "weakly explained" from 2 px of reconstruction error: the speaker's own key shapes
    # sit at 0.5-2.0 px from a model fitted on speech (lipcap bench motion: at 1 px the closing
    # step waited two frames), frames the model cannot explain at all at > max_residual_px.
    jump_residual_px: float = 2.0
    hold_s: float = 0.5
    max_abs_sd: float = 4.0

    def __post_init__(self) -> None:
        values = [v for v in vars(self).values() if isinstance(v, float)]
        if not all(math.isfinite(v) for v in values):
            raise ValueError("tracker parameters must be finite numbers")
        if self.min_cutoff_hz <= 0 or self.d_cutoff_hz <= 0 or self.beta < 0:
            raise ValueError("cut-off frequencies must be positive and beta >= 0")
        if self.max_jump_sd <= 0 or self.accept_after < 1 or self.max_residual_px <= 0 or self.hold_s < 0:
            raise ValueError("max_jump_sd, accept_after, max_residual_px must be positive, hold_s >= 0")
        if self.jump_residual_px < 0:
            raise ValueError("jump_residual_px must be >= 0 (0: every large jump waits for confirmation)")
        if self.max_abs_sd <= 0:
            raise ValueError("max_abs_sd must be positive")


def _alpha(cutoff_hz: float, dt: float) -> float:
    tau = 1.0 / (2 * math.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt)


class OneEuro:
    """One Euro filter of a vector signal sampled at irregular times."""

    def __init__(self, min_cutoff_hz: float, beta: float, d_cutoff_hz: float) -> None:
        self.min_cutoff, self.beta, self.d_cutoff = min_cutoff_hz, beta, d_cutoff_hz
        self.x: np.ndarray | None = None
        self.dx: np.ndarray | None = None
        self.t: float | None = None

    def reset(self) -> None:
        self.x = self.dx = self.t = None

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if self.x is None or self.t is None or t <= self.t:
            self.x, self.dx, self.t = x.copy(), np.zeros_like(x), t
            return self.x.copy()
        dt = t - self.t
        dx = (x - self.x) / dt
        a_d = _alpha(self.d_cutoff, dt)
        self.dx = self.dx + a_d * (dx - self.dx)
        cutoff = self.min_cutoff + self.beta * np.abs(self.dx)
        a = np.array([_alpha(c, dt) for c in np.atleast_1d(cutoff)])
        self.x = self.x + a * (x - self.x)
        self.t = t
        return self.x.copy()


@dataclass(frozen=True)
class TrackedPose:
    """What one frame produced: ``alpha`` (filtered, or the held pose), and ``state``:
    ``"tracking"``, ``"held"`` (outlier or lips briefly lost) or ``"lost"``."""

    alpha: np.ndarray | None
    state: str
    outlier: bool = False


def parse_tracker_options(text: str | None, hold_s: float | None = None) -> TrackerConfig:
    """A :class:`TrackerConfig` from ``"key=value,key=value"`` (the CLI's ``--tracker``).

    Raises
    ------
    ConfigError
        On a malformed item, an unknown key (the message lists the allowed ones) or a bad value.
    """
    data: dict = {}
    for item in filter(None, (text or "").split(",")):
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--tracker: {item!r} is not key=value")
        try:
            data[key.strip()] = int(value) if key.strip() == "accept_after" else float(value)
        except ValueError:
            raise ConfigError(f"--tracker: {key.strip()}={value!r} is not a number") from None
    if hold_s is not None:
        data.setdefault("hold_s", hold_s)
    return from_dict(TrackerConfig, data, where="--tracker")


class CoefficientTracker:
    def __init__(self, n: int, config: TrackerConfig = TrackerConfig()) -> None:
        self.n, self.config = n, config
        self.filter = OneEuro(config.min_cutoff_hz, config.beta, config.d_cutoff_hz)
        self.pose: np.ndarray | None = None
        self._last_found: float | None = None
        self._jumps = 0
        self.outliers = 0
        self.clamped = 0  # frames whose pose was clipped to ±max_abs_sd

    def update(self, alpha: np.ndarray | None, t: float, residual_px: float = 0.0) -> TrackedPose:
        """One frame at time ``t`` (seconds): ``alpha`` (n,) or None when no lips were found."""
        c = self.config
        if alpha is None or not np.all(np.isfinite(alpha)):
            if self.pose is not None and self._last_found is not None and t - self._last_found <= c.hold_s:
                return TrackedPose(self._plausible(self.pose), "held")
            self.filter.reset()
            self.pose = None
            return TrackedPose(None, "lost")
        alpha = np.asarray(alpha, dtype=np.float64)
        outlier = residual_px > c.max_residual_px
        if self.pose is not None and not outlier:
            jump = float(np.max(np.abs(alpha - self.pose)))
            if jump > c.max_jump_sd and residual_px >= c.jump_residual_px:
                self._jumps += 1
                outlier = self._jumps < c.accept_after
                if not outlier:  # the jump persisted: a real fast movement, follow it at once
                    self.filter.reset()
            else:
                self._jumps = 0
        if outlier:
            self.outliers += 1
            if self.pose is not None:
                return TrackedPose(self._plausible(self.pose), "held", outlier=True)
            return TrackedPose(None, "lost", outlier=True)
        self._jumps = 0
        self._last_found = t
        self.pose = self.filter(alpha, t)  # unclipped: jumps are judged against what was seen
        sent = self._plausible(self.pose)
        self.clamped += int(np.any(sent != self.pose))
        return TrackedPose(sent, "tracking")

    def _plausible(self, pose: np.ndarray) -> np.ndarray:
        return np.clip(pose, -self.config.max_abs_sd, self.config.max_abs_sd)
