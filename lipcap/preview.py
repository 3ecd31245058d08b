"""The operator preview: one picture of what the rig sees and what lipcap makes of it.

:func:`compose_preview` is a pure function (numpy/OpenCV, no GL, no clock) from a
:class:`PreviewView` to a BGR image; the window (:mod:`lipcap.preview_window`) and the
video (:class:`lipcap.preview_live.PreviewVideo`) show exactly what it returns.

Layout of a ``W × H`` preview (default 640 × 480), top to bottom:

- a header of :data:`HEADER_PX` rows: the state badge (tracking / held / lost, or the
  enrolment step) at the left, frame number and rate, "ROI EDGE" when the lips touch the
  ROI's border;
- the camera image (the ROI crop, or the whole frame), enlarged by one factor to fit the rows
  between header and panel, centred, nearest-neighbour (pixels stay visible), with the
  contour drawn on it and, in enrolment, the prompt with its countdown over its top;
- a panel of :data:`PANEL_PX` rows: one horizontal bar per coefficient (lip coefficients, then
  the character's when there is a mapping), centred on zero, full length at
  ±:data:`BAR_RANGE_SD`; at the right the lighting correction (B, G, R gains around 1, and
  "LIMITED" when the light was beyond the calibrated range).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lipcap.errors import InputArrayError

HEADER_PX = 30
PANEL_PX = 150
BAR_RANGE_SD = 3.0  # a bar reaches the end of its track at ±3 SD (clipped beyond, with a tick)
LIGHT_PANEL_PX = 190  # width of the lighting part at the right of the panel

CONTOUR = (255, 200, 0)  # BGR, as lipcap.overlay.EXTRACTED
CORNER = (0, 0, 255)
LIP_BAR = (230, 160, 40)
CHAR_BAR = (40, 150, 240)
STATE_COLOURS = {"tracking": (60, 160, 0), "held": (0, 160, 230), "lost": (40, 40, 200)}
OTHER_STATE = (110, 110, 110)  # enrolment steps and anything else
BACKGROUND = (28, 28, 28)
TEXT = (235, 235, 235)
FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class PreviewView:
    """What one preview frame shows.

    Attributes
    ----------
    image : ndarray, shape (h, w, 3), uint8, BGR
        The camera frame, or its ROI crop as the run receives it.
    origin : (x0, y0)
        Input-frame pixel coordinates of ``image[0, 0]`` (the ROI's top-left corner for a
        crop, (0, 0) for the whole frame).
    contour : ndarray, shape (N, 2), float, or None
        Outer lip contour in **input-frame** pixels (x = column, y = row, pixel centres at
        integers), as :class:`lipcap.host.extract.Extraction` gives it; point 0 (the left
        corner) is marked.
    state : str or None
        ``"tracking"``, ``"held"``, ``"lost"``, or any other word (an enrolment step).
    light_gains : (3,) floats or None
        B, G, R gains of the lighting correction (None: not adapted).
    light_limited : bool
        The gains were clipped to the calibrated range.
    coefficients, character : (k,) and (m,) floats or None
        Lip coefficients and mapped character coefficients, in SD.
    fps : float or None
        Frames per second the run processes.
    frame : int or None
        Frame sequence number.
    prompt, countdown_s : str or None, float or None
        Enrolment: what to do now and the seconds left in the step.
    at_roi_edge : bool
        The lip regions touch the ROI's border.
    """

    image: np.ndarray
    origin: tuple[float, float] = (0.0, 0.0)
    contour: np.ndarray | None = None
    state: str | None = None
    light_gains: tuple[float, float, float] | None = None
    light_limited: bool = False
    coefficients: np.ndarray | None = None
    character: np.ndarray | None = None
    fps: float | None = None
    frame: int | None = None
    prompt: str | None = None
    countdown_s: float | None = None
    at_roi_edge: bool = False


@dataclass(frozen=True)
class PreviewLayout:
    """Where things go in a preview of ``size`` = (W, H) showing an ``image_size`` = (w, h) image.

    ``scale`` enlarges the image, placed with its top-left pixel's corner at ``(left, top)``;
    :meth:`to_view` maps input-frame points into the preview.
    """

    size: tuple[int, int]
    image_size: tuple[int, int]
    scale: float
    left: int
    top: int
    n_bars: int

    @classmethod
    def for_view(cls, view: PreviewView, size: tuple[int, int] = (640, 480)) -> PreviewLayout:
        W, H = size
        h, w = view.image.shape[:2]
        area_h = H - HEADER_PX - PANEL_PX
        if W < 320 or area_h < 32:
            raise InputArrayError(f"a preview of {W}x{H} is too small (at least 320 wide and "
                                  f"{HEADER_PX + PANEL_PX + 32} high)")
        scale = min(W / w, area_h / h)
        dw, dh = max(1, round(w * scale)), max(1, round(h * scale))
        n = sum(len(np.atleast_1d(v)) for v in (view.coefficients, view.character) if v is not None)
        return cls((W, H), (w, h), dw / w, (W - dw) // 2, HEADER_PX + (area_h - dh) // 2, n)

    def to_view(self, points: np.ndarray, origin=(0.0, 0.0)) -> np.ndarray:
        """(N, 2) input-frame (x, y) → (N, 2) preview (x, y), pixel centres at integers both."""
        p = np.asarray(points, float) - np.asarray(origin, float)
        return (p + 0.5) * self.scale - 0.5 + np.array([self.left, self.top], float)

    @property
    def bar_track(self) -> tuple[int, int]:
        """(x of zero, half-length in px) of every coefficient bar."""
        x0, x1 = 50, self.size[0] - LIGHT_PANEL_PX - 60  # room for the value at the right
        return (x0 + x1) // 2, (x1 - x0) // 2

    def bar_rows(self) -> list[tuple[int, int]]:
        """(top, bottom) rows of each coefficient bar, lip coefficients first."""
        if self.n_bars == 0:
            return []
        y0 = self.size[1] - PANEL_PX + 8
        pitch = max(3, min(22, (PANEL_PX - 16) // self.n_bars))
        thick = max(2, pitch - 6)
        return [(y0 + i * pitch, y0 + i * pitch + thick) for i in range(self.n_bars)]


def _text(img, s, org, scale=0.5, colour=TEXT, thick=1):
    cv2.putText(img, s, org, FONT, scale, colour, thick, cv2.LINE_AA)


def _finite_vector(v, name):
    if v is None:
        return None
    a = np.atleast_1d(np.asarray(v, float))
    if a.ndim != 1:
        raise InputArrayError(f"preview: {name} must be a vector, got shape {a.shape}")
    return a


def compose_preview(view: PreviewView, size: tuple[int, int] = (640, 480)) -> np.ndarray:
    """Compose the operator preview of one frame.

    Parameters
    ----------
    view : PreviewView
        The frame and what the run made of it (see its attributes for shapes and the
        coordinate convention: contours in input-frame pixels, ``origin`` = the image's offset).
    size : (W, H)
        Preview size in pixels (at least 320 × 212).

    Returns
    -------
    ndarray, shape (H, W, 3), uint8, BGR

    Raises
    ------
    InputArrayError
        For an image that is not (h, w, 3) uint8, a contour that is not (N, 2), or a size too small.

    Non-finite coefficients are drawn as empty bars marked "?" (the preview shows what it is
    given; it never decides what is sent to the puppet).
    """
    img = view.image
    if not (isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
            and img.size):
        raise InputArrayError(f"preview: the image must be (h, w, 3) uint8 BGR, got "
                              f"{getattr(img, 'dtype', type(img))} {getattr(img, 'shape', '')}")
    lay = PreviewLayout.for_view(view, size)
    W, H = lay.size
    out = np.empty((H, W, 3), np.uint8)
    out[:] = BACKGROUND

    # The image, enlarged; then the contour on it (sub-pixel placement, 4 fractional bits).
    w, h = lay.image_size
    dw, dh = round(w * lay.scale), round(h * lay.scale)
    out[lay.top:lay.top + dh, lay.left:lay.left + dw] = cv2.resize(img, (dw, dh), interpolation=cv2.INTER_NEAREST)
    if view.contour is not None:
        c = np.asarray(view.contour, float)
        if c.ndim != 2 or c.shape[1] != 2:
            raise InputArrayError(f"preview: the contour must be (N, 2) (x, y), got shape {c.shape}")
        if len(c) and np.isfinite(c).all():
            p = lay.to_view(c, view.origin)
            pts = np.round(p * 16).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(out, [pts], True, CONTOUR, 2, cv2.LINE_AA, shift=4)  # 2 px: seen at a glance
            cv2.circle(out, tuple(round(v) for v in p[0]), 4, CORNER, -1, cv2.LINE_AA)

    # The enrolment prompt over the top of the image.
    if view.prompt:
        band = out[HEADER_PX:HEADER_PX + 40]
        band[:] = (band * 0.35).astype(np.uint8)
        line = view.prompt + (f" - {view.countdown_s:.1f} s" if view.countdown_s is not None else "")
        _text(out, line, (12, HEADER_PX + 28), 0.8, (255, 255, 255), 2)

    # Header: state badge, frame and rate, ROI edge warning.
    out[:HEADER_PX] = (45, 45, 45)
    state = view.state or ""
    cv2.rectangle(out, (0, 0), (129, HEADER_PX - 1), STATE_COLOURS.get(state, OTHER_STATE), -1)
    _text(out, state.upper()[:11], (8, 21), 0.6, (255, 255, 255), 2)
    info = []
    if view.frame is not None:
        info.append(f"frame {view.frame}")
    if view.fps is not None and np.isfinite(view.fps):
        info.append(f"{view.fps:.1f} fps")
    _text(out, "   ".join(info), (142, 20))
    if view.at_roi_edge:
        cv2.rectangle(out, (W - 100, 3), (W - 4, HEADER_PX - 4), (0, 140, 255), -1)
        _text(out, "ROI EDGE", (W - 94, 21), 0.5, (0, 0, 0), 1)

    # Panel: coefficient bars, then the light.
    out[H - PANEL_PX:] = (38, 38, 38)
    cx, half = lay.bar_track
    rows = lay.bar_rows()
    bars = [(f"a{i + 1}", v, LIP_BAR) for i, v in enumerate(_finite_vector(view.coefficients, "coefficients")
                                                           if view.coefficients is not None else [])]
    bars += [(f"c{i + 1}", v, CHAR_BAR) for i, v in enumerate(_finite_vector(view.character, "character")
                                                             if view.character is not None else [])]
    if not bars:
        _text(out, "coefficients once enrolled" if view.prompt else
              "no coefficients (lips lost)" if view.state == "lost" else "no coefficients",
              (60, H - PANEL_PX + 30), 0.5, (170, 170, 170))
    for (label, v, colour), (y0, y1) in zip(bars, rows):
        cv2.rectangle(out, (cx - half, y0), (cx + half, y1), (60, 60, 60), -1)
        _text(out, label, (14, y1), 0.4 if y1 - y0 < 12 else 0.5)
        if not np.isfinite(v):
            _text(out, "?", (cx + 4, y1), 0.45, (0, 0, 255))
            continue
        length = round(min(abs(v), BAR_RANGE_SD) / BAR_RANGE_SD * half)
        x_end = cx + length if v >= 0 else cx - length
        if length:
            cv2.rectangle(out, (min(cx, x_end), y0), (max(cx, x_end), y1), colour, -1)
        if abs(v) > BAR_RANGE_SD:  # clipped: a white tick at the end
            cv2.line(out, (x_end, y0 - 1), (x_end, y1 + 1), (255, 255, 255), 2)
        _text(out, f"{v:+.2f}", (cx + half + 6, y1), 0.4)
    if rows:
        cv2.line(out, (cx, rows[0][0] - 3), (cx, rows[-1][1] + 3), (200, 200, 200), 1)

    lx = W - LIGHT_PANEL_PX + 10
    _text(out, "light", (lx, H - PANEL_PX + 22))
    if view.light_gains is None:
        _text(out, "not adapted", (lx, H - PANEL_PX + 46), 0.45, (170, 170, 170))
    else:
        for i, (name, g) in enumerate(zip("BGR", view.light_gains)):
            y = H - PANEL_PX + 36 + 24 * i
            _text(out, name, (lx, y + 11), 0.45)
            # The gain as a bar from 1.0: ±0.5 fills the 100 px track.
            zero, span = lx + 70, 50
            cv2.rectangle(out, (zero - span, y), (zero + span, y + 12), (60, 60, 60), -1)
            if np.isfinite(g):
                end = zero + round(np.clip(g - 1.0, -0.5, 0.5) / 0.5 * span)
                cv2.rectangle(out, (min(zero, end), y), (max(zero, end), y + 12), (200, 200, 200), -1)
                _text(out, f"{g:.2f}", (zero + span + 6, y + 12), 0.4)
            cv2.line(out, (zero, y - 2), (zero, y + 14), (255, 255, 255), 1)
        if view.light_limited:
            y = H - PANEL_PX + 36 + 72
            cv2.rectangle(out, (lx - 4, y), (lx + 90, y + 20), (0, 0, 200), -1)
            _text(out, "LIMITED", (lx, y + 15), 0.5, (255, 255, 255), 1)
    return out
