"""Uncertainty measures from T Monte-Carlo samples (paper Section II-C).

Given per-sample class probabilities P_t (T, C) for one input:

* p* = (1/T) Σ_t P_t                                     eq. (7)
* predictive entropy H = −Σ_c p*_c log p*_c              eq. (8)  (epistemic + aleatoric)
* mutual information I = H + (1/T) Σ_{t,c} P_tc log P_tc  eq. (9)  (epistemic)
* data uncertainty = (1/T) Σ_t σ²_t                      (aleatoric head)

All functions accept extra leading axes: shapes (..., T, C) → (..., C) / (...).
Measures are computed in float64; mutual information is clipped at 0 (it is ≥ 0
mathematically, rounding can make it −1e-17).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def softmax(logits: np.ndarray, axis: int = -1) -> np.ndarray:
    """Stable softmax (subtracts the max); keeps the dtype of ``logits``."""
    z = logits - logits.max(axis=axis, keepdims=True)
    e = np.exp(z)
    out: np.ndarray = e / e.sum(axis=axis, keepdims=True)
    return out


def entropy(p: np.ndarray, axis: int = -1) -> np.ndarray:
    """−Σ p log p along ``axis``, with 0 log 0 = 0, in float64."""
    p = np.asarray(p, dtype=np.float64)
    plogp = np.where(p > 0.0, p * np.log(np.where(p > 0.0, p, 1.0)), 0.0)
    out: np.ndarray = -plogp.sum(axis=axis)
    return out


def predictive_entropy(sample_probs: np.ndarray) -> np.ndarray:
    """Eq. (8) from per-sample probabilities (..., T, C)."""
    return entropy(np.asarray(sample_probs, dtype=np.float64).mean(axis=-2))


def _information(total_entropy: np.ndarray, sample_probs: np.ndarray) -> np.ndarray:
    """Eq. (9) given H[p*]: H[p*] − mean_t H[P_t], clipped at 0."""
    out: np.ndarray = np.maximum(total_entropy - entropy(sample_probs).mean(axis=-1), 0.0)
    return out


def mutual_information(sample_probs: np.ndarray) -> np.ndarray:
    """Eq. (9): H[p*] − mean_t H[P_t], from (..., T, C); ≥ 0."""
    sp = np.asarray(sample_probs, dtype=np.float64)
    return _information(entropy(sp.mean(axis=-2)), sp)


@dataclass(frozen=True, slots=True)
class Measures:
    """Summary of T samples; arrays carry the leading axes of the input."""

    probs: np.ndarray  # (..., C) p*, float64
    entropy: np.ndarray  # (...)
    mutual_info: np.ndarray  # (...)
    data_uncertainty: np.ndarray  # (...)


def summarize(sample_probs: np.ndarray, logvar: np.ndarray | None = None) -> Measures:
    """All measures from per-sample probabilities (..., T, C) and log σ² (..., T).

    Without ``logvar`` (baselines) the data uncertainty is 0.
    """
    sp = np.asarray(sample_probs, dtype=np.float64)
    p_star = sp.mean(axis=-2)
    h = entropy(p_star)
    mi = _information(h, sp)
    if logvar is None:
        du = np.zeros(h.shape, dtype=np.float64)
    else:
        du = np.exp(np.asarray(logvar, dtype=np.float64)).mean(axis=-1)
    return Measures(probs=p_star, entropy=h, mutual_info=mi, data_uncertainty=du)
