"""The feature-density gate: fit, distance, threshold, file, and the recognizer's use."""

from pathlib import Path

import numpy as np
import pytest

from models.inference.checkpoint import CheckpointError, load_run
from models.inference.density import (
    DENSITY_FILE,
    FeatureDensity,
    choose_threshold,
    choose_thresholds,
    fit_density,
    ledoit_wolf,
    load_density,
    save_density,
)
from models.inference.recognizer import load_recognizer
from tests.models.inference.test_recognizer import D, make_run


def _clusters(n: int, d: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 3, n)
    centres = np.random.default_rng(99).normal(0, 3, (3, d))
    scale = np.linspace(0.5, 2.0, d)  # anisotropic: the whitening has to matter
    return centres[y] + rng.normal(size=(n, d)) * scale, y


def test_ledoit_wolf_is_invertible_with_fewer_frames_than_dimensions() -> None:
    x = np.random.default_rng(0).normal(size=(20, 50))
    cov, shrink = ledoit_wolf(x - x.mean(axis=0))
    assert 0 < shrink <= 1
    assert np.linalg.eigvalsh(cov).min() > 0  # the sample covariance alone has rank 19


def test_ledoit_wolf_shrinks_little_with_many_frames() -> None:
    x = np.random.default_rng(1).normal(size=(20000, 5)) * np.array([1, 2, 3, 4, 5])
    cov, shrink = ledoit_wolf(x - x.mean(axis=0))
    assert shrink < 0.05
    assert np.allclose(np.diag(cov), [1, 4, 9, 16, 25], rtol=0.1)


def test_distance_is_about_one_per_dimension_for_new_frames_of_the_training_distribution() -> None:
    x, y = _clusters(4000, 8, 0)
    dens = fit_density(x, y, 3)
    new, _ = _clusters(2000, 8, 1)
    d_new = dens.distance(new)
    assert 0.8 < float(np.median(d_new)) < 1.2  # χ²_D / D has median ≈ 1 − 2/(9D)
    shifted = new + 6.0 * np.linspace(0.5, 2.0, 8)  # six standard deviations away
    assert float(np.min(dens.distance(shifted))) > float(np.quantile(d_new, 0.99))


def test_choose_threshold_keeps_the_share_asked_for() -> None:
    d = np.random.default_rng(0).exponential(size=1001)
    for keep in (0.5, 0.95, 1.0):
        thr = choose_threshold(d, keep)
        assert np.mean(d <= thr) >= keep
        assert np.mean(d < thr) < keep or keep == 1.0
    with pytest.raises(ValueError, match="keep"):
        choose_threshold(d, 0.0)
    with pytest.raises(ValueError, match="finite"):
        choose_threshold(np.array([np.nan]), 0.9)


def test_choose_thresholds_keeps_the_share_through_both_tests() -> None:
    rng = np.random.default_rng(0)
    d, n = rng.exponential(size=2000), rng.normal(25, 2, size=2000)
    thr, floor = choose_thresholds(d, n, 0.95, norm_share=0.5)
    assert np.mean(n < floor) <= 0.025 + 1e-9
    both = (d <= thr) & (n >= floor)
    assert np.mean(both) >= 0.95 and np.mean((d < thr) & (n >= floor)) < 0.95
    with pytest.raises(ValueError, match="same frames"):
        choose_thresholds(d, n[:10], 0.95)


def test_a_frame_must_pass_both_the_distance_and_the_norm_floor() -> None:
    x, y = _clusters(3000, 8, 0)
    x = x + 10.0  # positive features, far from the origin, like pooled activations
    dens = fit_density(x, y, 3)
    held, _ = _clusters(500, 8, 1)
    held = held + 10.0
    d, n = dens.distance(held), np.linalg.norm(held, axis=1)
    dens.threshold, dens.min_norm = choose_thresholds(d, n, 0.95)
    assert dens.gate(held)[1].mean() >= 0.95
    near = np.array([dens.threshold / 2])
    assert dens.passes(near, np.array([dens.min_norm + 1.0])).all()
    assert not dens.passes(near, np.array([dens.min_norm - 1.0])).any()  # too faint
    assert not dens.passes(np.array([dens.threshold * 2]), np.array([1e6])).any()  # too far
    assert not dens.gate(0.6 * held)[1].any()  # the same views with the activations faded


def test_fit_refuses_bad_input() -> None:
    x, y = _clusters(50, 4, 0)
    with pytest.raises(ValueError, match="at least 2 frames"):
        fit_density(x, np.zeros(50, dtype=int), 3)
    with pytest.raises(ValueError, match="labels"):
        fit_density(x, y + 5, 3)
    with pytest.raises(ValueError, match="NaN"):
        fit_density(np.full((50, 4), np.nan), y, 3)


def test_file_round_trip_and_a_bad_file(tmp_path: Path) -> None:
    x, y = _clusters(500, 6, 0)
    dens = fit_density(x, y, 3)
    dens.threshold, dens.min_norm = 1.7, 3.0
    save_density(tmp_path, dens)
    back = load_density(tmp_path / DENSITY_FILE)
    assert back.threshold == 1.7 and back.min_norm == 3.0 and back.info == dens.info
    assert np.array_equal(back.distance(x[:20]), dens.distance(x[:20]))
    (tmp_path / "bad.npz").write_bytes(b"not a file")
    with pytest.raises(ValueError, match="not a density file"):
        load_density(tmp_path / "bad.npz")
    no_gate = FeatureDensity(dens.whiten, dens.centres)
    assert no_gate.passes(np.array([1e9])).all()


def test_the_recognizer_gates_frames_far_from_the_training_features(tmp_path: Path) -> None:
    run = make_run(tmp_path, "bmlp")
    x, y = _clusters(3000, D, 0)
    dens = fit_density(x, y, 3)
    held, _ = _clusters(500, D, 1)
    dens.threshold = choose_threshold(dens.distance(held), 0.95)
    save_density(run, dens)
    rec = load_recognizer(run, load_backbone=False, T=10)
    near, far = held[0], held[0] + 8.0 * np.linspace(0.5, 2.0, D)
    rec.reset()
    e_near, e_far = rec.step_features(near), rec.step_features(far)
    assert np.isfinite(e_near.feature_distance) and np.isfinite(e_far.feature_distance)
    assert "density" in e_far.latency_ms
    assert e_far.feature_distance > dens.threshold
    assert e_far.in_distribution is False
    batch = np.stack([near, far]).astype(np.float32)
    ev = rec.evaluate_trials(batch, [np.arange(2)])
    assert ev.in_distribution is not None and ev.feature_distance is not None
    assert ev.in_distribution.tolist() == [e_near.in_distribution, False]
    assert ev.feature_distance == pytest.approx([e_near.feature_distance, e_far.feature_distance])


def test_without_a_density_every_frame_passes(tmp_path: Path) -> None:
    rec = load_recognizer(make_run(tmp_path, "bmlp"), load_backbone=False, T=5)
    est = rec.step_features(np.full(D, 100.0, dtype=np.float32))
    assert est.in_distribution is True and np.isnan(est.feature_distance)


def test_a_density_of_other_features_is_refused(tmp_path: Path) -> None:
    run = make_run(tmp_path, "bmlp")
    x, y = _clusters(300, D + 1, 0)
    save_density(run, fit_density(x, y, 3))
    with pytest.raises(CheckpointError, match="density"):
        load_run(run)
