import numpy as np
import pytest
from sklearn.decomposition import PCA

from lipcap.errors import InputArrayError
from lipcap.pca import pca_fit


def _data(seed=0, k=80, d=40):
    rng = np.random.default_rng(seed)
    latent = rng.normal(size=(k, 4)) * [5.0, 3.0, 1.0, 0.3]
    basis = np.linalg.qr(rng.normal(size=(d, 4)))[0].T
    return latent @ basis + rng.normal(scale=0.01, size=(k, d)) + rng.normal(size=d) * 10


def test_matches_scikit_learn_up_to_sign():
    x = _data()
    ours = pca_fit(x)
    ref = PCA(n_components=10, svd_solver="full").fit(x)
    np.testing.assert_allclose(ours.explained_variance_ratio[:10], ref.explained_variance_ratio_, rtol=1e-6)
    np.testing.assert_allclose(ours.mean, ref.mean_, rtol=1e-9, atol=1e-12)
    for a, b in zip(ours.components[:4], ref.components_[:4]):
        sign = np.sign(a @ b)
        np.testing.assert_allclose(a, sign * b, rtol=1e-6, atol=1e-9 * np.abs(b).max())
    np.testing.assert_allclose(ours.std[:4] ** 2, ref.explained_variance_[:4], rtol=1e-6)


def test_sign_convention_is_deterministic_under_refits():
    x = _data()
    a = pca_fit(x).components[:4]
    b = pca_fit(x[::-1] * 1.0).components[:4]  # same data, other order
    np.testing.assert_allclose(a, b, atol=1e-9)
    big = np.argmax(np.abs(a), axis=1)
    assert (a[np.arange(4), big] > 0).all()


def test_variance_target():
    fit = pca_fit(_data())
    assert fit.n_for_variance(0.5) == 1
    assert fit.n_for_variance(0.999) >= 3
    with pytest.raises(InputArrayError):
        fit.n_for_variance(1.5)


@pytest.mark.parametrize("bad,msg", [
    (np.zeros((1, 5)), "at least 2"), (np.ones((10, 5)), "identical"),
    (np.array([[1.0, np.nan], [2.0, 3.0]]), "NaN"),
])
def test_bad_input(bad, msg):
    with pytest.raises(InputArrayError, match=msg):
        pca_fit(bad)
