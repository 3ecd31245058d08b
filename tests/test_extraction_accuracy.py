"""The issue's accuracy targets on generated frames not used for calibration."""
import numpy as np
import pytest

from lipcap.hil_sim.evaluate import score_synthetic
from lipcap.hil_sim.synth import generate_sequence
from lipcap.host.extract import Extractor, extract_contour
from lipcap.host.metrics import contour_error

from conftest import SUBJECT

N_TEST = 100


@pytest.mark.parametrize("lips", ["natural", "blue"])
def test_contour_error_targets(lips):
    score = score_synthetic(lips, n_test=N_TEST)
    assert score.calibration.calibration.mean_iou > 0.85
    e = score.errors
    assert score.found_fraction >= 0.99
    assert np.median(e) <= 0.5, np.median(e)
    assert np.percentile(e, 95) <= 1.0, np.percentile(e, 95)
    # Sub-pixel edges are what beats the pixel-level contour.
    assert np.median(e) < 0.5 * np.median(score.pixel_errors)


def test_extractor_and_function_agree(calibrated):
    lips, result = calibrated
    f = next(generate_sequence(1, seed=303, lips=lips, subject=SUBJECT))
    a = Extractor(result.calibration, adapt_lighting=False)(f.image)  # the lookup table …
    b = extract_contour(f.image, result.calibration)  # … and the float thresholds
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


def test_lips_reaching_the_roi_edge_are_flagged(calibrated):
    """A mouth that slid past the calibrated ROI still gives a contour, but part of it is the ROI's
    edge: the extraction says so (the run and extract report it)."""
    lips, result = calibrated
    calib = result.calibration
    f = next(generate_sequence(1, seed=305, lips=lips, subject=SUBJECT))
    ex = Extractor(calib)
    assert not ex(f.image).at_roi_edge
    top = int(np.nonzero(f.lip_mask.any(axis=1))[0][0])
    shift = top - calib.roi.y + 6  # the upper lip now starts 6 rows above the ROI
    moved = np.roll(f.image, -shift, axis=0)
    res = ex(moved)
    assert res.found and res.at_roi_edge


def test_a_frame_of_another_size_than_the_calibration_is_refused(calibrated):
    """The ROI is in the calibration's frame coordinates: a larger frame would be cut at the wrong
    place without a word (the ROI still fits), so the extractor says what is wrong."""
    from lipcap.errors import InputArrayError

    lips, result = calibrated
    f = next(generate_sequence(1, seed=306, lips=lips, subject=SUBJECT))
    bigger = np.pad(f.image, ((40, 0), (0, 80), (0, 0)), mode="edge")
    ex = Extractor(result.calibration)
    with pytest.raises(InputArrayError, match="recalibrate for this camera size"):
        ex(bigger)
    assert ex(f.image).found  # the calibrated size works as before
