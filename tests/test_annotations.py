"""Hand outlines by several annotators: their consensus, their spread, and the file format."""
import json

import numpy as np
import pytest

from lipcap.errors import FileFormatError, InputArrayError
from lipcap.hil_sim.annotations import annotator_spread, load_annotations, mean_outline
from lipcap.host.metrics import contour_error


def _lips(cx=100.0, cy=50.0, w=80.0, up=12.0, low=16.0, n=40, reverse=False, start=0):
    """A lens-shaped outline: left corner, upper lip, right corner, lower lip (x, y; y down)."""
    t = np.linspace(0, np.pi, n // 2, endpoint=False)
    x_up = cx - 0.5 * w * np.cos(t)
    upper = np.stack([x_up, cy - up * np.sin(t)], 1)
    lower = np.stack([cx + 0.5 * w * np.cos(t), cy + low * np.sin(t)], 1)
    o = np.vstack([upper, lower])
    if reverse:
        o = o[::-1]
    return np.roll(o, start, axis=0)


def test_consensus_of_two_offset_outlines_lies_between_them():
    a, b = _lips(cy=49.0), _lips(cy=51.0)
    m = mean_outline([a, b])
    assert m.shape == (200, 2)
    assert contour_error(m, _lips(cy=50.0)) < 0.05
    # Left corner first, right corner half way round, upper lip above the lower.
    assert m[0, 0] == pytest.approx(60.0, abs=0.01) and m[100, 0] == pytest.approx(140.0, abs=0.01)
    assert m[1:100, 1].mean() < m[101:, 1].mean()


def test_consensus_ignores_start_point_and_direction():
    ref = mean_outline([_lips()])
    for o in (_lips(reverse=True), _lips(start=7), _lips(reverse=True, start=13)):
        assert contour_error(mean_outline([o]), ref) < 1e-6
        assert np.abs(mean_outline([o])[[0, 100]] - ref[[0, 100]]).max() < 1e-9


def test_consensus_rejects_bad_outlines():
    with pytest.raises(InputArrayError):
        mean_outline([])
    with pytest.raises(InputArrayError):
        mean_outline([np.array([[0.0, 0.0], [1.0, np.nan], [2.0, 0.0]])])
    with pytest.raises(InputArrayError, match="even"):
        mean_outline([_lips()], n_points=7)


def _write(tmp_path, frames, **top):
    p = tmp_path / "a.json"
    p.write_text(json.dumps({"frames": frames, **top}))
    return p


def test_file_with_two_annotators_gives_consensus_spread_and_each_alone(tmp_path):
    a, b = _lips(cy=49.0), _lips(cy=51.0)
    p = _write(tmp_path, [{"frame": 7, "placement": "x", "outer": a.tolist(),
                           "by": {"B": {"outer": b.tolist(), "inner": None}}}], annotator="A")
    (c,) = load_annotations(p)
    assert sorted(c.by) == ["A", "B"]
    assert contour_error(c.outer, _lips(cy=50.0)) < 0.05
    assert annotator_spread(c) == pytest.approx(contour_error(a, b))
    assert 1.5 < annotator_spread(c) < 2.5  # 2 px apart in the middle, less at the corners
    (only_b,) = load_annotations(p, who="B")
    assert np.array_equal(only_b.outer, b)
    assert load_annotations(p, who="nobody") == []


def test_single_annotator_keeps_own_outline_and_has_no_spread(tmp_path):
    a = _lips()
    (c,) = load_annotations(_write(tmp_path, [{"frame": 1, "outer": a.tolist()}]))
    assert np.array_equal(c.outer, a) and annotator_spread(c) is None and list(c.by) == ["first"]


def test_an_opening_seen_by_one_annotator_stays_in_the_consensus(tmp_path):
    inner = _lips(w=50, up=3, low=4)
    p = _write(tmp_path, [{"frame": 1, "outer": _lips().tolist(), "inner": inner.tolist(),
                           "by": {"B": {"outer": _lips().tolist()}}}])
    (c,) = load_annotations(p)
    assert c.inner is not None and not c.mask((120, 200))[50, 100]


def test_damaged_second_annotator_is_named(tmp_path):
    p = _write(tmp_path, [{"frame": 3, "outer": _lips().tolist(), "by": {"B": {"outer": [[1, 2]]}}}])
    with pytest.raises(FileFormatError, match="frame 3 by B"):
        load_annotations(p)
    p = _write(tmp_path, [{"frame": 3}])
    with pytest.raises(FileFormatError, match="no outer outline"):
        load_annotations(p)


def test_shifted_moves_every_outline():
    from lipcap.hil_sim.annotations import Annotation

    a = Annotation(0, _lips(), None, "p", {"A": (_lips(), None), "B": (_lips(cy=52.0), _lips(w=40, up=2, low=2))})
    s = a.shifted(10, 20)
    assert np.allclose(s.outer, a.outer - [10, 20])
    assert np.allclose(s.by["B"][1], a.by["B"][1] - [10, 20]) and s.by["A"][1] is None


def test_blunt_corners_give_the_same_consensus_whatever_the_start_and_direction():
    # Outlines ending in a vertical run of points (two share the smallest and the largest x).
    o = np.array([[60.0, 48.0], [80.0, 40.0], [100.0, 38.0], [120.0, 40.0], [140.0, 47.0], [140.0, 53.0],
                  [120.0, 62.0], [100.0, 65.0], [80.0, 62.0], [60.0, 52.0]])
    ref = mean_outline([o])
    assert np.allclose(ref[0], [60.0, 50.0]) and np.allclose(ref[100], [140.0, 50.0])
    for start in range(len(o)):
        for d in (o, o[::-1]):
            m = mean_outline([np.roll(d, start, axis=0)])
            assert np.abs(m - ref).max() < 1e-9


@pytest.mark.parametrize("data, match", [
    ([], "list of frames"),
    ({"frames": [[1, 2]]}, "not an object"),
    ({"frames": [{"frame": 1, "outer": _lips().tolist(), "by": []}]}, "not an object"),
    ({"frames": [{"frame": 1, "outer": _lips().tolist(), "by": {"B": []}}]}, "by B"),
    ({"frames": [{"frame": 1, "outer": _lips().tolist(), "by": {"consensus": {"outer": _lips().tolist()}}}]},
     "reserved"),
    ({"frames": [{"frame": 1, "outer": _lips().tolist()}, {"frame": 1, "outer": _lips().tolist()}]},
     "appears twice"),
])
def test_malformed_files_are_named_not_tracebacks(tmp_path, data, match):
    p = tmp_path / "a.json"
    p.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match=match):
        load_annotations(p)
