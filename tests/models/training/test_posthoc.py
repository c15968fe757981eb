import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.metrics.classification import expected_calibration_error, top_label
from models.training.posthoc import (
    IsotonicCalibration,
    TemperatureScaling,
    logits_from_probs,
    pool_adjacent_violators,
    softmax,
)


def _overconfident(seed: int, n: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Labels drawn from softmax(z); the model reports scale*z (over-confident)."""
    rng = np.random.default_rng(seed)
    z = rng.normal(scale=1.5, size=(n, 4))
    p = softmax(z)
    labels = np.array([rng.choice(4, p=row) for row in p])
    return scale * z, labels


def _ece(probs: np.ndarray, labels: np.ndarray) -> float:
    pred, conf = top_label(probs)
    return expected_calibration_error(conf, pred == labels)


def test_temperature_recovers_the_scale_and_lowers_ece() -> None:
    val_logits, val_y = _overconfident(0, 4000, 3.0)
    test_logits, test_y = _overconfident(1, 4000, 3.0)
    ts = TemperatureScaling().fit(val_logits, val_y)
    assert ts.temperature == pytest.approx(3.0, rel=0.15)
    assert ts.val_nll_after is not None and ts.val_nll_before is not None
    assert ts.val_nll_after < ts.val_nll_before
    before = _ece(softmax(test_logits), test_y)
    after = _ece(ts.transform(test_logits), test_y)
    assert after < before / 3
    # argmax is unchanged
    assert np.array_equal(ts.transform(test_logits).argmax(1), test_logits.argmax(1))
    assert np.allclose(ts.confidence(test_logits), ts.transform(test_logits).max(1))


def test_temperature_is_a_minimum_of_the_nll() -> None:
    logits, y = _overconfident(2, 1500, 0.5)  # under-confident: T < 1
    ts = TemperatureScaling().fit(logits, y)
    assert ts.temperature is not None and ts.temperature < 1.0

    def nll(t: float) -> float:
        p = softmax(logits, t)
        return float(-np.mean(np.log(p[np.arange(len(y)), y])))

    best = nll(ts.temperature)
    assert best <= nll(ts.temperature * 1.05)
    assert best <= nll(ts.temperature / 1.05)


def test_temperature_on_mc_probabilities_via_log() -> None:
    logits, y = _overconfident(3, 2000, 2.5)
    probs = softmax(logits)
    ts = TemperatureScaling().fit(logits_from_probs(probs), y)
    assert ts.temperature == pytest.approx(2.5, rel=0.2)


def test_temperature_errors() -> None:
    with pytest.raises(RuntimeError, match="before fit"):
        TemperatureScaling().transform(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="labels"):
        TemperatureScaling().fit(np.zeros((2, 2)), np.array([0, 5]))
    with pytest.raises(ValueError, match="empty"):
        TemperatureScaling().fit(np.zeros((0, 2)), np.zeros(0, dtype=int))


def test_pav_known_answer() -> None:
    assert pool_adjacent_violators([1.0, 3.0, 2.0, 4.0]).tolist() == [1.0, 2.5, 2.5, 4.0]
    assert pool_adjacent_violators([3.0, 2.0, 1.0]).tolist() == [2.0, 2.0, 2.0]
    out = pool_adjacent_violators([1.0, 0.0], weights=[3.0, 1.0])
    assert out.tolist() == pytest.approx([0.75, 0.75])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-10, 10, allow_subnormal=False), min_size=1, max_size=40))
def test_pav_is_monotone_and_keeps_the_mean(values: list[float]) -> None:
    fit = pool_adjacent_violators(values)
    assert np.all(np.diff(fit) >= -1e-9)
    assert fit.mean() == pytest.approx(np.mean(values), abs=1e-7)


def test_isotonic_lowers_ece_and_is_monotone() -> None:
    rng = np.random.default_rng(5)

    def make(n: int) -> tuple[np.ndarray, np.ndarray]:
        conf = rng.uniform(0.25, 1.0, size=n)
        correct = rng.uniform(size=n) < conf**3  # strongly over-confident
        return conf, correct

    val_c, val_ok = make(5000)
    test_c, test_ok = make(5000)
    iso = IsotonicCalibration().fit(val_c, val_ok)
    before = expected_calibration_error(test_c, test_ok)
    after = expected_calibration_error(iso.transform(test_c), test_ok)
    assert after < before / 3
    grid = np.linspace(0, 1, 501)
    mapped = iso.transform(grid)
    assert np.all(np.diff(mapped) >= 0)
    assert mapped.min() >= 0 and mapped.max() <= 1


def test_isotonic_handles_ties_and_constant_input() -> None:
    iso = IsotonicCalibration().fit(np.array([0.5, 0.5, 0.5, 0.5]), np.array([1, 0, 1, 1]))
    assert iso.transform(np.array([0.1, 0.9])).tolist() == [0.75, 0.75]
    with pytest.raises(RuntimeError, match="before fit"):
        IsotonicCalibration().transform(np.array([0.5]))
