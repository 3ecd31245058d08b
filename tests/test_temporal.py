import numpy as np
import pytest

from lipcap.host.temporal import CoefficientTracker, OneEuro, TrackerConfig


def test_one_euro_smooths_noise_and_follows_a_step():
    rng = np.random.default_rng(0)
    f = OneEuro(min_cutoff_hz=1.0, beta=0.5, d_cutoff_hz=1.0)
    t = np.arange(300) / 60.0
    clean = np.where(t < 2.5, 0.0, 1.0)
    noisy = clean + rng.normal(0, 0.05, t.size)
    out = np.array([f(np.array([v]), ti)[0] for v, ti in zip(noisy, t)])
    assert out[60:140].std() < 0.5 * noisy[60:140].std()  # quieter at rest
    assert abs(out[-1] - 1.0) < 0.05  # reaches the new level
    settle = np.argmax(out[150:] > 0.9)
    assert 0 < settle < 30  # within half a second at 60 Hz


def test_tracker_holds_outliers_and_lost_lips():
    tr = CoefficientTracker(2, TrackerConfig(max_jump_sd=3.0, accept_after=3, hold_s=0.5))
    t = 0.0
    for _ in range(10):
        p = tr.update(np.array([0.5, -0.2]), t)
        t += 1 / 30
    assert p.state == "tracking"
    # One wild frame whose contour the model explains only so-so (2.5 px ≥ jump_residual_px).
    spike = tr.update(np.array([6.0, -0.2]), t, residual_px=2.5)
    assert spike.state == "held" and spike.outlier and spike.alpha[0] < 1.0
    t += 1 / 30
    back = tr.update(np.array([0.5, -0.2]), t)
    assert back.state == "tracking"
    # A weakly explained jump that persists is a real movement: accepted after accept_after frames.
    states = []
    for _ in range(4):
        t += 1 / 30
        states.append(tr.update(np.array([4.5, -0.2]), t, residual_px=2.5).state)
    assert states[:2] == ["held", "held"] and states[-1] == "tracking"
    # The same jump explained well by the model (a fast opening) is followed at once.
    t += 1 / 30
    fast = tr.update(np.array([0.5, -0.2]), t, residual_px=0.3)
    assert fast.state == "tracking" and not fast.outlier and fast.alpha[0] < 2.5
    # Model cannot explain the contour: held.
    t += 1 / 30
    assert tr.update(np.array([4.5, -0.2]), t, residual_px=10.0).state == "held"
    # Lips lost: held for hold_s, then lost.
    t0 = t
    assert tr.update(None, t0 + 0.2).state == "held"
    lost = tr.update(None, t0 + 0.8)
    assert lost.state == "lost" and lost.alpha is None
    assert tr.update(np.array([np.nan, 0.0]), t0 + 0.9).state == "lost"


def test_bad_config():
    with pytest.raises(ValueError):
        TrackerConfig(min_cutoff_hz=0)
    with pytest.raises(ValueError, match="finite"):
        TrackerConfig(beta=float("nan"))
    with pytest.raises(ValueError, match="jump_residual_px"):
        TrackerConfig(jump_residual_px=-1.0)


def test_tracker_options_from_the_command_line():
    from lipcap.errors import ConfigError
    from lipcap.host.temporal import parse_tracker_options

    c = parse_tracker_options("min_cutoff_hz=1.5, beta=0.5,accept_after=4", hold_s=0.8)
    assert (c.min_cutoff_hz, c.beta, c.accept_after, c.hold_s) == (1.5, 0.5, 4, 0.8)
    assert parse_tracker_options("hold_s=0.2", hold_s=0.8).hold_s == 0.2  # explicit key wins
    assert parse_tracker_options(None) == TrackerConfig()
    with pytest.raises(ConfigError, match="unknown key.*min_cutof.*allowed"):
        parse_tracker_options("min_cutof=2")
    with pytest.raises(ConfigError, match="not key=value"):
        parse_tracker_options("beta")
    with pytest.raises(ConfigError, match="not a number"):
        parse_tracker_options("beta=fast")
    with pytest.raises(ConfigError, match="positive"):
        parse_tracker_options("min_cutoff_hz=0")


def test_pose_is_clipped_to_the_plausible_range():
    tr = CoefficientTracker(2, TrackerConfig(max_abs_sd=4.0, min_cutoff_hz=1e3))  # ~no smoothing
    tr.update(np.array([0.0, 0.0]), 0.0)
    for k in range(1, 5):  # a persisting jump is accepted as real movement …
        pose = tr.update(np.array([9.0, -1.0]), k / 60)
    assert pose.state == "tracking"
    np.testing.assert_allclose(pose.alpha, [4.0, -1.0], atol=1e-6)  # … but only up to 4 SD
    assert tr.clamped >= 1


def test_speech_is_not_lagged_and_a_still_mouth_does_not_jitter():
    """lipcap bench tracker's measures: the defaults follow a fast opening (3 SD) within its own
    frame at 15, 30 and 60 fps, and still halve per-frame noise on a still mouth; the former
    defaults (jump-size holds, a 1 Hz derivative) lagged by one to three frames."""
    from lipcap.host.bench_tracker import BEFORE, step_lag, still_jitter

    for fps in (15.0, 30.0, 60.0):
        lag50, lag90 = step_lag(TrackerConfig(), fps)
        assert lag50 == 0 and lag90 <= 1, (fps, lag50, lag90)
        assert still_jitter(TrackerConfig(), fps) < 0.65
    assert step_lag(BEFORE, 15.0)[1] >= 1  # the measure does see a lag where there is one


def test_tracked_speech_explains_the_jaw_as_well_as_single_frames():
    """A rendered 15 fps speaking sequence through extraction and a lip model: tracked R² of the
    true opening within 0.01 of per-frame R² (the former defaults lost 0.045)."""
    from lipcap.host.bench_tracker import speech_r2, speech_sequence

    alphas, residuals, opening = speech_sequence(90)
    per_frame, tracked = speech_r2(TrackerConfig(), alphas, residuals, opening)
    assert per_frame > 0.99 and tracked >= per_frame - 0.01, (per_frame, tracked)
