import numpy as np
import pytest
import torch
from torchmetrics.functional.classification import (
    binary_calibration_error,
    multiclass_calibration_error,
)

from models.metrics.classification import (
    DEFAULT_N_BINS,
    ReliabilityBins,
    accuracy,
    accuracy_by_progress,
    bin_indices,
    calibration_errors,
    confidence_histogram,
    ecdf,
    expected_calibration_error,
    max_calibration_error,
    reliability_bins,
    top_label,
    trial_progress,
)


def _random_probs(rng: np.random.Generator, n: int, c: int) -> tuple[np.ndarray, np.ndarray]:
    logits = rng.normal(scale=2.0, size=(n, c))
    probs = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    target = rng.integers(0, c, size=n)
    return probs, target


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("n_bins", [5, 10, 15])
def test_ece_mce_agree_with_torchmetrics_binary(seed: int, n_bins: int) -> None:
    rng = np.random.default_rng(seed)
    conf = rng.uniform(size=2000)
    correct = rng.uniform(size=2000) < conf**2  # overconfident on purpose
    ece, mce = calibration_errors(conf, correct, n_bins)
    tm_ece = binary_calibration_error(
        torch.from_numpy(conf),
        torch.from_numpy(correct.astype(np.int64)),
        n_bins=n_bins,
        norm="l1",
    ).item()
    tm_mce = binary_calibration_error(
        torch.from_numpy(conf),
        torch.from_numpy(correct.astype(np.int64)),
        n_bins=n_bins,
        norm="max",
    ).item()
    assert ece == pytest.approx(tm_ece, abs=1e-6)
    assert mce == pytest.approx(tm_mce, abs=1e-6)
    assert ece > 0.05  # the data really is miscalibrated, so agreement is not trivial


def test_ece_agrees_with_torchmetrics_multiclass_top_label() -> None:
    rng = np.random.default_rng(7)
    probs, target = _random_probs(rng, 3000, 4)
    pred, conf = top_label(probs)
    ece = expected_calibration_error(conf, pred == target, DEFAULT_N_BINS)
    tm = multiclass_calibration_error(
        torch.from_numpy(probs), torch.from_numpy(target), num_classes=4, n_bins=10, norm="l1"
    ).item()
    assert ece == pytest.approx(tm, abs=1e-6)


def test_bin_edge_convention_differs_from_torchmetrics_only_on_edges() -> None:
    # 0.5 sits on an edge: the paper's bins put it in (0.4, 0.5], torchmetrics in [0.5, 0.6).
    conf = np.array([0.5, 0.55])
    correct = np.array([1, 0])
    assert expected_calibration_error(conf, correct, 10) == pytest.approx(0.525)
    left = expected_calibration_error(conf, correct, 10, closed="left")
    assert left == pytest.approx(0.025)
    tm = binary_calibration_error(
        torch.from_numpy(conf), torch.from_numpy(correct), n_bins=10, norm="l1"
    ).item()
    assert left == pytest.approx(tm, abs=1e-12)


def test_bin_indices_paper_convention() -> None:
    conf = np.array([0.0, 0.05, 0.1, 0.1000001, 0.3, 0.7, 1.0])
    assert bin_indices(conf, 10).tolist() == [0, 0, 0, 1, 2, 6, 9]
    assert bin_indices(conf, 10, closed="left").tolist() == [0, 0, 1, 1, 3, 7, 9]


def test_perfectly_calibrated_gives_zero() -> None:
    # In each bin the fraction correct equals the (single) confidence value.
    conf = np.repeat([0.25, 0.75], 4)
    correct = np.array([1, 0, 0, 0, 1, 1, 1, 0])
    ece, mce = calibration_errors(conf, correct, 10)
    assert ece == pytest.approx(0.0)
    assert mce == pytest.approx(0.0)


def test_known_answer_overconfident() -> None:
    # All frames say 0.9, only half right: gap 0.4 in the one filled bin.
    conf = np.full(10, 0.9)
    correct = np.array([1, 0] * 5)
    assert expected_calibration_error(conf, correct) == pytest.approx(0.4)
    assert max_calibration_error(conf, correct) == pytest.approx(0.4)


def test_ece_weights_bins_by_count_and_mce_takes_max() -> None:
    conf = np.array([0.15] * 3 + [0.95])
    correct = np.array([0, 0, 0, 0])
    # bin (0.1,0.2]: gap 0.15 weight 3; bin (0.9,1]: gap 0.95 weight 1
    assert expected_calibration_error(conf, correct) == pytest.approx((3 * 0.15 + 0.95) / 4)
    assert max_calibration_error(conf, correct) == pytest.approx(0.95)


def test_reliability_bins_contents_and_roundtrip() -> None:
    conf = np.array([0.05, 0.15, 0.18, 0.95])
    correct = np.array([0, 1, 0, 1])
    rb = reliability_bins(conf, correct, 10)
    assert rb.counts.tolist() == [1, 2, 0, 0, 0, 0, 0, 0, 0, 1]
    assert rb.accuracy[1] == pytest.approx(0.5)
    assert rb.confidence[1] == pytest.approx(0.165)
    assert np.isnan(rb.accuracy[2])
    back = ReliabilityBins.from_dict(rb.to_dict())
    assert back.ece == pytest.approx(rb.ece)
    assert back.to_dict()["accuracy"][2] is None


def test_accuracy_masked_and_empty() -> None:
    pred = np.array([0, 1, 2, 3])
    target = np.array([0, 1, 0, 0])
    assert accuracy(pred, target) == pytest.approx(0.5)
    assert accuracy(pred, target, mask=np.array([1, 1, 0, 0], dtype=bool)) == 1.0
    assert accuracy(pred, target, mask=np.array([0, 0, 1, 1], dtype=bool)) == 0.0
    assert np.isnan(accuracy(pred, target, mask=np.zeros(4, dtype=bool)))


def test_bad_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        expected_calibration_error(np.array([1.2]), np.array([1]))
    with pytest.raises(ValueError, match="same length"):
        expected_calibration_error(np.array([0.2, 0.3]), np.array([1]))
    with pytest.raises(ValueError, match="NaN"):
        reliability_bins(np.array([np.nan]), np.array([1]))
    with pytest.raises(ValueError, match="n_bins"):
        bin_indices(np.array([0.5]), 0)


def test_empty_input_gives_nan() -> None:
    assert np.isnan(expected_calibration_error(np.array([]), np.array([])))
    assert np.isnan(max_calibration_error(np.array([]), np.array([])))


def test_confidence_histogram_and_ecdf() -> None:
    edges, frac = confidence_histogram(np.array([0.05, 0.55, 0.56, 1.0]), 10)
    assert len(edges) == 11
    assert frac.sum() == pytest.approx(1.0)
    assert frac[5] == pytest.approx(0.5)
    x, y = ecdf(np.array([3.0, 1.0, 2.0, np.nan]))
    assert x.tolist() == [1.0, 2.0, 3.0]
    assert y.tolist() == pytest.approx([1 / 3, 2 / 3, 1.0])


def test_trial_progress_runs_0_to_1_within_each_trial():
    prog = trial_progress([7, 7, 7, 3, 3, 3, 3, 5])
    np.testing.assert_allclose(prog, [0, 0.5, 1, 0, 1 / 3, 2 / 3, 1, 0])


def test_accuracy_by_progress_known_answer():
    # one trial of 10 frames: wrong in the first 4, right after; frame 9 left out
    pred = np.array([1, 1, 1, 1, 0, 0, 0, 0, 0, 1])
    target = np.zeros(10, dtype=int)
    prog = trial_progress(np.zeros(10, dtype=int))
    mask = np.arange(10) < 9
    acc, n = accuracy_by_progress(pred, target, prog, mask, n_bins=5)
    # progress k/9: bins [0,.2) {0,1}, [.2,.4) {2,3}, [.4,.6) {4,5}, [.6,.8) {6,7}, [.8,1] {8}
    np.testing.assert_array_equal(n, [2, 2, 2, 2, 1])
    np.testing.assert_allclose(acc, [0, 0, 1, 1, 1])
    acc_all, n_all = accuracy_by_progress(pred, target, prog, None, n_bins=5)
    assert n_all[-1] == 2 and acc_all[-1] == 0.5
    empty, n0 = accuracy_by_progress(pred, target, prog, np.zeros(10, bool), n_bins=5)
    assert n0.sum() == 0 and np.isnan(empty).all()
    with pytest.raises(ValueError, match="progress"):
        accuracy_by_progress(pred, target, prog * 2, None)
