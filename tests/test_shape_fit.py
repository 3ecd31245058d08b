"""Contours constrained by the lip shape model: a spike into the chin is repaired, clean contours kept."""
import cv2
import numpy as np
import pytest

from lipcap.calibration.shape import fit_shape_model
from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
from lipcap.errors import InputArrayError
from lipcap.hil_sim.synth import generate_sequence
from lipcap.host.extract import Extractor
from lipcap.host.metrics import contour_error, point_to_polyline_distance
from lipcap.host.shape_fit import ShapeFitConfig


@pytest.fixture(scope="module")
def setup():
    train = list(generate_sequence(30, seed=101, subject=3))
    calib = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask)
                                  for k, f in enumerate(train[:12])]).calibration
    plain = Extractor(calib, adapt_lighting=False, shape_prior=None)  # the column scan as it is
    model = fit_shape_model([plain(f.image).contour for f in train], calib, n_components=3)
    return calib, plain, Extractor(calib, adapt_lighting=False, shape_model=model), model


def _spiked(frame, column_frac=0.4, radius=4):
    """The frame with a lip-coloured blob touching the lower lip from below (a red shadow, a crumb)."""
    img = frame.image.copy()
    colour = tuple(float(v) for v in np.median(img[frame.lip_mask], axis=0))
    o = frame.outline
    lower = o[o[:, 1] > o[:, 1].mean()]
    x = o[:, 0].min() + column_frac * (o[:, 0].max() - o[:, 0].min())
    y = lower[np.argmin(np.abs(lower[:, 0] - x)), 1]
    cv2.circle(img, (int(round(x)), int(round(y + radius - 1))), radius, colour, -1, cv2.LINE_AA)
    return img


def test_a_spike_into_the_chin_is_repaired(setup):
    _, plain, constrained, _ = setup
    worst_plain, worst_fit, replaced = [], [], []
    for f in list(generate_sequence(6, seed=202, subject=3)):
        img = _spiked(f)
        a, b = plain(img), constrained(img)
        worst_plain.append(point_to_polyline_distance(a.contour, f.outline).max())
        worst_fit.append(point_to_polyline_distance(b.contour, f.outline).max())
        replaced.append(b.shape_replaced)
    assert min(worst_plain) > 2.0  # the blob really makes a spike …
    assert np.median(worst_fit) < 0.5 * np.median(worst_plain)  # … that the model cannot make
    assert min(replaced) > 0


def test_clean_contours_keep_their_accuracy(setup):
    _, plain, constrained, _ = setup
    e_plain, e_fit, frac = [], [], []
    for f in generate_sequence(8, seed=203, subject=3):
        a, b = plain(f.image), constrained(f.image)
        e_plain.append(contour_error(a.contour, f.outline))
        e_fit.append(contour_error(b.contour, f.outline))
        frac.append(b.shape_replaced / (2 * len(np.unique(np.round(a.contour[:, 0])))))
    assert np.median(e_fit) <= np.median(e_plain) + 0.03
    assert np.median(e_fit) < 0.25


def test_model_and_extractor_must_agree_on_points(setup):
    calib, _, _, model = setup
    with pytest.raises(InputArrayError, match="200-point"):
        Extractor(calib, n_points=100, shape_model=model)


def test_config_rejects_nonsense():
    with pytest.raises(ValueError):
        ShapeFitConfig(k=0)
    with pytest.raises(ValueError):
        ShapeFitConfig(iterations=0)


def test_a_float32_model_file_fits_the_same(setup, tmp_path):
    """A lip model saved with float32 arrays (another tool's) loads and constrains like the float64 one."""
    import dataclasses

    from lipcap.host.shape_model import LipShapeModel

    calib, _, _, model = setup
    f32 = dataclasses.replace(model, mean=model.mean.astype(np.float32),
                              components=model.components.astype(np.float32), std=model.std.astype(np.float32))
    f32.save(tmp_path / "f32.npz")
    loaded = LipShapeModel.load(tmp_path / "f32.npz")
    a = Extractor(calib, adapt_lighting=False, shape_model=model)
    b = Extractor(calib, adapt_lighting=False, shape_model=loaded)
    for f in generate_sequence(3, seed=202, subject=3):
        img = _spiked(f)
        ra, rb = a(img), b(img)
        assert ra.shape_replaced == rb.shape_replaced
        np.testing.assert_allclose(ra.contour, rb.contour, atol=1e-3)
