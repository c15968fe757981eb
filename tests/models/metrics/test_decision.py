import numpy as np
import pytest

from models.metrics.decision import (
    BinnedCurve,
    bin_by_npc,
    default_thetas,
    simulate_trial,
    sweep_thresholds,
)

# Trial "a": rotates 0 -> 90 -> 0 depending on θ; trial "b": one confident correct frame pair.
TRIALS = np.array(["a", "a", "a", "a", "b", "b"])
ORIENT = np.array([0.0, 90.0, 90.0, 0.0, 45.0, 45.0])
CONF = np.array([0.3, 0.6, 0.9, 0.5, 0.8, 0.8])
TARGET = np.array([0.0, 0.0, 0.0, 0.0, 45.0, 45.0])


def test_hand_made_trials_known_sr_and_npc() -> None:
    sw = sweep_thresholds(TRIALS, ORIENT, CONF, TARGET, thetas=[0.0, 0.4, 0.55, 0.85, 0.95])
    assert sw.npc_per_trial[:, 0].tolist() == [3, 2, 1, 1, 0]
    assert sw.npc_per_trial[:, 1].tolist() == [1, 1, 1, 0, 0]
    assert sw.success[:, 0].tolist() == [True, True, False, False, False]
    assert sw.success[:, 1].tolist() == [True, True, True, False, False]
    assert sw.sr.tolist() == [1.0, 1.0, 0.5, 0.0, 0.0]
    assert sw.npc.tolist() == [2.0, 1.5, 1.0, 0.5, 0.0]
    assert sw.best_sr(npc_below=1.6) == (1.0, 1.5, 0.4)
    assert sw.best_sr() == (1.0, 1.5, 0.4)  # ties broken by the smaller NPC
    assert np.isnan(sw.best_sr(npc_below=0.0)[0])


def test_no_action_is_a_failure_even_if_the_default_looked_right() -> None:
    # Confidence never reaches θ: the wrist stays in its default state -> failure, NPC 0.
    sw = sweep_thresholds(["t", "t"], [0.0, 0.0], [0.1, 0.2], [0.0, 0.0], thetas=[0.5])
    assert sw.sr.tolist() == [0.0]
    assert sw.npc.tolist() == [0.0]


def test_shared_orientation_is_no_change() -> None:
    # Two classes with the same grasp orientation: switching between them costs nothing.
    sw = sweep_thresholds(["t"] * 3, [90.0, 90.0, 90.0], [0.9, 0.9, 0.9], [90.0] * 3, [0.5])
    assert sw.npc.tolist() == [1.0]


def test_interleaved_trials_match_contiguous_ones() -> None:
    perm = np.array([0, 4, 1, 5, 2, 3])
    a = sweep_thresholds(TRIALS, ORIENT, CONF, TARGET)
    b = sweep_thresholds(TRIALS[perm], ORIENT[perm], CONF[perm], TARGET[perm])
    assert np.array_equal(a.sr, b.sr) and np.array_equal(a.npc, b.npc)


def test_vectorised_sweep_matches_the_frame_by_frame_rule() -> None:
    rng = np.random.default_rng(0)
    n_trials, length = 12, 30
    tid = np.repeat(np.arange(n_trials), length)
    orient = rng.choice([0.0, 45.0, 90.0], size=tid.size)
    conf = rng.uniform(size=tid.size)
    target = np.repeat(rng.choice([0.0, 45.0, 90.0], size=n_trials), length)
    thetas = np.linspace(0, 1, 41)
    sw = sweep_thresholds(tid, orient, conf, target, thetas)
    for i, th in enumerate(thetas):
        for j in range(n_trials):
            rows = tid == j
            ok, changes = simulate_trial(orient[rows], conf[rows], target[rows][-1], th)
            assert sw.success[i, j] == ok
            assert sw.npc_per_trial[i, j] == changes


def test_default_thetas_step() -> None:
    th = default_thetas()
    assert th.size == 501 and th[0] == 0.0 and th[-1] == 1.0
    assert np.allclose(np.diff(th), 0.002)
    with pytest.raises(ValueError):
        default_thetas(0.3)


def test_bin_by_npc_known_answer_and_gaps() -> None:
    curve = bin_by_npc(np.array([0.1, 0.4, 1.2, 30.0, 31.0]), np.array([0.0, 0.5, 0.9, 1.0, 1.0]))
    assert len(curve.edges) == 61 and curve.counts.sum() == 4  # 31 > 30 is left out
    assert curve.npc[0] == pytest.approx(0.25) and curve.sr[0] == pytest.approx(0.25)
    assert np.isnan(curve.sr[1])  # gap
    assert curve.sr[2] == pytest.approx(0.9)
    assert curve.counts[-1] == 1  # 30.0 falls into the closed last bin
    back = BinnedCurve.from_dict(curve.to_dict())
    assert np.array_equal(np.isnan(back.sr), np.isnan(curve.sr))


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="same length"):
        sweep_thresholds([1, 1], [0.0], [0.5, 0.5], [0.0, 0.0])
    with pytest.raises(ValueError, match="no frames"):
        sweep_thresholds([], [], [], [])
