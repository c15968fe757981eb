from __future__ import annotations

import numpy as np
import pytest

from models.metrics.gesture import (
    GESTURE_MIN_DURATION,
    GESTURE_SPEED,
    GestureRule,
    gesture_onset,
    gesture_recognised,
    recognised_by_trial,
)


def _min_jerk_speed(
    distance: float, duration: float, fps: float, rest: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Speed of a minimum-jerk reach sampled at ``fps``, then ``rest`` seconds at rest."""
    t = np.arange(round((duration + rest) * fps) + 1) / fps
    tau = np.clip(t / duration, 0.0, 1.0)
    return distance / duration * 30.0 * tau**2 * (1.0 - tau) ** 2, t


@pytest.mark.parametrize(("fps", "frames_held"), [(30.0, 3), (15.0, 2), (8.0, 1)])
def test_onset_on_a_min_jerk_reach(fps: float, frames_held: int) -> None:
    """Recognised once the speed has stayed above the threshold for 0.1 s: at 30 fps the
    crossing frame and three more, at 15 fps two more, at 8 fps one more."""
    speed, t = _min_jerk_speed(0.3, 1.0, fps)
    crossing = int(np.argmax(speed >= GESTURE_SPEED))
    assert 0 < crossing < 0.1 * fps + 1  # the profile crosses early, from rest
    assert gesture_onset(speed, t) == crossing + frames_held
    got = gesture_recognised(speed, t)
    assert not got[: crossing + frames_held].any() and got[crossing + frames_held :].all()


def test_recognition_holds_when_the_arm_halts() -> None:
    speed, t = _min_jerk_speed(0.3, 1.0, 30.0, rest=1.0)
    assert speed[-20:].max() == 0.0  # the hold at the end is at rest
    assert gesture_recognised(speed, t)[-20:].all()


def test_float32_times_keep_a_whole_number_of_frame_periods() -> None:
    t = (np.arange(40) / 30.0).astype(np.float32) + np.float32(1.7)
    speed = np.zeros(40)
    speed[22:26] = 1.0  # four frames, 0.1 s from first to last
    assert gesture_onset(speed, t) == 25
    speed[25] = 0.0  # three frames, 0.067 s
    assert gesture_onset(speed, t) is None


def test_causal_appending_future_frames_never_changes_earlier_decisions() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        n = int(rng.integers(5, 60))
        t = np.cumsum(rng.uniform(0.02, 0.08, n))
        speed = rng.uniform(0.0, 2.5 * GESTURE_SPEED, n) * (rng.random(n) < 0.7)
        full = gesture_recognised(speed, t)
        for k in range(n):
            assert np.array_equal(gesture_recognised(speed[: k + 1], t[: k + 1]), full[: k + 1])
        future, later = rng.uniform(0.0, 1.0, 10), t[-1] + np.arange(1, 11) / 30.0
        longer = gesture_recognised(np.append(speed, future), np.append(t, later))
        assert np.array_equal(longer[:n], full)


def test_never_fires_at_rest() -> None:
    t = np.arange(900) / 30.0  # 30 s
    assert gesture_onset(np.zeros(900), t) is None
    # Gaussian noise of 5 mm/s per velocity axis (v_on / 4), as the rule's derivation allows
    rng = np.random.default_rng(0)
    for _ in range(20):
        noisy = np.linalg.norm(rng.normal(0.0, GESTURE_SPEED / 4, (900, 3)), axis=1)
        assert gesture_onset(noisy, t) is None
    # ... while noise as large as the threshold itself does fire: the check can fail
    loud = np.linalg.norm(rng.normal(0.0, GESTURE_SPEED, (900, 3)), axis=1)
    assert gesture_onset(loud, t) is not None


def test_short_bursts_and_nan_do_not_fire() -> None:
    t = np.arange(30) / 30.0
    speed = np.zeros(30)
    speed[5:8] = 1.0  # 3 frames: 0.067 s above
    speed[10:14] = [1.0, 1.0, np.nan, 1.0]
    assert gesture_onset(speed, t) is None


def test_rule_numbers_and_validation() -> None:
    assert GestureRule().to_dict() == {
        "speed_m_s": GESTURE_SPEED,
        "min_duration_s": GESTURE_MIN_DURATION,
    }
    t = np.arange(10) / 30.0
    speed = np.full(10, 0.5 * GESTURE_SPEED)
    assert gesture_onset(speed, t) is None
    assert gesture_onset(speed, t, GestureRule(speed=0.4 * GESTURE_SPEED)) == 3
    assert gesture_onset(speed, t, GestureRule(speed=0.01, min_duration=0.0)) == 0
    with pytest.raises(ValueError, match="speed threshold"):
        GestureRule(speed=0.0)
    with pytest.raises(ValueError, match="must not decrease"):
        gesture_recognised([1.0, 1.0], [0.1, 0.0])
    with pytest.raises(ValueError, match="one length"):
        gesture_recognised([1.0, 1.0], [0.0])
    assert gesture_recognised([], []).shape == (0,)


def test_each_trial_on_its_own() -> None:
    speed_a, t_a = _min_jerk_speed(0.3, 1.0, 30.0)
    speed_b, t_b = _min_jerk_speed(0.5, 1.4, 30.0)
    n_a, n_b = len(t_a), len(t_b)
    # interleaved frames of two trials, each still in time order
    trial = np.array([0] * n_a + [1] * n_b)
    order = np.argsort(np.concatenate([t_a, t_b]), kind="stable")
    got = recognised_by_trial(
        trial[order], np.concatenate([speed_a, speed_b])[order], np.concatenate([t_a, t_b])[order]
    )
    back = np.empty_like(got)
    back[order] = got
    assert np.array_equal(back[:n_a], gesture_recognised(speed_a, t_a))
    assert np.array_equal(back[n_a:], gesture_recognised(speed_b, t_b))
    with pytest.raises(ValueError, match="one length"):
        recognised_by_trial([0, 0], [1.0], [0.0, 0.1])


def test_the_threshold_sits_below_five_percent_of_every_model_reach_peak() -> None:
    """The derivation of GESTURE_SPEED (docs/evaluation.md) on reaches of the trajectory
    model: each peaks above 20 × the threshold and is recognised within its first fifth."""
    from sim.trajectories import Layout, human_trial

    lay, rng = Layout.from_scene(), np.random.default_rng(1)
    for i in range(24):
        tr = human_trial(i % 4, rng, seat=i % 3, layout=lay)
        assert tr.speed.max() * 0.05 >= GESTURE_SPEED
        onset, duration = gesture_onset(tr.speed, tr.t), tr.meta["duration"]
        assert isinstance(duration, float)
        assert onset is not None and tr.t[onset] <= 0.2 * duration
