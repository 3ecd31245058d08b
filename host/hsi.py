"""HSI colour space exactly as in the paper (section 2.2), not OpenCV's HSV.

For a pixel with channels R, G, B (0-255):

- ``I = (R + G + B) / 3``                      (0 … 255, same units as the input)
- ``S = 1 - min(R, G, B) / I``                 (0 … 1)
- ``θ = arccos( ((R-G) + (R-B)) / (2 sqrt((R-G)² + (R-B)(G-B))) )`` in degrees,
  ``H = θ`` when ``B <= G`` and ``H = 360 - θ`` when ``B > G``  (0 … 360)

The formula leaves two cases undefined; lipcap defines them:

- grey pixels (R = G = B, the arccos denominator is 0): ``H = 0``;
- black pixels (I = 0): ``S = 0`` (and ``H = 0``, being grey).
"""
from __future__ import annotations

import math

import numpy as np

from .validate import check_bgr_image


def hsi_pixel_reference(r: int, g: int, b: int) -> tuple[float, float, float]:
    """One pixel's ``(H, S, I)`` straight from the paper's formula (slow oracle).

    Parameters
    ----------
    r, g, b : int
        Channel values 0-255.

    Returns
    -------
    (h, s, i) : tuple of float
        Hue in degrees [0, 360), saturation [0, 1], intensity [0, 255].
    """
    r, g, b = float(r), float(g), float(b)
    i = (r + g + b) / 3.0
    s = 0.0 if i == 0 else 1.0 - min(r, g, b) / i
    den = math.sqrt((r - g) ** 2 + (r - b) * (g - b))
    if den == 0:
        h = 0.0
    else:
        c = ((r - g) + (r - b)) / (2.0 * den)
        theta = math.degrees(math.acos(max(-1.0, min(1.0, c))))
        h = 360.0 - theta if b > g else theta
        if h >= 360.0:
            h -= 360.0
    return h, s, i


def bgr_to_hsi(image: np.ndarray) -> np.ndarray:
    """Convert a BGR image to the paper's HSI, vectorised.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR image.

    Returns
    -------
    hsi : ndarray, shape (H, W, 3), float64
        Channels ``[..., 0]`` hue in degrees [0, 360), ``[..., 1]`` saturation
        [0, 1], ``[..., 2]`` intensity [0, 255]. Grey pixels have hue 0, black
        pixels saturation 0 (see module docstring).

    Raises
    ------
    InputArrayError
        If ``image`` is not a non-empty (H, W, 3) uint8 array.
    """
    check_bgr_image(image)
    f = image.astype(np.float64)
    b, g, r = f[..., 0], f[..., 1], f[..., 2]
    total = r + g + b
    i = total / 3.0
    mn = np.minimum(np.minimum(r, g), b)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(total > 0, 1.0 - mn / np.where(i > 0, i, 1.0), 0.0)
        den = np.sqrt((r - g) ** 2 + (r - b) * (g - b))
        c = np.clip(((r - g) + (r - b)) / (2.0 * np.where(den > 0, den, 1.0)), -1.0, 1.0)
    theta = np.degrees(np.arccos(c))
    h = np.where(b > g, 360.0 - theta, theta)
    h = np.where(den > 0, h, 0.0)
    h = np.where(h >= 360.0, h - 360.0, h)
    return np.stack([h, s, i], axis=-1)
