import numpy as np
import pytest

from lipcap.errors import ConfigError
from lipcap.host.hsi import bgr_to_hsi
from lipcap.host.threshold import HSIThresholds, ThresholdLUT, lip_mask, threshold_hsi
from lipcap.typedconfig import from_dict, to_dict


def _near_boundary(hsi, thr, eps=1e-6):
    h, s, i = hsi[..., 0], hsi[..., 1], hsi[..., 2]
    near = np.zeros(h.shape, bool)
    for v, edges in ((h, (thr.hue_min, thr.hue_max, 0.0, 360.0)), (s, (thr.sat_min, thr.sat_max)),
                     (i, (thr.int_min, thr.int_max))):
        for e in edges:
            near |= np.abs(v - e) < eps
    return near


def _random_thresholds(rng):
    h0, h1 = rng.uniform(0, 360, 2)
    s0, s1 = np.sort(rng.uniform(0, 1, 2))
    i0, i1 = np.sort(rng.uniform(0, 255, 2))
    if rng.random() < 0.2:
        s0 = 0.0
    if rng.random() < 0.2:
        i0 = 0.0
    return HSIThresholds(float(h0), float(h1), float(s0), float(s1), float(i0), float(i1))


def test_fast_mask_equals_reference_except_exact_ties():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    img[:4] = rng.integers(0, 3, (4, 160, 1), dtype=np.uint8)  # greys and near-black
    hsi = bgr_to_hsi(img)
    checked = 0
    for _ in range(60):
        thr = _random_thresholds(rng)
        ref = threshold_hsi(hsi, thr)
        fast = lip_mask(img, thr)
        differ = ref != fast
        assert not (differ & ~_near_boundary(hsi, thr)).any(), thr
        checked += ref.sum()
    assert checked > 10000  # the ranges did select pixels


def test_lookup_table_equals_fast_mask():
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (100, 100, 3), dtype=np.uint8)
    thr = HSIThresholds(340.0, 15.0, 0.1, 0.6, 40.0, 200.0)
    lut = ThresholdLUT(thr)
    np.testing.assert_array_equal(lut(img), lip_mask(img, thr))
    # Every colour whose table entry is set is a lip colour by the reference.
    entries = np.flatnonzero(lut._table)[:: 997]
    bgr = np.stack([entries & 255, (entries >> 8) & 255, entries >> 16], -1).astype(np.uint8)
    hsi = bgr_to_hsi(bgr.reshape(1, -1, 3))
    ok = threshold_hsi(hsi, thr) | _near_boundary(hsi, thr)
    assert ok.all()


def test_hue_range_wraps_through_360():
    thr = HSIThresholds(hue_min=350.0, hue_max=10.0)
    assert thr.hue_contains(355.0) and thr.hue_contains(5.0) and not thr.hue_contains(180.0)
    # Red (H = 0) passes, green (H = 120) does not.
    img = np.array([[[0, 0, 200], [0, 200, 0]]], np.uint8)
    np.testing.assert_array_equal(lip_mask(img, thr), [[True, False]])


def test_wide_hue_range_over_180_degrees():
    thr = HSIThresholds(hue_min=60.0, hue_max=300.0)  # 240 degrees: everything but reds
    img = np.array([[[0, 0, 200], [0, 200, 0], [200, 0, 0]]], np.uint8)
    np.testing.assert_array_equal(lip_mask(img, thr), [[False, True, True]])


def test_grey_and_black_follow_their_definitions():
    img = np.array([[[0, 0, 0], [80, 80, 80]]], np.uint8)
    # H of grey is 0: a range excluding 0 rejects greys even when S = 0 is allowed.
    assert not lip_mask(img, HSIThresholds(100.0, 200.0, 0.0, 1.0, 0.0, 255.0)).any()
    np.testing.assert_array_equal(lip_mask(img, HSIThresholds(350.0, 10.0, 0.0, 1.0, 0.0, 255.0)),
                                  [[True, True]])
    # S of black is 0: any positive minimum saturation rejects it.
    assert not lip_mask(img, HSIThresholds(0.0, 360.0, 0.01, 1.0, 0.0, 255.0)).any()


@pytest.mark.parametrize("kwargs", [
    {"hue_min": -1.0}, {"hue_max": 361.0}, {"sat_min": 0.8, "sat_max": 0.2},
    {"int_min": 300.0}, {"sat_max": 1.5},
])
def test_invalid_thresholds_are_refused(kwargs):
    with pytest.raises(ValueError):
        HSIThresholds(**kwargs)


def test_config_rejects_unknown_keys_and_round_trips():
    thr = HSIThresholds(330.0, 20.0, 0.1, 0.7, 30.0, 200.0)
    assert from_dict(HSIThresholds, to_dict(thr)) == thr
    with pytest.raises(ConfigError, match="hue_mn"):
        from_dict(HSIThresholds, {"hue_mn": 3})
    with pytest.raises(ConfigError, match="number"):
        from_dict(HSIThresholds, {"hue_min": "red"})
