"""Evaluation metrics over per-frame arrays: accuracy, ECE/MCE, reliability diagrams.

Everything here is a pure function of numpy arrays, so it can be checked on hand-made
inputs. Definitions follow Section III-C of the paper:

* frames are grouped into ``K`` equal-width confidence bins (``K = 10`` unless told);
  bin ``k`` (1-based) is the interval ``((k-1)/K, k/K]`` and a confidence of exactly 0
  goes into the first bin (``closed="right"``, the paper's convention);
* ``acc_k`` is the fraction of correct frames in bin ``k``, ``prob_k`` their mean
  confidence, ``B_k`` their count;
* ECE (eq. 11) = ``sum_k B_k |acc_k - prob_k| / N``; MCE (eq. 12) = ``max_k |acc_k - prob_k|``
  over the non-empty bins.

``closed="left"`` uses ``[(k-1)/K, k/K)`` instead (numpy/torchmetrics style, with 1.0 in
the last bin). The two conventions differ only for confidences that sit exactly on a
bin edge; see ``docs/evaluation.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

DEFAULT_N_BINS = 10

BinClosure = Literal["right", "left"]

__all__ = [
    "DEFAULT_N_BINS",
    "ReliabilityBins",
    "accuracy",
    "accuracy_by_progress",
    "bin_edges",
    "bin_indices",
    "calibration_errors",
    "confidence_histogram",
    "correctness",
    "ecdf",
    "expected_calibration_error",
    "max_calibration_error",
    "reliability_bins",
    "top_label",
    "trial_progress",
]


def _as_1d(name: str, a: ArrayLike) -> NDArray[Any]:
    arr = np.asarray(a)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional; got shape {arr.shape}")
    return arr


def _check_same_length(**arrays: NDArray[Any]) -> int:
    lengths = {name: len(a) for name, a in arrays.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"arrays must have the same length; got {lengths}")
    return next(iter(lengths.values()))


def _check_confidence(conf: NDArray[Any]) -> NDArray[np.float64]:
    c = conf.astype(np.float64)
    if not np.all(np.isfinite(c)):
        raise ValueError("confidence contains NaN or infinite values")
    if c.size and (c.min() < 0.0 or c.max() > 1.0):
        raise ValueError(f"confidence must lie in [0, 1]; got range [{c.min()}, {c.max()}]")
    return c


def _check_n_bins(n_bins: int) -> None:
    if not isinstance(n_bins, int | np.integer) or n_bins < 1:
        raise ValueError(f"n_bins must be a positive integer; got {n_bins!r}")


def correctness(pred: ArrayLike, target: ArrayLike) -> NDArray[np.bool_]:
    """``pred == target`` element-wise, as a boolean array."""
    p = _as_1d("pred", pred)
    t = _as_1d("target", target)
    _check_same_length(pred=p, target=t)
    return np.asarray(p == t, dtype=bool)


def top_label(probs: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Predicted class (argmax) and its probability (the top-label confidence) per row."""
    p = np.asarray(probs, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 1:
        raise ValueError(f"probs must have shape (N, C); got {p.shape}")
    pred = np.argmax(p, axis=1).astype(np.int64)
    return pred, p[np.arange(len(p)), pred]


def accuracy(pred: ArrayLike, target: ArrayLike, mask: ArrayLike | None = None) -> float:
    """Fraction of frames with ``pred == target``, optionally only where ``mask`` is true.

    ``mask`` selects e.g. the evident frames of a synthetic trial, or the frames of a
    human-like trial while the arm moves toward the target. Returns NaN when no frame
    is selected (a table shows it as missing rather than as 0 %).
    """
    ok = correctness(pred, target)
    if mask is not None:
        m = _as_1d("mask", mask).astype(bool)
        _check_same_length(pred=ok, mask=m)
        ok = ok[m]
    if ok.size == 0:
        return float("nan")
    return float(ok.mean())


def trial_progress(trial: ArrayLike) -> NDArray[np.float64]:
    """Each frame's place in its trial, 0 (first frame) … 1 (last frame).

    Frames of a trial are taken to be in time order (as a split stores them); a trial of
    one frame is at 0.
    """
    tr = _as_1d("trial", trial)
    out = np.zeros(len(tr), dtype=np.float64)
    for k in np.unique(tr):
        idx = np.flatnonzero(tr == k)
        if len(idx) > 1:
            out[idx] = np.arange(len(idx)) / (len(idx) - 1)
    return out


def accuracy_by_progress(
    pred: ArrayLike,
    target: ArrayLike,
    progress: ArrayLike,
    mask: ArrayLike | None = None,
    n_bins: int = 10,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Accuracy and frame count per equal-width bin of trial progress (see
    :func:`trial_progress`); bin ``k`` is ``[k/K, (k+1)/K)``, the last one closed.

    Shows *where* in a reach a recognizer is right: early frames of a human-like reach
    look at the table from the resting posture, before the view depends on the target.
    A bin with no (selected) frame has accuracy NaN.
    """
    _check_n_bins(n_bins)
    ok = correctness(pred, target)
    prog = _as_1d("progress", progress).astype(np.float64)
    _check_same_length(pred=ok, progress=prog)
    sel = np.ones(len(ok), bool) if mask is None else _as_1d("mask", mask).astype(bool)
    _check_same_length(pred=ok, mask=sel)
    if np.any((prog < 0) | (prog > 1) | ~np.isfinite(prog)):
        raise ValueError("progress must lie in [0, 1]")
    b = np.minimum((prog * n_bins).astype(np.int64), n_bins - 1)
    counts = np.bincount(b[sel], minlength=n_bins).astype(np.int64)
    hits = np.bincount(b[sel], weights=ok[sel].astype(np.float64), minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.where(counts > 0, hits / np.maximum(counts, 1), np.nan)
    return acc, counts


def bin_edges(n_bins: int = DEFAULT_N_BINS) -> NDArray[np.float64]:
    """The ``K + 1`` equal-width bin edges over [0, 1], each the correctly rounded ``k/K``.

    (``linspace`` gives 0.30000000000000004 for 3/10, which would move a confidence of
    exactly 0.3 into the wrong bin.)
    """
    _check_n_bins(n_bins)
    return np.arange(int(n_bins) + 1, dtype=np.float64) / int(n_bins)


def bin_indices(
    confidence: ArrayLike, n_bins: int = DEFAULT_N_BINS, *, closed: BinClosure = "right"
) -> NDArray[np.int64]:
    """0-based bin index of each confidence.

    ``closed="right"``: bin ``k`` is ``(k/K, (k+1)/K]``, 0 goes to bin 0 (the paper's).
    ``closed="left"``: bin ``k`` is ``[k/K, (k+1)/K)``, 1 goes to bin ``K-1``.
    Confidences are compared against :func:`bin_edges`, never binned as ``ceil(p*K)``,
    so that e.g. 0.3 lands in ``(0.2, 0.3]`` despite floating-point rounding.
    """
    c = _check_confidence(_as_1d("confidence", confidence))
    edges = bin_edges(n_bins)
    if closed == "right":
        idx = np.searchsorted(edges, c, side="left") - 1
    elif closed == "left":
        idx = np.searchsorted(edges, c, side="right") - 1
    else:
        raise ValueError(f"closed must be 'right' or 'left'; got {closed!r}")
    return np.clip(idx, 0, int(n_bins) - 1).astype(np.int64)


@dataclass(frozen=True)
class ReliabilityBins:
    """Per-bin statistics of a reliability diagram.

    ``accuracy`` and ``confidence`` are NaN for empty bins; ``counts`` are ``B_k``.
    """

    edges: NDArray[np.float64]
    counts: NDArray[np.int64]
    accuracy: NDArray[np.float64]
    confidence: NDArray[np.float64]

    @property
    def n_bins(self) -> int:
        return len(self.counts)

    @property
    def total(self) -> int:
        return int(self.counts.sum())

    @property
    def gaps(self) -> NDArray[np.float64]:
        """``|acc_k - prob_k|`` per bin (NaN for empty bins)."""
        return np.abs(self.accuracy - self.confidence)

    @property
    def ece(self) -> float:
        if self.total == 0:
            return float("nan")
        filled = self.counts > 0
        return float(np.sum(self.counts[filled] * self.gaps[filled]) / self.total)

    @property
    def mce(self) -> float:
        filled = self.counts > 0
        if not filled.any():
            return float("nan")
        return float(np.max(self.gaps[filled]))

    def to_dict(self) -> dict[str, list[Any]]:
        """JSON-ready form; NaN (empty bin) becomes ``None``."""

        def clean(a: NDArray[np.float64]) -> list[float | None]:
            return [None if not np.isfinite(v) else float(v) for v in a]

        return {
            "edges": [float(e) for e in self.edges],
            "counts": [int(n) for n in self.counts],
            "accuracy": clean(self.accuracy),
            "confidence": clean(self.confidence),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ReliabilityBins:
        def arr(key: str) -> NDArray[np.float64]:
            return np.array([np.nan if v is None else v for v in d[key]], dtype=np.float64)

        return cls(
            edges=np.asarray(d["edges"], dtype=np.float64),
            counts=np.asarray(d["counts"], dtype=np.int64),
            accuracy=arr("accuracy"),
            confidence=arr("confidence"),
        )


def reliability_bins(
    confidence: ArrayLike,
    correct: ArrayLike,
    n_bins: int = DEFAULT_N_BINS,
    *,
    closed: BinClosure = "right",
) -> ReliabilityBins:
    """Bin the frames by confidence and return ``B_k``, ``acc_k`` and ``prob_k``."""
    c = _check_confidence(_as_1d("confidence", confidence))
    ok = _as_1d("correct", correct).astype(np.float64)
    _check_same_length(confidence=c, correct=ok)
    idx = bin_indices(c, n_bins, closed=closed)
    counts = np.bincount(idx, minlength=n_bins).astype(np.int64)
    acc_sum = np.bincount(idx, weights=ok, minlength=n_bins)
    conf_sum = np.bincount(idx, weights=c, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.where(counts > 0, acc_sum / np.maximum(counts, 1), np.nan)
        conf = np.where(counts > 0, conf_sum / np.maximum(counts, 1), np.nan)
    return ReliabilityBins(edges=bin_edges(n_bins), counts=counts, accuracy=acc, confidence=conf)


def expected_calibration_error(
    confidence: ArrayLike,
    correct: ArrayLike,
    n_bins: int = DEFAULT_N_BINS,
    *,
    closed: BinClosure = "right",
) -> float:
    """ECE, eq. (11). NaN for an empty input."""
    return reliability_bins(confidence, correct, n_bins, closed=closed).ece


def max_calibration_error(
    confidence: ArrayLike,
    correct: ArrayLike,
    n_bins: int = DEFAULT_N_BINS,
    *,
    closed: BinClosure = "right",
) -> float:
    """MCE, eq. (12), over the non-empty bins. NaN for an empty input."""
    return reliability_bins(confidence, correct, n_bins, closed=closed).mce


def calibration_errors(
    confidence: ArrayLike,
    correct: ArrayLike,
    n_bins: int = DEFAULT_N_BINS,
    *,
    closed: BinClosure = "right",
) -> tuple[float, float]:
    """``(ECE, MCE)`` from one binning pass."""
    rb = reliability_bins(confidence, correct, n_bins, closed=closed)
    return rb.ece, rb.mce


def confidence_histogram(
    confidence: ArrayLike, n_bins: int = DEFAULT_N_BINS, *, closed: BinClosure = "right"
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(edges, fraction of frames per bin)``: the histogram under a reliability diagram.

    Uses the same bins as :func:`reliability_bins`, so the two line up.
    """
    c = _check_confidence(_as_1d("confidence", confidence))
    counts = np.bincount(bin_indices(c, n_bins, closed=closed), minlength=n_bins)
    frac = counts / counts.sum() if counts.sum() else np.zeros(n_bins)
    return bin_edges(n_bins), frac.astype(np.float64)


def ecdf(values: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Empirical cumulative distribution: sorted values and ``P(X <= x)`` at each."""
    v = np.sort(_as_1d("values", values).astype(np.float64))
    v = v[np.isfinite(v)]
    if v.size == 0:
        return v, v.copy()
    return v, np.arange(1, v.size + 1, dtype=np.float64) / v.size
