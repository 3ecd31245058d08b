"""What the display shows from the messages it gets: the pose, holding and easing, and the status line.

Pure logic with an explicit clock (seconds), so the window, the offline
renderer and the tests drive it alike:

- a COEFFS message sets the pose;
- "no lips" (a STATUS, or a COEFFS without the found flag) holds the last pose
  for ``hold_s``, then eases to the character's neutral pose;
- no message at all for ``signal_timeout_s`` means "no signal": ease to neutral;
- easing is exponential with time constant ``ease_tau_s``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lipcap.link.codec import COEFFS, FLAG_FOUND, HELLO, PROTOCOL_VERSION, STATUS, STATUS_NAMES, Message

from .character import Character


@dataclass
class LinkStatus:
    """The display's status line."""

    link_up: bool = False
    rate_hz: float = 0.0
    last_seq: int | None = None
    dropped: int = 0
    state: str = "no signal"
    error: str | None = None
    clamped: int = 0  # poses received beyond the character's plausible range

    def line(self) -> str:
        if self.error:
            return f"ERROR: {self.error}"
        seq = "-" if self.last_seq is None else str(self.last_seq)
        return (f"link {'up' if self.link_up else 'down'} | {self.rate_hz:4.1f} msg/s | seq {seq} | "
                f"dropped {self.dropped}" + (f" | clamped {self.clamped}" if self.clamped else "")
                + f" | {self.state}")


@dataclass
class PoseFollower:
    character: Character
    n_sent: int = 2
    hold_s: float = 0.5
    signal_timeout_s: float = 0.5
    ease_tau_s: float = 0.25
    status: LinkStatus = field(default_factory=LinkStatus)

    def __post_init__(self) -> None:
        self.neutral = self.character.neutral_coefficients.copy()
        self.pose = self.neutral.copy()
        # Beyond twice its most extreme key shape a mesh folds over itself: a sender's bug must
        # not reach the screen as garbage, so poses are clipped here too.
        self.limit = np.maximum(3.0, 2.0 * np.abs(self.character.coefficients).max(axis=1))
        self._last_msg: float | None = None
        self._last_found: float | None = None
        self._last_update: float | None = None
        self._rate_times: list[float] = []

    def hello(self, msg: Message) -> None:
        """Check a HELLO against the loaded character; a mismatch is shown, not animated."""
        expected = bytes.fromhex(self.character.identity())[:8]
        if msg.character_id != expected:
            self.status.error = (f"sender drives character {msg.character_id.hex()}, this display shows "
                                 f"{self.character.name} ({expected.hex()})")
        elif msg.n_character > self.character.n_components:
            self.status.error = (f"sender sends {msg.n_character} coefficients, {self.character.name} "
                                 f"has {self.character.n_components} components")
        else:
            self.status.error = None
            self.n_sent = msg.n_character

    def wrong_version(self, count: int) -> None:
        if count:
            self.status.error = (f"{count} frames of another protocol version (this display speaks "
                                 f"version {PROTOCOL_VERSION})")

    def message(self, msg: Message, now: float) -> None:
        self._last_msg = now
        self._rate_times = [t for t in self._rate_times if now - t < 1.0] + [now]
        if msg.type == HELLO:  # HELLO has its own numbering; the status shows the poses'
            self.hello(msg)
            return
        self.status.last_seq = msg.seq
        if self.status.error:
            return
        if msg.type == COEFFS and msg.flags & FLAG_FOUND:
            a = np.zeros(self.character.n_components)
            vals = np.asarray(msg.character[: self.character.n_components], dtype=np.float64)
            a[: vals.size] = vals
            self.pose = np.clip(a, -self.limit, self.limit)
            self.status.clamped += int(np.any(self.pose != a))
            self._last_found = now
            self.status.state = "tracking"
        elif msg.type == STATUS:
            self.status.state = STATUS_NAMES.get(msg.status, "status")

    def update(self, now: float, link_up: bool = True, dropped: int = 0) -> np.ndarray:
        """Advance to time ``now`` and return the pose to draw (n_cg,)."""
        dt = 0.0 if self._last_update is None else max(0.0, now - self._last_update)
        self._last_update = now
        self.status.link_up = link_up
        self.status.dropped = dropped
        self._rate_times = [t for t in self._rate_times if now - t < 1.0]
        self.status.rate_hz = float(len(self._rate_times))
        silent = self._last_msg is None or now - self._last_msg > self.signal_timeout_s
        lost = self._last_found is None or now - self._last_found > self.hold_s
        if silent:
            self.status.state = "no signal"
        elif lost and self.status.state == "tracking":
            self.status.state = "no lips"
        if silent or lost or self.status.error:
            k = math.exp(-dt / self.ease_tau_s) if self.ease_tau_s > 0 else 0.0
            self.pose = self.neutral + (self.pose - self.neutral) * k
        return self.pose
