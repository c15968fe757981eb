"""Joining feature sets (several training splits, or a split and its camera-randomised
copy): rows, trials and labels stay aligned."""

from __future__ import annotations

import numpy as np
import pytest

from models.inference.feature_set import FeatureSet, concat_feature_sets


def _set(n_trials: int, length: int, start: float, evident: bool = True) -> FeatureSet:
    n = n_trials * length
    feats = start + np.arange(n * 3, dtype=np.float32).reshape(n, 3)
    return FeatureSet(
        feats=feats,
        targets=np.arange(n) % 4,
        trials=[np.arange(i * length, (i + 1) * length) for i in range(n_trials)],
        evident=(np.arange(n) % 2 == 0) if evident else None,
        class_names=("bottle", "box", "mug", "ball"),
    )


def test_joined_sets_keep_each_trial_on_its_own_rows() -> None:
    a, b = _set(2, 3, 0.0), _set(3, 2, 1000.0)
    j = concat_feature_sets([a, b])
    assert len(j) == len(a) + len(b) and len(j.trials) == 5
    for part, trials in ((a, j.trials[:2]), (b, j.trials[2:])):
        for t, got in zip(part.trials, trials, strict=True):
            assert np.array_equal(j.feats[got], part.feats[t])
            assert np.array_equal(j.targets[got], part.targets[t])
    assert j.evident is not None and j.evident.sum() == a.evident.sum() + b.evident.sum()
    assert j.class_names == a.class_names


def test_evident_flags_are_dropped_unless_every_set_has_them() -> None:
    assert concat_feature_sets([_set(1, 2, 0.0), _set(1, 2, 9.0, evident=False)]).evident is None


def test_sets_that_do_not_match_are_refused() -> None:
    a = _set(1, 2, 0.0)
    other = FeatureSet(feats=np.zeros((2, 5), np.float32), targets=[0, 1], trials=[np.arange(2)])
    with pytest.raises(ValueError, match="differ"):
        concat_feature_sets([a, other])
    renamed = _set(1, 2, 0.0)
    renamed.class_names = ("a", "b", "c", "d")
    with pytest.raises(ValueError, match="other classes"):
        concat_feature_sets([a, renamed])
    with pytest.raises(ValueError, match="no feature sets"):
        concat_feature_sets([])
