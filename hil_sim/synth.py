"""Deterministic synthetic head-rig mouth images with the true outer lip contour.

A frame is drawn from a :class:`MouthShape` (corner positions, lip thickness,
opening, smile) and a :class:`Look` (lip and skin colours, lighting). Edges
are anti-aliased by rendering the mouth region at ``supersample``× resolution
and averaging, so the true contour lies between pixels as it would for a real
camera, and the extracted contour can be scored to sub-pixel precision.

Coordinates follow :mod:`lipcap.host`: ``x`` = column, ``y`` = row, pixel
centres at integers.

Anatomy of the model, with ``u = (x - cx) / half_width`` in [-1, 1]:

- inner upper / lower lip lines ``y = cy - o/2·w(u)`` and ``cy + o/2·w(u)``
  (``o`` the opening in px, ``w(u) = (1 - (u/0.9)²)^0.7``, so the lips stay
  joined near the corners), bent by the smile;
- outer contours: the inner lines moved outward by the lip thickness, with a
  cupid's bow on the upper lip; all four meet at the mouth corners;
- between the inner lines: upper and lower teeth and the dark mouth cavity
  (neither is lip).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np


@dataclass(frozen=True)
class MouthShape:
    """Geometry of one mouth pose, in pixels of the output frame."""

    cx: float
    cy: float
    half_width: float
    upper_thickness: float
    lower_thickness: float
    opening: float
    smile: float = 0.0  # corners raised by this many px (negative: lowered)
    bow: float = 0.35  # depth of the cupid's bow as a fraction of upper thickness


@dataclass(frozen=True)
class Look:
    """Colours (RGB, 0-255) and lighting of one frame."""

    lip_rgb: tuple[float, float, float]
    skin_rgb: tuple[float, float, float]
    gain: float = 1.0  # overall brightness
    cast: tuple[float, float, float] = (1.0, 1.0, 1.0)  # per-channel gain (projector light)
    gradient: float = 0.06  # left-to-right brightness slope, fraction
    noise_sigma: float = 2.0  # sensor noise, 0-255 units
    highlight: float = 0.5  # strength of the specular highlight on the lower lip
    blur_sigma: float = 0.8  # optics point-spread, px
    nv12: bool = True  # round trip through NV12 (4:2:0 chroma), as the OAK delivers it


NATURAL_LIPS = (172.0, 88.0, 94.0)
BLUE_LIPS = (62.0, 82.0, 168.0)
SKIN = (206.0, 152.0, 122.0)
TEETH = (226.0, 218.0, 204.0)
CAVITY = (46.0, 18.0, 24.0)


def _bend(shape: MouthShape, u: np.ndarray) -> np.ndarray:
    """Vertical offset of the mouth line at ``u`` (smile raises the corners)."""
    return -shape.smile * u**2


def _width_profile(u: np.ndarray, p: float) -> np.ndarray:
    return np.clip(1.0 - u**2, 0.0, None) ** p


def lip_curves(shape: MouthShape, u: np.ndarray) -> dict[str, np.ndarray]:
    """The four lip lines at normalised abscissae ``u`` (y in pixels).

    Returns
    -------
    dict with keys ``upper_outer``, ``upper_inner``, ``lower_inner``,
    ``lower_outer``; each an array shaped like ``u``.
    """
    base = shape.cy + _bend(shape, u)
    # The lips part only inside |u| < 0.9: the corners (commissures) stay joined.
    half_open = 0.5 * shape.opening * _width_profile(u / 0.9, 0.7)
    up_in = base - half_open
    lo_in = base + half_open
    bow = 1.0 - shape.bow * np.exp(-((u / 0.13) ** 2))
    peaks = 1.0 + 0.12 * np.exp(-(((np.abs(u) - 0.28) / 0.14) ** 2))
    up_out = up_in - shape.upper_thickness * _width_profile(u, 0.55) * bow * peaks
    lo_out = lo_in + shape.lower_thickness * _width_profile(u, 0.5)
    return {"upper_outer": up_out, "upper_inner": up_in, "lower_inner": lo_in, "lower_outer": lo_out}


def true_outline(shape: MouthShape, points_per_side: int = 400) -> np.ndarray:
    """The true outer lip contour as a closed polyline.

    Parameters
    ----------
    shape : MouthShape
    points_per_side : int
        Samples on each of the upper and lower contours.

    Returns
    -------
    outline : ndarray, shape (2 * points_per_side, 2), float64
        ``(x, y)`` pixel coordinates, from the left corner along the upper
        contour to the right corner, then back along the lower contour.
        Sampling is denser near the corners, where the contour turns fastest.
    """
    t = np.linspace(0.0, math.pi, points_per_side, endpoint=False)
    u_up = -np.cos(t)  # -1 → 1 (left corner included, right corner excluded)
    u_lo = np.cos(t)  # 1 → -1
    cu = lip_curves(shape, u_up)["upper_outer"]
    cl = lip_curves(shape, u_lo)["lower_outer"]
    x_up = shape.cx + shape.half_width * u_up
    x_lo = shape.cx + shape.half_width * u_lo
    return np.concatenate([np.stack([x_up, cu], 1), np.stack([x_lo, cl], 1)])


def _value_noise(rng: np.random.Generator, shape: tuple[int, int], cell: int) -> np.ndarray:
    """Smooth random field in [-1, 1] (bilinear interpolation of a coarse grid)."""
    h, w = shape
    gh, gw = h // cell + 2, w // cell + 2
    grid = rng.uniform(-1.0, 1.0, (gh, gw))
    yy = np.arange(h) / cell
    xx = np.arange(w) / cell
    y0 = yy.astype(int)
    x0 = xx.astype(int)
    fy = (yy - y0)[:, None]
    fx = (xx - x0)[None, :]
    a = grid[y0][:, x0]
    b = grid[y0][:, x0 + 1]
    c = grid[y0 + 1][:, x0]
    d = grid[y0 + 1][:, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


@dataclass(frozen=True)
class RenderedFrame:
    """One synthetic frame and its ground truth.

    Attributes
    ----------
    image : ndarray, shape (H, W, 3), uint8, BGR
    lip_mask : ndarray, shape (H, W), bool
        Pixels more than half covered by lip (teeth and cavity excluded).
    outline : ndarray, shape (M, 2), float64
        True outer contour, see :func:`true_outline`.
    shape : MouthShape
    look : Look
    """

    image: np.ndarray
    lip_mask: np.ndarray
    outline: np.ndarray
    shape: MouthShape
    look: Look


def render(
    shape: MouthShape,
    look: Look,
    size: tuple[int, int] = (320, 240),
    seed: int = 0,
    supersample: int = 4,
) -> RenderedFrame:
    """Draw one frame.

    Parameters
    ----------
    shape, look : MouthShape, Look
    size : (width, height)
    seed : int
        Seeds skin texture, lip texture and sensor noise.
    supersample : int
        Sub-pixels per pixel side in the mouth region (anti-aliasing).
    """
    width, height = size
    rng = np.random.default_rng(seed)
    # Skin: base colour, blotches and pores.
    blotch = _value_noise(rng, (height, width), 24)
    pores = _value_noise(rng, (height, width), 3)
    skin_shade = 1.0 + 0.035 * blotch + 0.02 * pores
    skin = np.asarray(look.skin_rgb)[None, None, :] * skin_shade[..., None]

    # Mouth region at supersampled resolution.
    margin = 4
    x0 = max(0, int(math.floor(shape.cx - shape.half_width)) - margin)
    x1 = min(width, int(math.ceil(shape.cx + shape.half_width)) + margin + 1)
    curves_span = lip_curves(shape, np.linspace(-1, 1, 201))
    y0 = max(0, int(math.floor(curves_span["upper_outer"].min())) - margin)
    y1 = min(height, int(math.ceil(curves_span["lower_outer"].max())) + margin + 1)
    ss = supersample
    sx = x0 - 0.5 + (np.arange((x1 - x0) * ss) + 0.5) / ss
    sy = y0 - 0.5 + (np.arange((y1 - y0) * ss) + 0.5) / ss
    u = (sx - shape.cx) / shape.half_width
    inside_x = np.abs(u) < 1.0
    uc = np.clip(u, -1.0, 1.0)
    cur = lip_curves(shape, uc)
    Y = sy[:, None]
    up_out, up_in = cur["upper_outer"][None, :], cur["upper_inner"][None, :]
    lo_in, lo_out = cur["lower_inner"][None, :], cur["lower_outer"][None, :]
    ix = inside_x[None, :]
    upper = ix & (Y >= up_out) & (Y < up_in)
    lower = ix & (Y > lo_in) & (Y <= lo_out)
    cavity = ix & (Y >= up_in) & (Y <= lo_in)
    # Teeth show in the top and bottom of the cavity, away from the corners.
    teeth_h = np.minimum(0.3 * shape.opening, 7.0) * _width_profile(uc, 0.8)[None, :]
    teeth = cavity & ((Y < up_in + teeth_h) | (Y > lo_in + 1e-9 - teeth_h * 0.6)) & (np.abs(uc) < 0.75)[None, :]
    lip = upper | lower

    # Lip colour: vertical wrinkles, darker towards the mouth line, highlight.
    wrinkle_phase = rng.uniform(0, 2 * math.pi)
    wrinkles = 0.03 * np.sin(2 * math.pi * sx / 3.1 + wrinkle_phase)[None, :]
    depth_up = np.clip((Y - up_out) / np.maximum(up_in - up_out, 1e-6), 0, 1)
    depth_lo = np.clip((lo_out - Y) / np.maximum(lo_out - lo_in, 1e-6), 0, 1)
    depth = np.where(upper, depth_up, depth_lo)
    lip_shade = 1.0 + wrinkles - 0.12 * depth**2
    lip_rgb = np.asarray(look.lip_rgb)[None, None, :] * lip_shade[..., None]
    mid_lo = 0.5 * (lo_in + lo_out)
    hl = look.highlight * np.exp(
        -(((sx[None, :] - shape.cx - 0.15 * shape.half_width) / (0.12 * shape.half_width)) ** 2)
        - ((Y - mid_lo) / (0.18 * max(shape.lower_thickness, 1.0))) ** 2
    )
    hl = hl * lower
    lip_rgb = lip_rgb * (1 - hl[..., None]) + 245.0 * hl[..., None]

    skin_ss = np.repeat(np.repeat(skin[y0:y1, x0:x1], ss, 0), ss, 1)
    region = skin_ss.copy()
    region[lip] = lip_rgb[lip]
    region[cavity] = np.asarray(CAVITY)
    region[teeth] = np.asarray(TEETH)
    h_r, w_r = (y1 - y0), (x1 - x0)
    down = region.reshape(h_r, ss, w_r, ss, 3).mean(axis=(1, 3))
    lip_frac = lip.reshape(h_r, ss, w_r, ss).mean(axis=(1, 3))
    rgb = skin.copy()
    rgb[y0:y1, x0:x1] = down

    # Lighting, then sensor noise.
    ramp = 1.0 + look.gradient * (np.arange(width) / max(width - 1, 1) - 0.5)
    rgb = rgb * look.gain * ramp[None, :, None] * np.asarray(look.cast)[None, None, :]
    if look.blur_sigma > 0:
        rgb = cv2.GaussianBlur(rgb, (0, 0), look.blur_sigma, borderType=cv2.BORDER_REFLECT)
    rgb = rgb + rng.normal(0.0, look.noise_sigma, rgb.shape)
    image = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)[..., ::-1].copy()
    if look.nv12 and width % 2 == 0 and height % 2 == 0:
        image = cv2.cvtColor(cv2.cvtColor(image, cv2.COLOR_BGR2YUV_I420), cv2.COLOR_YUV2BGR_I420)
    mask = np.zeros((height, width), dtype=bool)
    mask[y0:y1, x0:x1] = lip_frac > 0.5
    return RenderedFrame(image, mask, true_outline(shape), shape, look)


def sequence_poses(
    n_frames: int, seed: int, size: tuple[int, int] = (320, 240)
) -> list[MouthShape]:
    """Mouth poses of a speaking sequence: smooth opening, width and smile changes.

    The opening follows random syllables (0 … ~45 % of the mouth width), the
    width narrows when the mouth opens round and widens in a smile, and the
    rig drifts by a pixel or two.
    """
    rng = np.random.default_rng(seed)
    width, height = size
    scale = width / 320.0
    t = np.arange(n_frames)
    # Syllables: random targets every 3-6 frames, smoothed.
    targets = np.zeros(n_frames)
    i = 0
    while i < n_frames:
        d = int(rng.integers(3, 7))
        targets[i : i + d] = rng.choice([0.0, 0.0, 0.25, 0.5, 0.8, 1.0])
        i += d
    kernel = np.exp(-0.5 * (np.arange(-4, 5) / 1.6) ** 2)
    kernel /= kernel.sum()
    opening = np.convolve(np.pad(targets, 4, mode="edge"), kernel, mode="valid")
    smile = np.convolve(np.pad(rng.uniform(-1, 1, n_frames), 4, mode="edge"), kernel, mode="valid")
    poses = []
    for k in range(n_frames):
        o = float(opening[k])
        hw = (78.0 - 10.0 * o + 6.0 * max(smile[k], 0.0)) * scale
        poses.append(
            MouthShape(
                cx=width / 2 + 1.5 * math.sin(0.05 * t[k]) * scale + rng.uniform(-0.3, 0.3),
                cy=height / 2 + 6 * scale + 1.0 * math.cos(0.04 * t[k]) * scale,
                half_width=hw,
                upper_thickness=(15.0 - 3.0 * o) * scale,
                lower_thickness=(20.0 - 4.0 * o) * scale,
                opening=o * 48.0 * scale,
                smile=float(3.0 * smile[k]) * scale,
            )
        )
    return poses


def subject_colours(subject: int, lips: str = "natural") -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Skin and lip colour (RGB) of one synthetic subject; subject 0 is the nominal one."""
    if lips not in ("natural", "blue"):
        raise ValueError(f"lips must be 'natural' or 'blue', got {lips!r}")
    lip_rgb = NATURAL_LIPS if lips == "natural" else BLUE_LIPS
    if subject == 0:
        return SKIN, lip_rgb
    rng = np.random.default_rng(subject + 7919)
    skin = tuple(float(c) * rng.uniform(0.95, 1.05) for c in SKIN)
    lip = tuple(float(c) * rng.uniform(0.95, 1.05) for c in lip_rgb)
    return skin, lip


def sequence_looks(n_frames: int, seed: int, lips: str = "natural", subject: int = 0) -> list[Look]:
    """Per-frame colours and lighting: slow brightness drift and mild colour cast.

    ``subject`` fixes the skin and lip colours (thresholds are calibrated per
    subject); ``seed`` the lighting drift.
    """
    skin, lip = subject_colours(subject, lips)
    rng = np.random.default_rng(seed + 7919)
    phase = rng.uniform(0, 2 * math.pi, 4)
    looks = []
    for k in range(n_frames):
        gain = 1.0 + 0.1 * math.sin(0.031 * k + phase[0])
        cast = tuple(1.0 + 0.03 * math.sin(0.023 * k + phase[1 + c]) for c in range(3))
        looks.append(Look(lip_rgb=lip, skin_rgb=skin, gain=gain, cast=cast))
    return looks


def generate_sequence(
    n_frames: int,
    seed: int = 0,
    lips: str = "natural",
    size: tuple[int, int] = (320, 240),
    subject: int = 0,
    band: "LightBand | None" = None,
    fps: float = 15.0,
):
    """Yield :class:`RenderedFrame` for a deterministic speaking sequence.

    ``seed`` selects poses, lighting and noise; ``subject`` the colours. ``band``: a
    coloured light band sweeping across the frames (frame k lit at t = k / ``fps``);
    the masks and outlines are those of the unlit frames (light moves no contour).
    """
    poses = sequence_poses(n_frames, seed, size)
    looks = sequence_looks(n_frames, seed, lips, subject)
    for k, (shape, look) in enumerate(zip(poses, looks)):
        f = render(shape, look, size=size, seed=seed * 100003 + k)
        yield f if band is None or band.strength == 0 else replace(f, image=apply_light_band(f.image, band, k / fps))


def with_lighting(look: Look, gain: float, cast: tuple[float, float, float]) -> Look:
    """A copy of ``look`` under other lighting (for lighting-change tests)."""
    return replace(look, gain=gain, cast=cast)


def latent_mode_poses(
    n_frames: int, seed: int, size: tuple[int, int] = (320, 240)
) -> tuple[list[MouthShape], np.ndarray]:
    """Poses driven by exactly three independent latent modes, with no rig drift.

    Returns
    -------
    poses : list of MouthShape
    modes : ndarray, shape (n_frames, 3)
        Per frame: jaw opening (0 … 1), smile (-1 … 1), mouth width (-1 … 1).
        The opening also thins the lips a little, as a real jaw does.
    """
    rng = np.random.default_rng(seed)
    width, height = size
    scale = width / 320.0
    kernel = np.exp(-0.5 * (np.arange(-6, 7) / 2.5) ** 2)
    kernel /= kernel.sum()

    def smooth(v):
        out = np.convolve(np.pad(v, 6, mode="edge"), kernel, mode="valid")
        return out / max(np.abs(out).max(), 1e-9)

    opening = np.clip(0.5 + 0.5 * smooth(rng.uniform(-1, 1, n_frames)), 0.0, 1.0)
    smile = smooth(rng.uniform(-1, 1, n_frames))
    wide = smooth(rng.uniform(-1, 1, n_frames))
    poses = [
        MouthShape(
            cx=width / 2, cy=height / 2 + 6 * scale,
            half_width=(76.0 + 8.0 * wide[k]) * scale,
            upper_thickness=(15.0 - 3.0 * opening[k]) * scale,
            lower_thickness=(20.0 - 4.0 * opening[k]) * scale,
            opening=opening[k] * 48.0 * scale,
            smile=3.0 * smile[k] * scale,
        )
        for k in range(n_frames)
    ]
    return poses, np.stack([opening, smile, wide], axis=1)


def key_shape_poses(size: tuple[int, int] = (320, 240)) -> dict[str, MouthShape]:
    """The speaker's versions of the character's four key shapes, for mapping tests and demos."""
    width, height = size
    s = width / 320.0
    base = dict(cx=width / 2, cy=height / 2 + 6 * s)
    return {
        "open": MouthShape(**base, half_width=70 * s, upper_thickness=12 * s, lower_thickness=16 * s,
                           opening=46 * s),
        "closed": MouthShape(**base, half_width=76 * s, upper_thickness=15 * s, lower_thickness=20 * s,
                             opening=0.0),
        "clenched": MouthShape(**base, half_width=82 * s, upper_thickness=11 * s, lower_thickness=14 * s,
                               opening=0.0, smile=-1.5 * s),
        "e": MouthShape(**base, half_width=84 * s, upper_thickness=13 * s, lower_thickness=17 * s,
                        opening=14 * s, smile=3.0 * s),
    }


# Colours of the projector light band (RGB): the warm yellow, green and white.
BAND_COLOURS = {"yellow": (255.0, 214.0, 120.0), "green": (110.0, 255.0, 120.0), "white": (255.0, 255.0, 255.0)}


@dataclass(frozen=True)
class LightBand:
    """A coloured light band sweeping sideways across the frame (projector light).

    Each pixel is mixed towards ``colour`` by ``strength · p(d)``, where ``d`` is its
    distance across the band's centre line and ``p`` is 1 inside the band, 0 outside,
    with raised-cosine edges ``softness`` of the width wide (half-height width =
    ``width``). Sizes are fractions of the frame width, so the band scales with it:
    the issue's 90 px in a 400×300 frame is ``width = 0.225``.

    Attributes
    ----------
    strength : float
        Largest mix, 0 … 1 (0.45: a pixel goes 45 % of the way to the colour).
    colour : str or (r, g, b)
        A :data:`BAND_COLOURS` name or an RGB triple, 0-255.
    width, softness : float
        Half-height width (fraction of the frame width) and edge width (fraction of ``width``).
    period_s : float
        Time for the centre line to cross from one band width left of the frame to one
        band width right of it; the sweep then starts again.
    tilt_deg : float
        Angle of the band from vertical.
    phase : float
        Where in its sweep the band is at t = 0 (0 … 1).
    """

    strength: float = 0.45
    colour: object = "yellow"
    width: float = 0.225
    softness: float = 0.35
    period_s: float = 4.0
    tilt_deg: float = 10.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.strength <= 1.0:
            raise ValueError(f"band strength must be within [0, 1], got {self.strength}")
        if not (0.0 < self.width <= 2.0 and 0.0 <= self.softness <= 1.0 and self.period_s > 0):
            raise ValueError(f"band width must be in (0, 2], softness in [0, 1], period > 0, got {self}")
        band_rgb(self.colour)

    @classmethod
    def seeded(cls, strength: float, colour="yellow", period_s: float = 4.0, seed: int = 0) -> "LightBand":
        """A band whose starting phase and tilt (±15°) come from ``seed`` (deterministic)."""
        rng = np.random.default_rng(seed + 4099)
        return cls(strength=strength, colour=colour, period_s=period_s,
                   tilt_deg=float(rng.uniform(-15.0, 15.0)), phase=float(rng.uniform(0.0, 1.0)))


def band_rgb(colour) -> tuple[float, float, float]:
    """RGB of a band colour given by name or as a triple."""
    if isinstance(colour, str):
        if colour not in BAND_COLOURS:
            raise ValueError(f"band colour must be one of {', '.join(BAND_COLOURS)} or an RGB triple, got {colour!r}")
        return BAND_COLOURS[colour]
    rgb = tuple(float(c) for c in colour)
    if len(rgb) != 3 or not all(0.0 <= c <= 255.0 for c in rgb):
        raise ValueError(f"band colour must be three values in [0, 255], got {colour!r}")
    return rgb


def light_band_weight(shape: tuple[int, int], band: LightBand, t: float, origin: tuple[float, float] = (0.0, 0.0),
                      frame_size: tuple[int, int] | None = None) -> np.ndarray:
    """How far each pixel is mixed towards the band colour at time ``t``.

    Parameters
    ----------
    shape : (h, w)
        Size of the image (a whole frame, or a crop of one).
    band : LightBand
    t : float
        Seconds since the start of the sweep.
    origin : (x, y)
        Where the image's pixel (0, 0) sits in the frame (a crop's offset), so a crop
        sees the same light as its frame.
    frame_size : (W, H), optional
        The frame the band's sizes are fractions of (default: the image itself).

    Returns
    -------
    ndarray, shape (h, w), float32, in [0, strength]
    """
    h, w = shape
    fw, fh = frame_size if frame_size is not None else (w, h)
    width = band.width * fw
    soft = band.softness * width
    u = ((t / band.period_s + band.phase) % 1.0)
    centre = -width + u * (fw + 2 * width)  # where the centre line crosses the frame's middle row
    a = math.radians(band.tilt_deg)
    xs = origin[0] + np.arange(w, dtype=np.float32)
    ys = origin[1] + np.arange(h, dtype=np.float32) - 0.5 * (fh - 1)
    # Signed distance across the band from its centre line (tilted from vertical by tilt_deg).
    d = np.abs((xs[None, :] - centre) * math.cos(a) + ys[:, None] * math.sin(a))
    if soft > 0:
        z = np.clip((d - (0.5 * width - 0.5 * soft)) / soft, 0.0, 1.0)
        p = 0.5 * (1.0 + np.cos(math.pi * z))
    else:
        p = (d <= 0.5 * width).astype(np.float32)
    return (band.strength * p).astype(np.float32)


def apply_light_band(image: np.ndarray, band: LightBand, t: float, origin: tuple[float, float] = (0.0, 0.0),
                     frame_size: tuple[int, int] | None = None) -> np.ndarray:
    """``image`` under the light band at time ``t``: each pixel mixed towards the band colour.

    ``out = (1 - m) · image + m · colour`` with ``m`` from :func:`light_band_weight`
    (rounded to nearest, uint8). Light changes no contour: masks and outlines of a
    rendered frame stay true.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    band, t, origin, frame_size
        See :func:`light_band_weight`.

    Returns
    -------
    ndarray, shape (h, w, 3), uint8 BGR (a new array)
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an (h, w, 3) uint8 BGR image, got {image.shape} {image.dtype}")
    m = light_band_weight(image.shape[:2], band, t, origin, frame_size)[..., None]
    bgr = np.asarray(band_rgb(band.colour)[::-1], np.float32)
    out = image.astype(np.float32) * (1.0 - m) + m * bgr
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)
