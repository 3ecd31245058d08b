"""The issue's accuracy targets on generated frames not used for calibration."""
import numpy as np

from lipcap.hil_sim.synth import generate_sequence
from lipcap.host.extract import Extractor, extract_contour
from lipcap.host.metrics import contour_error

from conftest import SUBJECT

N_TEST = 100


def test_contour_error_targets(calibrated):
    lips, result = calibrated
    calib = result.calibration
    assert result.calibration.mean_iou > 0.85
    extractor = Extractor(calib)
    errors, pixel_errors, found = [], [], 0
    for f in generate_sequence(N_TEST, seed=202, lips=lips, subject=SUBJECT):
        res = extractor(f.image)
        if not res.found:
            continue
        found += 1
        errors.append(contour_error(res.contour, f.outline))
        if len(pixel_errors) < 20:
            px = extract_contour(f.image, calib, subpixel=False)
            pixel_errors.append(contour_error(px.contour, f.outline))
    e = np.asarray(errors)
    assert found >= 0.99 * N_TEST
    assert np.median(e) <= 0.5, np.median(e)
    assert np.percentile(e, 95) <= 1.0, np.percentile(e, 95)
    # Sub-pixel edges are what beats the pixel-level contour.
    assert np.median(e) < 0.5 * np.median(pixel_errors)


def test_extractor_and_function_agree(calibrated):
    lips, result = calibrated
    f = next(generate_sequence(1, seed=303, lips=lips, subject=SUBJECT))
    a = Extractor(result.calibration)(f.image)
    b = extract_contour(f.image, result.calibration)
    np.testing.assert_allclose(a.contour, b.contour)


def test_contour_is_in_input_frame_coordinates(calibrated):
    """The ROI crop is undone: cropping first and saying so gives the same points."""
    lips, result = calibrated
    calib = result.calibration
    f = next(generate_sequence(1, seed=304, lips=lips, subject=SUBJECT))
    roi = calib.roi
    crop = f.image[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w]
    full = extract_contour(f.image, calib)
    cropped = extract_contour(crop, calib, roi_applied=True)
    np.testing.assert_allclose(full.contour, cropped.contour)
    assert contour_error(full.contour, f.outline) < 0.5


def test_frame_without_lips_is_not_found(calibrated):
    lips, result = calibrated
    f = next(generate_sequence(1, seed=305, lips=lips, subject=SUBJECT))
    skin = np.ascontiguousarray(np.broadcast_to(f.image[5, 5], f.image.shape))
    res = extract_contour(skin, result.calibration)
    assert not res.found and res.contour is None
