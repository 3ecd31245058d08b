import numpy as np
import pytest

from lipcap.errors import InputArrayError
from lipcap.host.regions import keep_lip_regions


def _mask():
    m = np.zeros((60, 80), bool)
    m[10:20, 10:60] = True  # upper lip, 500 px
    m[30:38, 12:58] = True  # lower lip, 368 px
    m[50, 70] = m[51, 71] = True  # a diagonal speck of 2 px (8-connected)
    m[55:57, 2:4] = True  # a 4 px speck
    return m


def test_keeps_every_region_that_passes_both_lips_of_an_open_mouth():
    r = keep_lip_regions(_mask(), min_area=100)
    assert r.found
    assert r.areas == (500, 368)
    assert r.n_candidates == 4
    assert r.bbox == (10, 10, 59, 37)
    assert r.mask.sum() == 868 and not r.mask[50, 70]


def test_eight_connectivity_joins_diagonal_pixels():
    r = keep_lip_regions(_mask(), min_area=2, max_area=2)
    assert r.areas == (2,)  # the diagonal pair is one region
    assert r.bbox == (70, 50, 71, 51)


def test_max_area_and_none_passing():
    r = keep_lip_regions(_mask(), min_area=1, max_area=400)
    assert r.areas == (368, 4, 2)
    none = keep_lip_regions(_mask(), min_area=10_000)
    assert not none.found and none.bbox is None and not none.mask.any()
    empty = keep_lip_regions(np.zeros((5, 5), bool), min_area=1)
    assert not empty.found and empty.n_candidates == 0


def test_region_inside_a_hole_is_counted():
    m = np.zeros((40, 40), bool)
    m[5:35, 5:35] = True
    m[10:30, 10:30] = False  # ring
    m[15:25, 15:25] = True  # island inside the hole, 100 px
    r = keep_lip_regions(m, min_area=50)
    assert r.areas == (500, 100)


def test_many_specks():
    rng = np.random.default_rng(0)
    m = rng.random((120, 160)) < 0.02
    m[40:80, 30:130] = True
    r = keep_lip_regions(m, min_area=500)
    assert len(r.areas) == 1 and r.areas[0] >= 4000
    # Same answer as counting every region.
    from scipy import ndimage

    labels, n = ndimage.label(m, structure=np.ones((3, 3)))
    areas = np.bincount(labels.ravel())[1:]
    assert sorted(areas[areas >= 500].tolist(), reverse=True) == list(r.areas)


@pytest.mark.parametrize("bad,kw", [
    (np.zeros((5, 5, 3), bool), {}), (np.zeros((5, 5), np.float32), {}),
    (np.zeros((0, 5), bool), {}), (np.zeros((5, 5), bool), {"min_area": 0}),
    (np.zeros((5, 5), bool), {"min_area": 10, "max_area": 5}),
])
def test_bad_input(bad, kw):
    with pytest.raises(InputArrayError):
        keep_lip_regions(bad, **{"min_area": 1, **kw})
