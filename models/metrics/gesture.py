"""When the reach-to-grasp gesture is recognised: a causal rule on the forearm's speed.

The paper's task runs over [0, T] "where t = 0 is when the gesture is recognized"
(Section II). Table I's GrTj frames start there. The rule and its two numbers are fixed
from the reach kinematics alone (docs/evaluation.md, "GrTj: t = 0 is the recognised
gesture"), never from accuracy:

* the gesture is recognised at the first frame ``k`` at which the speed has stayed
  ``>= GESTURE_SPEED`` on every frame from some frame ``j`` to ``k`` with
  ``t_k - t_j >= GESTURE_MIN_DURATION``;
* the decision at frame ``k`` reads frames ``<= k`` only, and once made it holds for the
  rest of the trial.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "GESTURE_MIN_DURATION",
    "GESTURE_SPEED",
    "GestureRule",
    "gesture_onset",
    "gesture_recognised",
    "recognised_by_trial",
]

#: Forearm speed (m/s) the reach must reach: 5 % of the slowest peak speed of the
#: trajectory model's reaches (0.421 m/s), rounded down.
GESTURE_SPEED = 0.02
#: Seconds the speed must stay at or above :data:`GESTURE_SPEED`: one period of the
#: 8–12 Hz physiological tremor.
GESTURE_MIN_DURATION = 0.1
# Frame times are stored as float32; a span that is a whole number of frame periods must
# not miss the duration by a rounding error. Far below any frame period.
_TIME_TOLERANCE = 1e-4


@dataclass(frozen=True)
class GestureRule:
    """The rule's two numbers (defaults: the fixed ones of docs/evaluation.md)."""

    speed: float = GESTURE_SPEED
    min_duration: float = GESTURE_MIN_DURATION

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ValueError(f"speed threshold must be > 0; got {self.speed}")
        if not self.min_duration >= 0:
            raise ValueError(f"min_duration must be >= 0; got {self.min_duration}")

    def to_dict(self) -> dict[str, float]:
        return {"speed_m_s": self.speed, "min_duration_s": self.min_duration}


def _trial_arrays(speed: ArrayLike, time: ArrayLike) -> tuple[NDArray[Any], NDArray[Any]]:
    sp = np.asarray(speed, dtype=np.float64)
    t = np.asarray(time, dtype=np.float64)
    if sp.ndim != 1 or t.shape != sp.shape:
        raise ValueError(f"speed and time must be 1-D of one length; got {sp.shape}, {t.shape}")
    if np.any(np.diff(t) < 0):
        raise ValueError("time must not decrease within a trial")
    return sp, t


def gesture_recognised(
    speed: ArrayLike, time: ArrayLike, rule: GestureRule | None = None
) -> NDArray[np.bool_]:
    """Per frame of one trial (frames in time order): whether the gesture has been
    recognised at or before that frame. Causal: entry ``k`` depends on frames ``<= k``."""
    r = rule if rule is not None else GestureRule()
    sp, t = _trial_arrays(speed, time)
    above = sp >= r.speed  # a NaN speed counts as below
    idx = np.arange(len(sp))
    # first frame of the run of above-threshold frames that ends at each above frame:
    # one past the last frame at or before it that is below
    run_start = np.maximum.accumulate(np.where(above, -1, idx)) + 1
    held = np.zeros(len(sp), dtype=bool)
    held[above] = t[above] - t[run_start[above]] >= r.min_duration - _TIME_TOLERANCE
    return np.asarray(np.logical_or.accumulate(held), dtype=bool)


def gesture_onset(speed: ArrayLike, time: ArrayLike, rule: GestureRule | None = None) -> int | None:
    """Index of the frame at which the gesture is recognised (t = 0), or None."""
    got = gesture_recognised(speed, time, rule)
    return int(np.argmax(got)) if got.any() else None


def recognised_by_trial(
    trial: ArrayLike, speed: ArrayLike, time: ArrayLike, rule: GestureRule | None = None
) -> NDArray[np.bool_]:
    """:func:`gesture_recognised` over a split's frames, each trial on its own.

    ``trial`` is each frame's trial id; a trial's frames need not be contiguous but must be
    in time order among themselves.
    """
    tr = np.asarray(trial)
    sp = np.asarray(speed, dtype=np.float64)
    t = np.asarray(time, dtype=np.float64)
    if tr.ndim != 1 or sp.shape != tr.shape or t.shape != tr.shape:
        raise ValueError(
            f"trial, speed and time must be 1-D of one length; got {tr.shape}, {sp.shape}, "
            f"{t.shape}"
        )
    out = np.zeros(len(tr), dtype=bool)
    for k in np.unique(tr):
        rows = np.flatnonzero(tr == k)
        out[rows] = gesture_recognised(sp[rows], t[rows], rule)
    return out
