import numpy as np
import pytest

from lipcap.calibration.shape import fit_shape_model
from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds
from lipcap.errors import FileFormatError, InputArrayError
from lipcap.hil_sim.synth import latent_mode_poses, render, sequence_looks
from lipcap.host.calib import Roi
from lipcap.host.extract import Extractor
from lipcap.host.shape_model import LipShapeModel


@pytest.fixture(scope="module")
def latent():
    """Contours extracted from 90 frames driven by three known latent modes."""
    poses, modes = latent_mode_poses(90, seed=9)
    looks = sequence_looks(90, seed=9)
    frames = [render(p, lk, seed=k) for k, (p, lk) in enumerate(zip(poses, looks))]
    calib = calibrate_thresholds([LabelledFrame(str(k), f.image, f.lip_mask)
                                  for k, f in enumerate(frames[:15])]).calibration
    ex = Extractor(calib)
    contours = np.stack([ex(f.image).contour for f in frames])
    return contours, modes, calib


def test_three_modes_in_three_components_and_jaw_tracks(latent):
    contours, modes, calib = latent
    model = fit_shape_model(contours, calib, n_components=3)
    assert np.cumsum(model.explained_variance_ratio)[2] >= 0.95
    alpha = model.project_many(contours)
    r = np.corrcoef(alpha[:, 0], modes[:, 0])[0, 1]
    assert abs(r) >= 0.9, r
    # Units: each coefficient has one standard deviation over the fit frames.
    np.testing.assert_allclose(alpha.std(axis=0, ddof=1), 1.0, rtol=1e-9)
    np.testing.assert_allclose(alpha.mean(axis=0), 0.0, atol=1e-9)


def test_variance_target_chooses_n(latent):
    contours, _, calib = latent
    model = fit_shape_model(contours, calib, variance=0.95)
    assert model.n_components == 1 + np.searchsorted(np.cumsum(model.explained_variance_ratio), 0.95)


def test_project_reconstruct(latent):
    contours, _, calib = latent
    c = contours[7]
    full = fit_shape_model(contours, calib, n_components=89, normalisation="roi-centre")  # K - 1 directions
    np.testing.assert_allclose(full.reconstruct(full.project(c)), c, atol=1e-6)
    # Corner normalisation reconstructs the shape about the fit frames' mean corner midpoint.
    full = fit_shape_model(contours, calib, n_components=89)
    mid = 0.5 * (c[0] + c[100])
    np.testing.assert_allclose(full.reconstruct(full.project(c)), c - mid + full.origin, atol=1e-6)
    # ... so a whole-mouth shift (rig slip) does not change the coefficients.
    np.testing.assert_allclose(full.project(c + [3.0, -2.0]), full.project(c), atol=1e-9)
    three = fit_shape_model(contours, calib, n_components=3)
    a = three.project(c)
    np.testing.assert_allclose(three.project(three.reconstruct(a)), a, atol=1e-9)


def test_model_does_not_depend_on_where_the_roi_sits(latent):
    contours, _, calib = latent
    from dataclasses import replace

    moved = replace(calib, roi=Roi(calib.roi.x - 20, calib.roi.y - 10, calib.roi.w, calib.roi.h))
    a = fit_shape_model(contours, calib, n_components=3).project_many(contours)
    b = fit_shape_model(contours - [20, 10], moved, n_components=3).project_many(contours - [20, 10])
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_save_load_and_bad_files(latent, tmp_path):
    contours, _, calib = latent
    model = fit_shape_model(contours, calib, n_components=3, source="test")
    p = tmp_path / "lip.npz"
    model.save(p)
    back = LipShapeModel.load(p)
    np.testing.assert_array_equal(back.components, model.components)
    assert back.identity() == model.identity()
    assert back.meta["calibration"]["roi"]["w"] == calib.roi.w
    # Another version.
    import io
    import json

    with np.load(p) as z:
        arrays = dict(z)
    header = json.loads(bytes(arrays["header"]).decode())
    header["version"] = 2
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    (tmp_path / "v2.npz").write_bytes(buf.getvalue())
    with pytest.raises(FileFormatError, match="version 2"):
        LipShapeModel.load(tmp_path / "v2.npz")
    (tmp_path / "cut.npz").write_bytes(p.read_bytes()[:300])
    with pytest.raises(FileFormatError, match="not a readable"):
        LipShapeModel.load(tmp_path / "cut.npz")
    with pytest.raises(FileFormatError, match="not found"):
        LipShapeModel.load(tmp_path / "none.npz")


def test_bad_input(latent):
    contours, _, calib = latent
    with pytest.raises(InputArrayError, match="need at least 4 frames"):
        fit_shape_model(contours[:3], calib, n_components=3)
    with pytest.raises(InputArrayError, match="identical"):
        fit_shape_model(np.repeat(contours[:1], 10, axis=0), calib, n_components=2)
    bad = contours[:10].copy()
    bad[3, 5, 0] = np.nan
    with pytest.raises(InputArrayError, match="NaN"):
        fit_shape_model(bad, calib, n_components=2)
    model = fit_shape_model(contours, calib, n_components=2)
    with pytest.raises(InputArrayError, match="shape"):
        model.project(contours[0][:50])
    with pytest.raises(InputArrayError, match="NaN"):
        model.project(bad[3])


def _gesvd(a, full_matrices=True):
    """numpy.linalg.svd's signature over LAPACK's other SVD driver (gesvd, not gesdd)."""
    import scipy.linalg

    return scipy.linalg.svd(a, full_matrices=full_matrices, lapack_driver="gesvd")


def test_identity_is_the_same_for_a_refit_on_another_machine(latent, monkeypatch):
    """What another numpy, BLAS, LAPACK driver or CPU changes (the last bits of the contours and
    of the SVD) leaves the identity a mapping file names unchanged; a real change does not."""
    contours, _, calib = latent
    model = fit_shape_model(contours, calib, n_components=3)
    ulp = np.nextafter(contours, np.inf)  # every coordinate one ulp up
    assert fit_shape_model(ulp, calib, n_components=3).identity() == model.identity()
    import lipcap.pca

    monkeypatch.setattr(lipcap.pca.np.linalg, "svd", _gesvd)
    other = fit_shape_model(contours, calib, n_components=3)
    monkeypatch.undo()
    np.testing.assert_allclose(other.components, model.components, atol=1e-10)  # same signs too
    assert other.identity() == model.identity()
    assert fit_shape_model(contours, calib, n_components=2).identity() != model.identity()
    assert fit_shape_model(contours + [0.0, 1e-3], calib, n_components=3,
                           normalisation="roi-centre").identity() != fit_shape_model(
        contours, calib, n_components=3, normalisation="roi-centre").identity()


def test_no_frames_with_lips_is_a_clear_error(latent):
    _, _, calib = latent
    with pytest.raises(InputArrayError, match="lips were found in 0 frames"):
        fit_shape_model(np.zeros((0, 200, 2)), calib)
    with pytest.raises(InputArrayError, match="lips were found in 1 frame:"):
        fit_shape_model(np.zeros((1, 200, 2)), calib)
