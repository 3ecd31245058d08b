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


def test_the_graphs_crop_follows_a_slipping_rig(calibrated, tmp_path):
    """As above, but the simulated device's ImageManip crops (as an OAK's does) and the followed ROI
    goes to it as runtime configurations: each frame says where its crop started, is exactly that
    part of the picture, and the lips are found again once the crop has caught up."""
    import cv2

    from lipcap.hil_sim.recording import write_metadata
    from lipcap.hil_sim.sim_device import SimulatedDevice
    from lipcap.host.run import device_config

    lips, result = calibrated
    calib = result.calibration
    frames = list(generate_sequence(60, seed=306, lips=lips, subject=SUBJECT))
    top = max(int(np.nonzero(f.lip_mask.any(axis=1))[0][0]) for f in frames)
    drift = top - calib.roi.y + 8
    (tmp_path / "frames").mkdir()
    shifts, pictures = [], []
    for k, f in enumerate(frames):
        shifts.append(int(round(drift * min(1.0, k / 25))))
        pictures.append(np.roll(f.image, -shifts[-1], axis=0))
        cv2.imwrite(str(tmp_path / "frames" / f"{k:06d}.png"), pictures[-1])
    write_metadata(tmp_path, 15.0, calib.frame_size)
    ex = Extractor(calib)
    fol = RoiFollower(calib.roi, calib.frame_size, multiple=2)
    origins, errs = [], []
    with SimulatedDevice(tmp_path, device_config(calib), timing="fast", movable_crop=True) as dev:
        while (frame := dev.get(timeout=10.0)) is not None:
            k = frame.seq
            x, y = frame.crop_origin
            origins.append((x, y))
            roi = Roi(x, y, calib.roi.w, calib.roi.h)
            assert np.abs(frame.image.astype(int) - pictures[k][y:y + roi.h, x:x + roi.w]).max() <= 1
            res = ex(frame.image, roi_applied=True, roi=roi, t=k / 15)
            asked = fol.roi
            if fol.update(res.has_lip_regions, res.at_roi_edge, res.mask, roi=roi) != asked:
                dev.move_crop(fol.roi.x, fol.roi.y)
            truth = frames[k].outline - [0, shifts[k]]
            errs.append(contour_error(res.contour, truth) if res.found else np.inf)
    assert len(origins) == 60 and origins[0] == (calib.roi.x, calib.roi.y)
    assert all(x % 2 == 0 and y % 2 == 0 for x, y in origins)
    assert origins[-1][1] < calib.roi.y - 8 and fol.moves > 0  # the device's crop moved up with the lips
    assert np.median(errs[-10:]) < 0.5


def test_a_moved_crop_must_stay_even_and_inside_the_frame(calibrated):
    from lipcap.firmware_pipeline.graph import check_crop_origin
    from lipcap.host.run import device_config

    config = device_config(calibrated[1].calibration)
    r, (sw, sh) = config.roi, config.sensor_size
    check_crop_origin(config, 0, 0)
    check_crop_origin(config, sw - r.w - (sw - r.w) % 2, 0)
    for x, y in ((1, 0), (0, 3), (-2, 0), (sw - r.w + 2, 0), (0, sh - r.h + 2), (True, 0), (2.5, 0)):
        with pytest.raises(ValueError, match="crop"):
            check_crop_origin(config, x, y)


def test_a_roi_on_even_pixels_moves_in_even_steps():
    f = RoiFollower(Roi(10, 10, 40, 20), (61, 40), multiple=2)
    top = np.zeros((20, 40), bool)
    top[0:8, 10:31] = True  # lips half a pixel right of the middle, leaving through the top
    assert f.update(True, True, top) == Roi(10, 6, 40, 20)  # half a pixel right rounds to none; 4 up
    right = np.zeros((20, 40), bool)
    right[5:15, 30:40] = True
    for _ in range(10):
        f.update(True, True, right)
    assert f.roi.x == 20 and f.roi.x % 2 == 0  # 61 - 40 = 21: the last even origin inside
    with pytest.raises(ValueError, match="multiple of 2"):
        RoiFollower(Roi(11, 10, 40, 20), (61, 40), multiple=2)


def test_an_even_roi_does_not_rock_between_two_positions():
    """Lips 1 px right of the middle, pinned against the top of the frame (so always at the ROI's
    edge): with even steps the ROI must not go 2 px right, 2 px left, … for ever."""
    f = RoiFollower(Roi(20, 0, 40, 20), (100, 40), multiple=2)
    mask = np.zeros((20, 40), bool)
    mask[0:10, 11:30] = True  # centre column 20.5 vs the ROI's 19.5: 1 px right
    for _ in range(8):
        f.update(True, True, mask)
    assert f.moves == 0 and f.roi == Roi(20, 0, 40, 20)


def test_a_frame_cut_before_a_move_does_not_undo_it():
    """Frames in flight were cut at the old ROI: one asking to move up moves the ROI from there
    (not again from the ROI already asked for), and a later one that does not move does not
    send it back."""
    f = RoiFollower(Roi(20, 20, 40, 20), (100, 80), multiple=2)
    old = Roi(20, 20, 40, 20)
    up = np.zeros((20, 40), bool)
    up[0:8, 10:30] = True
    for _ in range(3):  # three frames cut at the old ROI, all saying "up"
        assert f.update(True, True, up, roi=old) == Roi(20, 16, 40, 20)
    assert f.moves == 1
    both = np.zeros((20, 40), bool)
    both[:, 10:30] = True  # touching top and bottom, centred: no move on either axis
    assert f.update(True, True, both, roi=old) == Roi(20, 16, 40, 20) and f.moves == 1


def test_a_moved_roi_must_keep_its_size(calibrated):
    _, result = calibrated
    calib = result.calibration
    img = next(generate_sequence(1, seed=1, subject=SUBJECT)).image
    r = calib.roi
    with pytest.raises(Exception, match="keep the calibration's size"):
        Extractor(calib)(img, roi=Roi(r.x, r.y, r.w - 2, r.h))
