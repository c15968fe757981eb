"""Reliability of the calibrated probability p̂ as the wrist sees it: does p̂ separate the
recognizer's errors from its right answers, and how often would autonomy act wrongly or
rightly at a threshold θ. Pure functions of per-frame numpy arrays.

* :func:`error_auroc` — the area under the ROC curve of p̂ for telling right frames from
  wrong ones: the probability that a random right frame has a higher p̂ than a random
  wrong one (ties count one half). 1 separates perfectly, 0.5 is chance; NaN when every
  frame is right or every frame is wrong.
* :func:`confident_error_rate` — the share of **all** frames that are wrong with p̂ ≥ θ:
  frames on which the wrist turns to the wrong grasp (the safety figure of
  DESIGN.md's conventions).
* :func:`acting_rate` — the share of all frames that are right with p̂ ≥ θ: frames on
  which autonomy does its job. The two add up to the share of frames on which it acts.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["acting_rate", "confident_error_rate", "error_auroc"]


def _inputs(
    correct: ArrayLike, confidence: ArrayLike
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    ok = np.asarray(correct)
    conf = np.asarray(confidence, dtype=np.float64)
    if ok.ndim != 1 or conf.shape != ok.shape:
        raise ValueError(
            f"correct and confidence must be 1-D and of the same length; got {ok.shape}, "
            f"{conf.shape}"
        )
    if not np.all(np.isfinite(conf)):
        raise ValueError("confidence contains NaN or infinite values")
    return ok.astype(bool), conf


def error_auroc(correct: ArrayLike, confidence: ArrayLike) -> float:
    """P(p̂ of a right frame > p̂ of a wrong frame) + ½ P(equal): the Mann–Whitney U
    statistic over both counts, from mid-ranks (ties averaged)."""
    ok, conf = _inputs(correct, confidence)
    n_right = int(ok.sum())
    n_wrong = int(ok.size - n_right)
    if n_right == 0 or n_wrong == 0:
        return float("nan")
    order = np.argsort(conf, kind="stable")
    sorted_conf = conf[order]
    ranks = np.empty(conf.size, dtype=np.float64)
    # mid-ranks (1-based) of runs of equal confidence
    _, start, counts = np.unique(sorted_conf, return_index=True, return_counts=True)
    mid = start + (counts + 1) / 2.0
    ranks[order] = np.repeat(mid, counts)
    u = ranks[ok].sum() - n_right * (n_right + 1) / 2.0
    return float(u / (n_right * n_wrong))


def confident_error_rate(correct: ArrayLike, confidence: ArrayLike, theta: float) -> float:
    """Share of all frames that are wrong with ``confidence >= theta`` (NaN for no frames)."""
    ok, conf = _inputs(correct, confidence)
    if ok.size == 0:
        return float("nan")
    return float(np.mean(~ok & (conf >= theta)))


def acting_rate(correct: ArrayLike, confidence: ArrayLike, theta: float) -> float:
    """Share of all frames that are right with ``confidence >= theta`` (NaN for no frames)."""
    ok, conf = _inputs(correct, confidence)
    if ok.size == 0:
        return float("nan")
    return float(np.mean(ok & (conf >= theta)))
