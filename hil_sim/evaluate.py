"""Score the extraction chain on synthetic ground truth (calibrate on one sequence, test on another)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lipcap.calibration.thresholds import CalibrationResult, LabelledFrame, calibrate_thresholds
from lipcap.host.extract import Extractor, extract_contour
from lipcap.host.metrics import contour_error

from .synth import generate_sequence


@dataclass(frozen=True)
class SyntheticScore:
    """Per-frame contour errors (px) of the sub-pixel chain and of pixel-level contours."""

    lips: str
    calibration: CalibrationResult
    errors: np.ndarray
    pixel_errors: np.ndarray
    n_test: int

    @property
    def found_fraction(self) -> float:
        return self.errors.size / self.n_test


def score_synthetic(lips: str = "natural", n_calib: int = 15, n_test: int = 100,
                    calib_seed: int = 101, test_seed: int = 202, subject: int = 3,
                    n_pixel_level: int = 20, classifier: str = "lab-gmm") -> SyntheticScore:
    """Calibrate on ``n_calib`` frames of one sequence, score ``n_test`` frames of another.

    Both sequences show the same synthetic ``subject`` (thresholds are
    calibrated per subject); ``n_pixel_level`` of the test frames are also
    scored without sub-pixel refinement, for comparison.
    """
    train = [LabelledFrame(f"{k:04d}", f.image, f.lip_mask) for k, f in
             enumerate(generate_sequence(n_calib, seed=calib_seed, lips=lips, subject=subject))]
    result = calibrate_thresholds(train, classifier=classifier)
    extractor = Extractor(result.calibration)
    errors, pixel = [], []
    for f in generate_sequence(n_test, seed=test_seed, lips=lips, subject=subject):
        res = extractor(f.image)
        if not res.found:
            continue
        errors.append(contour_error(res.contour, f.outline))
        if len(pixel) < n_pixel_level:
            px = extract_contour(f.image, result.calibration, subpixel=False)
            pixel.append(contour_error(px.contour, f.outline))
    return SyntheticScore(lips, result, np.asarray(errors), np.asarray(pixel), n_test)
