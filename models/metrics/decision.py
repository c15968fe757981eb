"""Decision-making metrics (Section III-D, IV-F; Fig. 8): success rate vs prediction changes.

The wrist acts on the rule "rotate to the predicted object's grasp orientation when the
confidence is at least θ". Along one trial, per frame in time order:

* the wrist starts in a *default* state that matches no target's orientation;
* on every frame with ``confidence >= θ`` the wrist is set to the predicted class's
  orientation; when that differs from the current state it is an executed change, and
  the trial's NPC (number of prediction changes) grows by one — so the first action out
  of the default state counts as one change, and a trial that ends with one correct
  rotation has NPC = 1;
* success is judged at the trial's end: the final orientation equals the target's;
  a trial where no frame reached θ ends in the default state and is a failure.

SR is the mean success over trials and NPC the mean over trials, for every θ in a sweep
(0 to 1, step 0.002 by default: 501 thresholds). Fig. 8 groups the (NPC, SR) points of
the sweep into NPC bins of width 0.5 over [0, 30] and averages NPC and SR per bin; a bin
with no point is a gap (NaN).

Orientations are compared for equality after mapping to integer codes, so any hashable
numeric orientation (degrees, or a class-level code) works; classes that share a grasp
orientation make switching between them free.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "THETA_STEP",
    "BinnedCurve",
    "DecisionSweep",
    "bin_by_npc",
    "default_thetas",
    "simulate_trial",
    "sweep_thresholds",
]

THETA_STEP = 0.002
NPC_BIN_WIDTH = 0.5
NPC_MAX = 30.0

_DEFAULT = -1  # the start state's code: differs from every orientation code (>= 0)


def default_thetas(step: float = THETA_STEP) -> NDArray[np.float64]:
    """Thresholds 0, step, 2·step, …, 1 (inclusive): 501 values for step 0.002."""
    n = round(1.0 / step)
    if not np.isclose(n * step, 1.0):
        raise ValueError(f"step must divide 1 evenly; got {step}")
    return np.arange(n + 1, dtype=np.float64) / n


def simulate_trial(
    pred_orientation: ArrayLike, confidence: ArrayLike, target_orientation: float, theta: float
) -> tuple[bool, int]:
    """One trial at one threshold, frame by frame: ``(success, NPC)``.

    The reference implementation of the rule; :func:`sweep_thresholds` computes the same
    for many thresholds at once.
    """
    orient = np.asarray(pred_orientation, dtype=np.float64)
    conf = np.asarray(confidence, dtype=np.float64)
    if orient.shape != conf.shape or orient.ndim != 1:
        raise ValueError("pred_orientation and confidence must be 1-D and of the same length")
    state: float | None = None
    changes = 0
    for o, c in zip(orient.tolist(), conf.tolist(), strict=True):
        if c >= theta:
            if state is None or o != state:
                changes += 1
            state = o
    return (state is not None and state == float(target_orientation)), changes


@dataclass(frozen=True)
class DecisionSweep:
    """SR and mean NPC for each threshold, plus per-trial outcomes.

    ``success`` and ``npc_per_trial`` have shape (n_thresholds, n_trials).
    """

    thetas: NDArray[np.float64]
    sr: NDArray[np.float64]
    npc: NDArray[np.float64]
    success: NDArray[np.bool_]
    npc_per_trial: NDArray[np.int64]
    trial_ids: NDArray[Any]

    @property
    def n_trials(self) -> int:
        return len(self.trial_ids)

    def best_sr(self, npc_below: float | None = None) -> tuple[float, float, float]:
        """Highest SR over thresholds whose mean NPC is below ``npc_below`` (all if None).

        Returns ``(sr, npc, theta)`` of that point (the smallest NPC among ties);
        NaNs when no threshold qualifies.
        """
        ok = np.ones_like(self.sr, dtype=bool) if npc_below is None else self.npc < npc_below
        if not ok.any():
            return float("nan"), float("nan"), float("nan")
        sr = np.where(ok, self.sr, -np.inf)
        best = sr.max()
        cand = np.flatnonzero(sr == best)
        i = cand[np.argmin(self.npc[cand])]
        return float(self.sr[i]), float(self.npc[i]), float(self.thetas[i])

    def to_dict(self) -> dict[str, Any]:
        return {
            "thetas": [round(float(t), 6) for t in self.thetas],
            "sr": [float(v) for v in self.sr],
            "npc": [float(v) for v in self.npc],
            "n_trials": self.n_trials,
        }


def _codes(
    values: NDArray[np.float64], target: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(target))):
        raise ValueError("orientations must be finite numbers")
    uniq, inv = np.unique(np.concatenate([values, target]), return_inverse=True)
    del uniq
    inv = inv.astype(np.int64)
    return inv[: len(values)], inv[len(values) :]


def sweep_thresholds(
    trial_ids: ArrayLike,
    pred_orientation: ArrayLike,
    confidence: ArrayLike,
    target_orientation: ArrayLike,
    thetas: ArrayLike | None = None,
) -> DecisionSweep:
    """Run the decision rule on every trial for every threshold.

    Per-frame inputs of equal length: ``trial_ids`` (frames of a trial need not be
    contiguous but must be in time order within the trial), the orientation of the
    predicted class, its confidence, and the target's orientation (constant within a
    trial; the trial's last frame is used). Vectorised over thresholds: for each trial
    an (n_thresholds, n_frames) mask of acting frames is forward-filled into the wrist
    state, from which changes and the final state follow.
    """
    tid = np.asarray(trial_ids)
    orient = np.asarray(pred_orientation, dtype=np.float64)
    conf = np.asarray(confidence, dtype=np.float64)
    tgt = np.asarray(target_orientation, dtype=np.float64)
    n = len(tid)
    if tid.ndim != 1 or any(a.shape != (n,) for a in (orient, conf, tgt)):
        raise ValueError(
            "trial_ids, pred_orientation, confidence and target_orientation must be "
            "1-D arrays of the same length"
        )
    if n == 0:
        raise ValueError("no frames to evaluate")
    if not np.all(np.isfinite(conf)):
        raise ValueError("confidence contains NaN or infinite values")
    th = default_thetas() if thetas is None else np.asarray(thetas, dtype=np.float64)
    if th.ndim != 1 or th.size == 0:
        raise ValueError("thetas must be a non-empty 1-D array")
    o_code, t_code = _codes(orient, tgt)

    order = np.argsort(tid, kind="stable")
    ids, starts = np.unique(tid[order], return_index=True)
    bounds = [*starts.tolist(), n]
    success = np.zeros((th.size, ids.size), dtype=bool)
    npc = np.zeros((th.size, ids.size), dtype=np.int64)
    for j in range(ids.size):
        rows = order[bounds[j] : bounds[j + 1]]
        oc, cc, target = o_code[rows], conf[rows], t_code[rows[-1]]
        active = cc[None, :] >= th[:, None]  # (M, L)
        pos = np.where(active, np.arange(len(rows))[None, :], -1)
        last = np.maximum.accumulate(pos, axis=1)
        state = np.where(last >= 0, oc[np.maximum(last, 0)], _DEFAULT)
        prev = np.concatenate([np.full((th.size, 1), _DEFAULT), state[:, :-1]], axis=1)
        npc[:, j] = np.sum(active & (state != prev), axis=1)
        success[:, j] = state[:, -1] == target
    return DecisionSweep(
        thetas=th,
        sr=success.mean(axis=1),
        npc=npc.mean(axis=1),
        success=success,
        npc_per_trial=npc,
        trial_ids=ids,
    )


@dataclass(frozen=True)
class BinnedCurve:
    """Fig. 8 curve: per NPC bin, the mean NPC and mean SR of the sweep points in it.

    ``edges`` has ``n_bins + 1`` entries; bins are ``[lo, hi)`` except the last, which
    is closed. ``npc``/``sr`` are NaN where a bin holds no point (a gap in the line).
    """

    edges: NDArray[np.float64]
    npc: NDArray[np.float64]
    sr: NDArray[np.float64]
    counts: NDArray[np.int64]

    def to_dict(self) -> dict[str, Any]:
        def clean(a: NDArray[np.float64]) -> list[float | None]:
            return [None if not np.isfinite(v) else float(v) for v in a]

        return {
            "edges": [float(e) for e in self.edges],
            "npc": clean(self.npc),
            "sr": clean(self.sr),
            "counts": [int(c) for c in self.counts],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BinnedCurve:
        def arr(key: str) -> NDArray[np.float64]:
            return np.array([np.nan if v is None else v for v in d[key]], dtype=np.float64)

        return cls(
            edges=np.asarray(d["edges"], dtype=np.float64),
            npc=arr("npc"),
            sr=arr("sr"),
            counts=np.asarray(d["counts"], dtype=np.int64),
        )


def bin_by_npc(
    npc: ArrayLike,
    sr: ArrayLike,
    width: float = NPC_BIN_WIDTH,
    npc_max: float = NPC_MAX,
) -> BinnedCurve:
    """Group (NPC, SR) points into NPC bins of ``width`` over [0, npc_max]; average each.

    Points with NPC above ``npc_max`` are left out, as in the paper.
    """
    x = np.asarray(npc, dtype=np.float64)
    y = np.asarray(sr, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError("npc and sr must be 1-D and of the same length")
    n_bins = round(npc_max / width)
    if n_bins < 1 or not np.isclose(n_bins * width, npc_max):
        raise ValueError(f"width {width} must divide npc_max {npc_max} evenly")
    edges = np.arange(n_bins + 1, dtype=np.float64) * width
    keep = (x >= 0) & (x <= npc_max)
    idx = np.minimum(np.floor(x[keep] / width).astype(np.int64), n_bins - 1)
    counts = np.bincount(idx, minlength=n_bins).astype(np.int64)
    sx = np.bincount(idx, weights=x[keep], minlength=n_bins)
    sy = np.bincount(idx, weights=y[keep], minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx = np.where(counts > 0, sx / np.maximum(counts, 1), np.nan)
        my = np.where(counts > 0, sy / np.maximum(counts, 1), np.nan)
    return BinnedCurve(edges=edges, npc=mx, sr=my, counts=counts)
