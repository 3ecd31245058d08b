import numpy as np
import pytest

from lipcap.calibration.mapping import PAPER_X, correspondence_matrix, fit_mapping
from lipcap.errors import FileFormatError, InputArrayError
from lipcap.host.mapping import Mapping

KEYS = ("open", "closed", "clenched", "e")


def _lip_keys(seed=0):
    """Lip coefficients (3 x 4) of four key frames."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(3, 4))


def test_exact_linear_case_is_recovered():
    a_lip = _lip_keys()
    s = correspondence_matrix(list(KEYS), KEYS)
    e_true = np.array([[0.8, -0.3], [0.2, 1.1]])
    a_cg = e_true @ (PAPER_X @ a_lip @ s)
    m = fit_mapping(a_lip, s, a_cg, PAPER_X)
    np.testing.assert_allclose(m.e_map, e_true, atol=1e-9)
    assert max(m.meta["residual"]) < 1e-9 and not m.meta["regularised"]
    for j in range(4):
        np.testing.assert_allclose(m.apply(a_lip[:, j]), a_cg[:, j], atol=1e-9)


def test_paper_x_signs_and_eq11():
    """The paper's X = [[-1,0,0],[0,-1,0]]: lip and character openings run opposite ways."""
    a_lip = _lip_keys(1)
    s = np.eye(4)
    a_cg = -a_lip[:2] * [[1.3], [0.7]]  # character components = minus the lip ones, scaled
    m = fit_mapping(a_lip, s, a_cg, PAPER_X)
    np.testing.assert_allclose(m.e_map, np.diag([1.3, 0.7]), atol=1e-9)
    for j in range(4):
        np.testing.assert_allclose(m.apply(a_lip[:, j]), a_cg[:, j], atol=1e-9)
        # Eq. (11) as printed (I_X instead of X) lands on the negated key shapes.
        np.testing.assert_allclose(m.apply_paper_eq11(a_lip[:, j]), -a_cg[:, j], atol=1e-9)
    # With signs chosen from the data the same X comes out, and the same E_map.
    auto = fit_mapping(a_lip, s, a_cg)
    np.testing.assert_array_equal(auto.x, PAPER_X)
    np.testing.assert_allclose(auto.e_map, m.e_map, atol=1e-9)


def test_several_frames_per_key_average():
    s = correspondence_matrix(["open", "open", "closed", "clenched", "e"], KEYS)
    assert s.shape == (5, 4)
    np.testing.assert_allclose(s[:, 0], [0.5, 0.5, 0, 0, 0])
    np.testing.assert_allclose(s.sum(axis=0), 1.0)


def test_singular_case_is_regularised_and_reported():
    a_lip = np.array([[1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0, 8.0], [0.0, 0.0, 0.0, 0.0]])
    a_cg = np.array([[1.0, -1.0, 0.5, 0.0], [0.0, 1.0, -1.0, 0.5]])
    m = fit_mapping(a_lip, np.eye(4), a_cg, np.array([[1.0, 0, 0], [0, 1.0, 0]]))
    assert m.meta["regularised"] and m.meta["ridge_lambda"] > 0
    assert np.isfinite(m.e_map).all()


def test_bad_input():
    with pytest.raises(InputArrayError, match="no frame: e"):
        correspondence_matrix(["open", "closed", "clenched"], KEYS)
    with pytest.raises(InputArrayError, match="unknown key shape"):
        correspondence_matrix(["open", "smile"], KEYS)
    a = _lip_keys()
    a[0, 1] = np.nan
    with pytest.raises(InputArrayError, match="NaN"):
        fit_mapping(a, np.eye(4), np.ones((2, 4)))
    with pytest.raises(InputArrayError, match="do not differ"):
        fit_mapping(np.ones((3, 4)) * 0, np.eye(4), np.ones((2, 4)))
    with pytest.raises(InputArrayError, match="X must be"):
        fit_mapping(_lip_keys(), np.eye(4), np.ones((2, 4)), np.ones((2, 2)))


def test_mapping_file_round_trip(tmp_path):
    m = fit_mapping(_lip_keys(), np.eye(4), _lip_keys(2)[:2], PAPER_X, meta={"character": "abc"})
    p = tmp_path / "map.json"
    m.save(p)
    back = Mapping.load(p)
    np.testing.assert_allclose(back.e_map, m.e_map)
    assert back.meta["character"] == "abc"
    p.write_text(p.read_text().replace('"version": 1', '"version": 7'))
    with pytest.raises(FileFormatError, match="version 7"):
        Mapping.load(p)
    with pytest.raises(InputArrayError):
        back.apply([1.0, np.nan, 0.0])


@pytest.mark.parametrize("field,value,message", [
    ("e_map", [[1e308, 0.0, 0.0], [0.0, 1.0, 0.0]], "within"),
    ("e_map", [[float("nan"), 0.0, 0.0], [0.0, 1.0, 0.0]], "finite"),
    ("x", [[-1.0, 0.0, 0.0], [0.0, 0.5, 0.0]], "-1, 0 and 1"),
])
def test_a_damaged_mapping_is_refused(tmp_path, field, value, message):
    """An E_map entry of 1e308 would send -8e306 to the puppet: refused on load."""
    import json

    m = fit_mapping(_lip_keys(), np.eye(4), _lip_keys(2)[:2], PAPER_X)
    p = tmp_path / "map.json"
    m.save(p)
    data = json.loads(p.read_text())
    data[field] = value
    p.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match=message):
        Mapping.load(p)


def test_the_exchange_matrix_option_names_what_is_wrong():
    from lipcap.calibration.mapping_cli import parse_keys, parse_x
    from lipcap.errors import ConfigError

    np.testing.assert_array_equal(parse_x("-1,0,0;0,-1,0"), PAPER_X)
    for text, message in (("-1,0;0,2", r"got \[2.0\]"), ("1,nan", "got"), ("1,0;0", "expected"),
                          ("a,b", "expected")):
        with pytest.raises(ConfigError, match=message):
            parse_x(text)
    with pytest.raises(ConfigError, match="'open' is not KEY=FRAME"):
        parse_keys("open,closed=3")
