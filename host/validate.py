"""Input checks shared by the vision steps: each raises InputArrayError naming the problem."""
from __future__ import annotations

import numpy as np

from lipcap.errors import InputArrayError


def check_bgr_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Return ``image`` if it is a non-empty ``(H, W, 3)`` uint8 array, else raise."""
    if not isinstance(image, np.ndarray):
        raise InputArrayError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise InputArrayError(f"{name} must be uint8 (0-255 BGR), got dtype {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputArrayError(f"{name} must have shape (H, W, 3) in BGR order, got {image.shape}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise InputArrayError(f"{name} is empty: shape {image.shape}")
    return image


def check_mask(mask: np.ndarray, name: str = "mask") -> np.ndarray:
    """Return ``mask`` if it is a non-empty 2-D bool or uint8 array, else raise."""
    if not isinstance(mask, np.ndarray):
        raise InputArrayError(f"{name} must be a numpy array, got {type(mask).__name__}")
    if mask.dtype not in (np.bool_, np.uint8):
        raise InputArrayError(f"{name} must be bool or uint8, got dtype {mask.dtype}")
    if mask.ndim != 2:
        raise InputArrayError(f"{name} must be 2-D (H, W), got shape {mask.shape}")
    if mask.size == 0:
        raise InputArrayError(f"{name} is empty: shape {mask.shape}")
    return mask
