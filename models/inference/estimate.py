"""What the recognizer says about one frame, and the interface every recognizer keeps."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Protocol, runtime_checkable

from core.frame import Frame


@dataclass(frozen=True, slots=True)
class Estimate:
    """One frame's recognition result.

    ``probs`` is p* of eq. (7): the per-class probabilities averaged over the T
    Monte-Carlo samples (for the plain baselines, the single softmax). ``target`` is its
    argmax. ``entropy`` is eq. (8), ``mutual_info`` eq. (9), ``data_uncertainty`` the mean
    σ² of the aleatoric head over T. ``p_calibrated`` is the calibration network's
    probability that ``target`` is correct (max softmax for the baselines).
    ``p_calibrated`` never exceeds max p* (the head's own probability of ``target``).
    ``feature_distance`` is the backbone features' distance to the training features
    (``models.inference.density``; NaN for a run without a density) and
    ``in_distribution`` says whether it is within the run's density gate: when False,
    autonomy does not act on the frame whatever ``p_calibrated`` says.
    ``latency_ms`` times each stage (preprocess, backbone, head, calibration, total).
    ``trial`` numbers the reach (the ``reset()``) whose dropout masks made it and
    ``trial_step`` is the frame's position in it (0: the first frame after ``reset()``),
    so a recording can be replayed with the same masks and recurrent state.
    """

    probs: tuple[float, ...]
    target: int
    target_name: str
    entropy: float
    mutual_info: float
    data_uncertainty: float
    p_calibrated: float
    model: str
    frame_index: int = 0
    latency_ms: dict[str, float] = field(default_factory=dict)
    trial: int = 0
    trial_step: int = 0
    feature_distance: float = float("nan")
    in_distribution: bool = True

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@runtime_checkable
class Recognizer(Protocol):
    """Streaming grasp-target recognizer.

    Call ``reset()`` at the start of each reach; then ``step(frame)`` for each frame
    in order. Recurrent recognizers keep their state between steps until ``reset()``.
    """

    @property
    def class_names(self) -> tuple[str, ...]: ...

    @property
    def model_name(self) -> str: ...

    def reset(self) -> None: ...

    def step(self, frame: Frame) -> Estimate: ...
