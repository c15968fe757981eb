import math

import numpy as np

from models.inference.uncertainty import (
    entropy,
    mutual_information,
    predictive_entropy,
    softmax,
    summarize,
)


def test_identical_samples_have_zero_mutual_information() -> None:
    p = np.tile(np.array([0.7, 0.2, 0.1]), (100, 1))
    assert mutual_information(p) == 0.0 or abs(mutual_information(p)) < 1e-12
    m = summarize(p)
    assert abs(float(m.mutual_info)) < 1e-12
    assert float(m.entropy) > 0.5


def test_uniform_probabilities_have_entropy_log_k() -> None:
    for k in (2, 4, 7):
        p = np.full((10, k), 1.0 / k)
        assert predictive_entropy(p) == pytest_approx(math.log(k))


def pytest_approx(x: float):  # small helper to keep the import list short
    import pytest

    return pytest.approx(x, abs=1e-12)


def test_disagreeing_confident_samples_are_epistemic() -> None:
    # two samples each certain, of different classes: H = log 2, mean sample entropy = 0
    p = np.array([[1.0, 0.0], [0.0, 1.0]])
    assert predictive_entropy(p) == pytest_approx(math.log(2))
    assert mutual_information(p) == pytest_approx(math.log(2))


def test_entropy_handles_zeros_and_leading_axes() -> None:
    p = np.array([[[1.0, 0.0, 0.0]] * 3, [[1 / 3] * 3] * 3])  # (2, T=3, C=3)
    m = summarize(p, logvar=np.log(np.array([[1.0, 2.0, 3.0], [4.0, 4.0, 4.0]])))
    np.testing.assert_allclose(m.entropy, [0.0, math.log(3)], atol=1e-12)
    np.testing.assert_allclose(m.data_uncertainty, [2.0, 4.0])
    np.testing.assert_allclose(entropy(np.array([0.5, 0.5, 0.0])), math.log(2))


def test_softmax_is_stable() -> None:
    s = softmax(np.array([[1000.0, 0.0], [-1000.0, 0.0]]))
    np.testing.assert_allclose(s, [[1.0, 0.0], [0.0, 1.0]], atol=1e-12)
