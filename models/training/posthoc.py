"""Post-hoc calibration baselines: temperature scaling and isotonic regression.

Both are fitted on the validation split (the same frames the calibration network is
trained on) and then applied to a test split: ``fit(val...)`` then ``transform(test...)``.
Neither changes which class is predicted; they only change its confidence.

* :class:`TemperatureScaling` divides the logits by one scalar ``T > 0`` chosen to
  minimise the validation negative log-likelihood. The NLL is convex in ``1/T``, hence
  unimodal in ``log T``, so a golden-section search over ``log T`` finds the optimum
  without a gradient solver. For Monte-Carlo models pass ``log p*`` as the logits
  (:func:`logits_from_probs`).
* :class:`IsotonicCalibration` fits a non-decreasing map confidence → P(correct) by the
  pool-adjacent-violators algorithm and interpolates linearly between the fitted
  points (clamped outside the fitted range).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "IsotonicCalibration",
    "TemperatureScaling",
    "logits_from_probs",
    "pool_adjacent_violators",
    "softmax",
]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def softmax(logits: ArrayLike, temperature: float = 1.0) -> NDArray[np.float64]:
    """Row-wise softmax of ``logits / temperature`` (numerically stable)."""
    z = np.asarray(logits, dtype=np.float64) / float(temperature)
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    out: NDArray[np.float64] = e / e.sum(axis=1, keepdims=True)
    return out


def logits_from_probs(probs: ArrayLike, eps: float = 1e-12) -> NDArray[np.float64]:
    """``log(max(p, eps))``: logits whose softmax is ``p`` (for MC-averaged ``p*``)."""
    p = np.asarray(probs, dtype=np.float64)
    return np.log(np.clip(p, eps, None))


def _check_logits_labels(
    logits: ArrayLike, labels: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    z = np.asarray(logits, dtype=np.float64)
    y = np.asarray(labels)
    if z.ndim != 2:
        raise ValueError(f"logits must have shape (N, C); got {z.shape}")
    if y.ndim != 1 or len(y) != len(z):
        raise ValueError(f"labels must have shape ({len(z)},); got {y.shape}")
    if len(z) == 0:
        raise ValueError("cannot fit on an empty validation set")
    if not np.all(np.isfinite(z)):
        raise ValueError("logits contain NaN or infinite values")
    y = y.astype(np.int64)
    if y.min() < 0 or y.max() >= z.shape[1]:
        raise ValueError(f"labels must lie in [0, {z.shape[1] - 1}]")
    return z, y


def _nll(z: NDArray[np.float64], y: NDArray[np.int64], temperature: float) -> float:
    s = z / temperature
    m = s.max(axis=1)
    lse = m + np.log(np.exp(s - m[:, None]).sum(axis=1))
    return float(np.mean(lse - s[np.arange(len(s)), y]))


@dataclass
class TemperatureScaling:
    """Softmax temperature fitted by minimising validation NLL.

    ``log_t_range`` bounds the search for ``log T``; ``tol`` is the final bracket width.
    """

    log_t_range: tuple[float, float] = (-5.0, 5.0)
    tol: float = 1e-6
    temperature: float | None = field(default=None, init=False)
    val_nll_before: float | None = field(default=None, init=False)
    val_nll_after: float | None = field(default=None, init=False)

    def fit(self, logits: ArrayLike, labels: ArrayLike) -> TemperatureScaling:
        z, y = _check_logits_labels(logits, labels)
        lo, hi = self.log_t_range
        if not lo < hi:
            raise ValueError(f"log_t_range must be increasing; got {self.log_t_range}")

        def f(u: float) -> float:
            return _nll(z, y, math.exp(u))

        a, b = float(lo), float(hi)
        c, d = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
        fc, fd = f(c), f(d)
        while b - a > self.tol:
            if fc <= fd:
                b, d, fd = d, c, fc
                c = b - _GOLDEN * (b - a)
                fc = f(c)
            else:
                a, c, fc = c, d, fd
                d = a + _GOLDEN * (b - a)
                fd = f(d)
        self.temperature = math.exp((a + b) / 2.0)
        self.val_nll_before = _nll(z, y, 1.0)
        self.val_nll_after = _nll(z, y, self.temperature)
        return self

    def _t(self) -> float:
        if self.temperature is None:
            raise RuntimeError("TemperatureScaling.transform called before fit")
        return self.temperature

    def transform(self, logits: ArrayLike) -> NDArray[np.float64]:
        """Calibrated class probabilities, shape (N, C)."""
        z = np.asarray(logits, dtype=np.float64)
        if z.ndim != 2:
            raise ValueError(f"logits must have shape (N, C); got {z.shape}")
        return softmax(z, self._t())

    def confidence(self, logits: ArrayLike) -> NDArray[np.float64]:
        """Calibrated top-label confidence (the prediction itself is unchanged)."""
        out: NDArray[np.float64] = self.transform(logits).max(axis=1)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "temperature": self.temperature,
            "val_nll_before": self.val_nll_before,
            "val_nll_after": self.val_nll_after,
        }


def pool_adjacent_violators(y: ArrayLike, weights: ArrayLike | None = None) -> NDArray[np.float64]:
    """Weighted least-squares non-decreasing fit to ``y`` (in the given order).

    Classic stack-based PAV: each new point starts a block; while the last block's mean
    is above the new one, the two are merged (weighted mean). O(n).
    """
    v = np.asarray(y, dtype=np.float64)
    w = np.ones_like(v) if weights is None else np.asarray(weights, dtype=np.float64)
    if v.ndim != 1 or w.shape != v.shape:
        raise ValueError("y and weights must be one-dimensional and of the same length")
    if np.any(w <= 0):
        raise ValueError("weights must be positive")
    means: list[float] = []
    wsum: list[float] = []
    sizes: list[int] = []
    for yi, wi in zip(v.tolist(), w.tolist(), strict=True):
        m, ww, n = yi, wi, 1
        while means and means[-1] > m:
            pm, pw, pn = means.pop(), wsum.pop(), sizes.pop()
            m = (pm * pw + m * ww) / (pw + ww)
            ww += pw
            n += pn
        means.append(m)
        wsum.append(ww)
        sizes.append(n)
    return np.repeat(np.asarray(means, dtype=np.float64), np.asarray(sizes, dtype=np.int64))


@dataclass
class IsotonicCalibration:
    """Non-decreasing map from confidence to empirical accuracy, fitted by PAV."""

    x_: NDArray[np.float64] | None = field(default=None, init=False)
    y_: NDArray[np.float64] | None = field(default=None, init=False)

    def fit(self, confidence: ArrayLike, correct: ArrayLike) -> IsotonicCalibration:
        c = np.asarray(confidence, dtype=np.float64)
        ok = np.asarray(correct, dtype=np.float64)
        if c.ndim != 1 or ok.shape != c.shape:
            raise ValueError("confidence and correct must be one-dimensional, same length")
        if c.size == 0:
            raise ValueError("cannot fit on an empty validation set")
        if not np.all(np.isfinite(c)):
            raise ValueError("confidence contains NaN or infinite values")
        # Pool tied confidences first: PAV needs a strict order of x.
        ux, inv = np.unique(c, return_inverse=True)
        counts = np.bincount(inv).astype(np.float64)
        means = np.bincount(inv, weights=ok) / counts
        fitted = pool_adjacent_violators(means, counts)
        self.x_, self.y_ = ux, np.clip(fitted, 0.0, 1.0)
        return self

    def transform(self, confidence: ArrayLike) -> NDArray[np.float64]:
        """Calibrated confidence, same shape as the input."""
        if self.x_ is None or self.y_ is None:
            raise RuntimeError("IsotonicCalibration.transform called before fit")
        c = np.asarray(confidence, dtype=np.float64)
        if len(self.x_) == 1:
            return np.full_like(c, self.y_[0])
        out: NDArray[np.float64] = np.interp(c, self.x_, self.y_)
        return out

    def to_dict(self) -> dict[str, Any]:
        n = 0 if self.x_ is None or self.y_ is None else len(np.unique(self.y_))
        return {"n_steps": n}
