"""The ROI follows the lips when the rig slips, and stays put otherwise."""
import numpy as np
import pytest

from conftest import SUBJECT
from lipcap.hil_sim.synth import generate_sequence
from lipcap.host.calib import Roi
from lipcap.host.extract import Extractor
from lipcap.host.metrics import contour_error
from lipcap.host.roi_follow import RoiFollower


def test_moves_only_while_the_lips_touch_the_border_and_stays_in_the_frame():
    f = RoiFollower(Roi(10, 10, 40, 20), (60, 40), max_step_px=4)
    inside = np.zeros((20, 40), bool)
    inside[5:15, 5:35] = True
    assert f.update(True, False, inside) == Roi(10, 10, 40, 20)
    top = np.zeros((20, 40), bool)
    top[0:8, 10:30] = True  # the lips leave through the top: move up, at most 4 px
    assert f.update(True, True, top) == Roi(10, 6, 40, 20)
    for _ in range(5):
        f.update(True, True, top)
    assert f.roi.y == 0 and f.offset == (0, -10) and f.moves == 3  # clamped at the frame's edge
    assert f.update(False, True, top) == f.roi  # no lips: nothing to follow


def test_a_slipping_rig_is_followed(calibrated):
    """The picture drifts up over 25 frames until every upper lip starts at least 8 px above the
    calibrated ROI (the rig slides down the face): with the ROI followed the lips stay inside it
    and the contour stays right; with it fixed they do not."""
    lips, result = calibrated
    calib = result.calibration
    frames = list(generate_sequence(40, seed=306, lips=lips, subject=SUBJECT))
    top = max(int(np.nonzero(f.lip_mask.any(axis=1))[0][0]) for f in frames)
    drift = top - calib.roi.y + 8
    errors = {}
    for follow in (False, True):
        ex = Extractor(calib)
        fol = RoiFollower(calib.roi, calib.frame_size)
        errs, edge = [], 0
        for k, f in enumerate(frames):
            shift = int(round(drift * min(1.0, k / 25)))  # drifts for 25 frames, then stays
            img = np.roll(f.image, -shift, axis=0)
            res = ex(img, t=k / 15, roi=fol.roi if follow else None)
            if follow:
                fol.update(res.found, res.at_roi_edge, res.mask)
            edge += res.at_roi_edge
            truth = f.outline - [0, shift]
            errs.append(contour_error(res.contour, truth) if res.found else np.inf)
        errors[follow] = (np.array(errs), edge)
    fixed_err, fixed_edge = errors[False]
    follow_err, follow_edge = errors[True]
    print(f"slipping rig ({lips}): frames at the ROI edge fixed {fixed_edge} / followed {follow_edge}; median "
          f"error over the last 10 frames fixed {np.median(fixed_err[-10:]):.2f} px / followed "
          f"{np.median(follow_err[-10:]):.2f} px")
    assert fixed_edge > 10 and np.median(fixed_err[-10:]) > 2.0  # lost the upper lip
    assert follow_edge < fixed_edge and np.median(follow_err[-10:]) < 0.5


def test_a_moved_roi_must_keep_its_size(calibrated):
    _, result = calibrated
    calib = result.calibration
    img = next(generate_sequence(1, seed=1, subject=SUBJECT)).image
    r = calib.roi
    with pytest.raises(Exception, match="keep the calibration's size"):
        Extractor(calib)(img, roi=Roi(r.x, r.y, r.w - 2, r.h))
