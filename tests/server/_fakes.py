"""Small stand-ins for control-loop ticks used by the server tests."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.frame import Frame
from hardware.base import ArmState, ServoCommand
from models.inference.estimate import Estimate
from server.runtime.telemetry import Snapshot

CLASS_NAMES = ("cup", "bottle", "box")


@dataclass(frozen=True)
class FakeAutonomy:
    state: str = "holding"
    suspended_until: float | None = None
    reason: str = "p below θ"


@dataclass(frozen=True)
class FakeTick:
    index: int
    t: float
    frame: Frame | None
    estimate: Estimate | None
    command: ServoCommand
    arm: ArmState
    autonomy: FakeAutonomy = field(default_factory=FakeAutonomy)
    timings_ms: dict[str, float] = field(default_factory=lambda: {"read": 1.0, "infer": 2.0})
    overruns: int = 0
    faults: tuple[str, ...] = ()
    frame_age_s: float | None = 0.001


def make_frame(i: int, t: float, size: int = 32) -> Frame:
    rgb = np.full((size, size, 3), i % 255, dtype=np.uint8)
    return Frame(rgb=rgb, t=t, source="fake", index=i)


def make_tick(i: int, t: float | None = None, *, estimate: bool = True) -> FakeTick:
    t = float(i) / 30.0 if t is None else t
    est = (
        Estimate(
            probs=(0.2, 0.7, 0.1),
            target=1,
            target_name="bottle",
            entropy=0.8,
            mutual_info=0.1,
            data_uncertainty=0.05,
            p_calibrated=0.9,
            model="bmlp",
            frame_index=i,
            latency_ms={"total": 4.0},
        )
        if estimate
        else None
    )
    return FakeTick(
        index=i,
        t=t,
        frame=make_frame(i, t),
        estimate=est,
        command=ServoCommand(wrist_deg=45.0, gripper_closed=False),
        arm=ArmState(wrist_deg=40.0, wrist_cmd_deg=45.0, gripper_closed=False, t=t),
    )


def make_snapshot(i: int, t: float | None = None, *, estimate: bool = True) -> Snapshot:
    return Snapshot(
        tick=make_tick(i, t, estimate=estimate),
        class_names=CLASS_NAMES,
        threshold=0.5,
        mode="shared",
    )
