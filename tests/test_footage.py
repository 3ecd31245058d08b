"""The real-footage annotations (the clip itself is fetched by 'lipcap footage', never in tests)."""
import json

import numpy as np
import pytest

from lipcap.errors import FileFormatError
from lipcap.hil_sim.footage import Annotation, load_annotations


def test_shipped_annotations_are_valid_lip_outlines():
    anns = load_annotations()
    assert len(anns) >= 4
    for a in anns:
        assert 60 < a.width < 120  # lips ~80-95 px wide in the 640x360 clip
        m = a.mask((360, 640))
        assert 1000 < m.sum() < 4000
        # Left corner first, upper contour above the lower one.
        assert a.outer[0, 0] == a.outer[:, 0].min()


def test_polygon_mask_follows_pixel_centre_convention():
    square = Annotation(0, np.array([[2.0, 2.0], [5.0, 2.0], [5.0, 5.0], [2.0, 5.0]]), None)
    m = square.mask((8, 8))
    assert m[2:6, 2:6].all() and m.sum() == 16
    ring = Annotation(0, np.array([[0.0, 0.0], [7.0, 0.0], [7.0, 7.0], [0.0, 7.0]]),
                      np.array([[2.0, 2.0], [5.0, 2.0], [5.0, 5.0], [2.0, 5.0]]))
    assert not ring.mask((8, 8))[3, 3] and ring.mask((8, 8))[0, 0]


def test_damaged_annotation_file(tmp_path):
    p = tmp_path / "a.json"
    p.write_text(json.dumps({"frames": [{"frame": 0, "outer": [[1, 2]]}]}))
    with pytest.raises(FileFormatError, match="3"):
        load_annotations(p)
    p.write_text("{")
    with pytest.raises(FileFormatError):
        load_annotations(p)


def test_placements_group_the_shipped_frames():
    from lipcap.hil_sim.footage import by_placement

    groups = by_placement(load_annotations())
    assert list(groups) == ["closed", "smile"]
    assert [a.frame for a in groups["closed"]] == [0, 6, 12, 18, 24, 36, 48]
    assert [a.frame for a in groups["smile"]] == [240, 252, 264, 276, 288, 312]
    # Every frame drawn twice, blind (see the file's "about").
    assert all(len(a.by) == 2 for g in groups.values() for a in g)
    # Open smiles carry the mouth opening (teeth), so their masks are bands, not filled ovals.
    for a in groups["smile"]:
        assert a.inner is not None
        m = a.mask((360, 640))
        c = np.round(a.inner.mean(axis=0)).astype(int)
        assert not m[c[1], c[0]]


def test_annotation_without_placement_loads_as_default(tmp_path):
    p = tmp_path / "a.json"
    p.write_text(json.dumps({"frames": [{"frame": 3, "outer": [[1, 2], [5, 2], [3, 6]]}]}))
    (a,) = load_annotations(p)
    assert a.placement == "default" and a.frame == 3


def test_rig_views_centre_each_mouth_and_move_its_outline():
    from lipcap.errors import DatasetError
    from lipcap.hil_sim.footage import rig_views

    outer = np.array([[300.0, 400.0], [340.0, 390.0], [380.0, 401.0], [340.0, 412.0]])
    img = np.zeros((576, 720, 3), np.uint8)
    img[400, 340] = 255  # a marker at the corner midpoint
    a = Annotation(5, outer, None, "p", {"A": (outer, None)})
    views, (moved,) = rig_views({5: img}, [a], size=(320, 240))
    v = views[5]
    assert v.shape == (240, 320, 3)
    # The marker lands in the middle of the view and the outline moved with it.
    assert tuple(np.argwhere(v[..., 0] == 255)[0]) == (120, 160)
    assert np.allclose(moved.outer, outer - [180, 280]) and np.allclose(moved.by["A"][0], moved.outer)
    # A mouth near the border: the view stays inside the image.
    edge = Annotation(6, outer - [290, 0], None)
    views, (m,) = rig_views({6: img}, [edge], size=(320, 240))
    assert views[6].shape == (240, 320, 3) and m.outer[:, 0].min() == 10.0
    with pytest.raises(DatasetError, match="no still"):
        rig_views({}, [a])


@pytest.mark.parametrize("which, names", [("pyfeat", "C, D, E, original"), ("franck", "A, B")])
def test_evaluate_names_the_annotators_when_one_drew_nothing(tmp_path, which, names):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "lipcap.cli", "footage", "evaluate", "--set", which,
                        "--annotator", "nobody", "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "none")],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode != 0 and f"drawn by {names}" in r.stderr
    assert not (tmp_path / "out").exists() and not (tmp_path / "none").exists()  # nothing written or fetched


def _inside_or_on(poly, x, y):
    """Brute force, one point: on an edge (within 1e-9), else the even-odd crossing rule."""
    n = len(poly)
    for i in range(n):
        (ax, ay), (bx, by) = poly[i], poly[(i + 1) % n]
        cross = (bx - ax) * (y - ay) - (by - ay) * (x - ax)
        if abs(cross) < 1e-9 and min(ax, bx) - 1e-9 <= x <= max(ax, bx) + 1e-9 \
                and min(ay, by) - 1e-9 <= y <= max(ay, by) + 1e-9:
            return True
    inside = False
    for i in range(n):
        (ax, ay), (bx, by) = poly[i], poly[(i + 1) % n]
        if (ay <= y) != (by <= y) and ax + (y - ay) * (bx - ax) / (by - ay) > x:
            inside = not inside
    return inside


@pytest.mark.parametrize("seed", range(6))
def test_polygon_mask_matches_a_point_by_point_test(seed):
    """Sloped, flat and vertical edges, vertices on pixel centres, half-pixels and anywhere, parts
    off the image: the row-by-row fill agrees with testing every pixel centre on its own."""
    from lipcap.hil_sim.annotations import polygon_mask

    rng = np.random.default_rng(seed)
    for k in range(8):
        p = rng.uniform(-4, 24, (int(rng.integers(3, 12)), 2))
        p = np.round(p * (1, 2, 4)[k % 3]) / (1, 2, 4)[k % 3]  # whole, half and quarter pixels
        m = polygon_mask((20, 22), p)
        ref = np.array([[_inside_or_on(p.tolist(), x, y) for x in range(22)] for y in range(20)])
        assert np.array_equal(m, ref), (seed, k)


def test_polygon_mask_refuses_a_malformed_polygon():
    from lipcap.errors import InputArrayError
    from lipcap.hil_sim.annotations import polygon_mask

    for bad in (np.zeros((2, 2)), np.zeros((4, 3)), np.array([[0, 0], [5, np.nan], [5, 5]])):
        with pytest.raises(InputArrayError):
            polygon_mask((10, 10), bad)


@pytest.mark.parametrize("which, names", [("portraits", "F, G"), ("selfie", "H, I, J, K")])
def test_evaluate_names_the_annotators_of_the_new_sets(tmp_path, which, names):
    test_evaluate_names_the_annotators_when_one_drew_nothing(tmp_path, which, names)


def test_portraits_and_selfie_are_drawn_twice_blind():
    from lipcap.hil_sim.annotations import annotator_spread
    from lipcap.hil_sim.footage import PORTRAIT_ANNOTATIONS, SELFIE_ANNOTATIONS, by_placement

    people = load_annotations(PORTRAIT_ANNOTATIONS)
    assert [a.frame for a in people] == [1, 2, 3, 4, 5] and {a.placement for a in people} == {"people"}
    selfie = by_placement(load_annotations(SELFIE_ANNOTATIONS))
    assert {k: [a.frame for a in g] for k, g in selfie.items()} == {"neutral": [0, 6, 12],
                                                                   "grin": [30, 42, 58, 66, 70]}
    pairs = {66: ["I", "J"], 70: ["H", "K"]}  # the rest of the selfie by H and I
    for anns, (h, w) in ((people, (512, 512)), (sum(selfie.values(), []), (540, 960))):
        for a in anns:
            assert sorted(a.by) == (["F", "G"] if a.placement == "people" else pairs.get(a.frame, ["H", "I"]))
            assert 60 < a.width < 160  # lips ~80-140 px wide in these frames
            assert (a.outer >= 0).all() and (a.outer[:, 0] < w).all() and (a.outer[:, 1] < h).all()
            # Two people drawing blind agree to a few % of the width (each frame's own check).
            assert annotator_spread(a) < 0.05 * a.width, a.frame
    # The open mouths carry their opening; the pressed lips and the closed frames do not.
    assert [a.inner is not None for a in people] == [True, True, False, False, True]
    assert [a.inner is not None for a in selfie["neutral"]] == [False] * 3
    assert all(a.inner is not None for a in selfie["grin"] if a.frame != 70)


def test_read_frames_decodes_in_order_and_names_frames_it_cannot_reach(tmp_path):
    import cv2

    from lipcap.errors import DatasetError
    from lipcap.hil_sim.footage import read_frames, read_video

    path = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for k in range(12):
        writer.write(np.full((48, 64, 3), 20 * k, np.uint8))
    writer.release()
    every = read_video(path)
    got = read_frames(path, [9, 2, 5])
    assert sorted(got) == [2, 5, 9] and all(np.array_equal(got[k], every[k]) for k in got)
    # Each frame is the one of its number: its grey level grows with it (within JPEG's error).
    assert [round(float(got[k].mean()) / 20) for k in (2, 5, 9)] == [2, 5, 9]
    with pytest.raises(DatasetError, match=r"frames \[12, 40\] could not be decoded \(only 12"):
        read_frames(path, [3, 12, 40])
