"""Known answers of the reliability metrics on hand-made arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models.metrics.reliability import acting_rate, confident_error_rate, error_auroc


def test_auroc_counts_the_pairs_a_right_frame_wins() -> None:
    # right: 0.9, 0.6; wrong: 0.7, 0.2 → pairs won: (0.9>0.7), (0.9>0.2), (0.6>0.2) = 3 of 4
    correct = [True, False, True, False]
    assert error_auroc(correct, [0.9, 0.7, 0.6, 0.2]) == pytest.approx(0.75, rel=1e-12)
    assert error_auroc([True, False], [0.9, 0.1]) == 1.0
    assert error_auroc([True, False], [0.1, 0.9]) == 0.0


def test_auroc_counts_ties_as_half() -> None:
    # right 0.5, 0.5 vs wrong 0.5, 0.1: ties 2 × 0.5, wins 2 → 3 of 4
    assert error_auroc([True, True, False, False], [0.5, 0.5, 0.5, 0.1]) == pytest.approx(0.75)
    assert error_auroc([True, False], [0.4, 0.4]) == pytest.approx(0.5)


def test_auroc_matches_the_pairwise_definition_on_random_data() -> None:
    rng = np.random.default_rng(0)
    ok = rng.random(200) < 0.7
    conf = np.round(rng.random(200), 1)  # many ties
    r, w = conf[ok], conf[~ok]
    pairs = (r[:, None] > w[None, :]).mean() + 0.5 * (r[:, None] == w[None, :]).mean()
    assert error_auroc(ok, conf) == pytest.approx(pairs, rel=1e-12)


def test_auroc_is_undefined_without_both_kinds() -> None:
    assert math.isnan(error_auroc([True, True], [0.2, 0.9]))
    assert math.isnan(error_auroc([False], [0.2]))


def test_confident_errors_and_acting_share_all_frames() -> None:
    correct = [True, True, False, False, True]
    p = [0.9, 0.4, 0.85, 0.5, 0.5]
    # wrong with p ≥ 0.5: 0.85 and 0.5 (equal to θ counts) → 2 of 5
    assert confident_error_rate(correct, p, 0.5) == pytest.approx(0.4)
    assert confident_error_rate(correct, p, 0.8) == pytest.approx(0.2)
    # right with p ≥ 0.5: 0.9 and 0.5 → 2 of 5; at 0.8 only 0.9
    assert acting_rate(correct, p, 0.5) == pytest.approx(0.4)
    assert acting_rate(correct, p, 0.8) == pytest.approx(0.2)
    assert math.isnan(acting_rate([], [], 0.5)) and math.isnan(confident_error_rate([], [], 0.5))


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="same length"):
        error_auroc([True], [0.1, 0.2])
    with pytest.raises(ValueError, match="NaN"):
        acting_rate([True], [float("nan")], 0.5)
