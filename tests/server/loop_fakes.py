"""Small in-memory devices and a scripted recognizer for control-loop tests."""

from __future__ import annotations

import numpy as np

from core.frame import Frame
from hardware.base import ArmState, Camera, DeviceError, ServoBus, ServoCommand
from models.inference.estimate import Estimate


class FakeClock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


class FakeCamera(Camera):
    """Frames stamped with the fake clock; ``frozen`` repeats the last frame (a stalled
    driver), ``fail`` raises like an unplugged camera."""

    def __init__(self, clock: FakeClock, *, read_cost_s: float = 0.0) -> None:
        self.clock = clock
        self.read_cost_s = read_cost_s
        self.fail = False
        self.frozen = False
        self.connects = 0
        self.open = False
        self._n = 0
        self._last: Frame | None = None

    def connect(self) -> None:
        if self.fail:
            raise DeviceError("fake camera unplugged")
        self.connects += 1
        self.open = True

    def close(self) -> None:
        self.open = False

    def read(self) -> Frame:
        if self.fail or not self.open:
            raise DeviceError("fake camera: no frame")
        self.clock.advance(self.read_cost_s)
        if self.frozen and self._last is not None:
            return self._last
        self._n += 1
        self._last = Frame(np.zeros((8, 8, 3), np.uint8), t=self.clock(), index=self._n)
        return self._last


class FakeBus(ServoBus):
    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.sent: list[ServoCommand] = []
        self.errors: tuple[str, ...] = ()
        self.fail = False
        self.open = False

    def connect(self) -> None:
        if self.fail:
            raise DeviceError("fake bus unplugged")
        self.open = True

    def close(self) -> None:
        self.open = False

    def apply(self, cmd: ServoCommand) -> ArmState:
        if self.fail or not self.open:
            raise DeviceError("fake bus: write failed")
        self.sent.append(cmd)
        return self.state()

    def state(self) -> ArmState:
        last = self.sent[-1] if self.sent else ServoCommand(0.0, False)
        return ArmState(
            wrist_deg=last.wrist_deg,
            wrist_cmd_deg=last.wrist_deg,
            gripper_closed=last.gripper_closed,
            t=self.clock(),
            healthy=not self.errors,
            errors=self.errors,
        )


def make_estimate(target: int, p: float, n_classes: int = 4, index: int = 0) -> Estimate:
    probs = [(1.0 - p) / (n_classes - 1)] * n_classes
    probs[target] = p
    return Estimate(
        probs=tuple(probs),
        target=target,
        target_name=f"class{target}",
        entropy=0.0,
        mutual_info=0.0,
        data_uncertainty=0.0,
        p_calibrated=p,
        model="scripted",
        frame_index=index,
    )


class ScriptedRecognizer:
    """Implements the Recognizer protocol: says ``target`` with probability ``p``;
    ``explode`` makes ``step`` raise."""

    def __init__(self, target: int, p: float, n_classes: int = 4) -> None:
        self.target = target
        self.p = p
        self.n_classes = n_classes
        self.explode = False
        self.steps = 0
        self.resets = 0

    @property
    def class_names(self) -> tuple[str, ...]:
        return tuple(f"class{i}" for i in range(self.n_classes))

    @property
    def model_name(self) -> str:
        return "scripted"

    def reset(self) -> None:
        self.resets += 1

    def step(self, frame: Frame) -> Estimate:
        if self.explode:
            raise RuntimeError("model blew up")
        self.steps += 1
        return make_estimate(self.target, self.p, self.n_classes, frame.index)
