"""Health degrades (with a warning saying why) when the loop rate, its overruns or the
camera rate fall below their configured values; the loop runs cycle by cycle on a fake
clock, so the rates are exact."""

from __future__ import annotations

from typing import Any

import numpy as np

from core.frame import Frame
from server.runtime.console import Console
from server.settings import ConsoleConfig
from tests.server.conftest import TARGETS, FakeBus, FakeCamera, FakeRecognizer


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class SlowRecognizer(FakeRecognizer):
    """Takes ``step_s`` of (fake) time per frame."""

    def __init__(self, clock: Clock, step_s: float) -> None:
        super().__init__(("bottle", "box", "mug"))
        self.clock, self.step_s = clock, step_s

    def step(self, frame: Frame) -> Any:
        self.clock.now += self.step_s
        return super().step(frame)


class EveryNthCamera(FakeCamera):
    """A new frame only every ``n``-th read (the same frame again in between), stamped by
    the test's clock: a real-clock stamp would make a frame's age depend on how long the
    machine has been up (the fake clock starts at 1000 s)."""

    def __init__(self, clock: Clock, n: int) -> None:
        super().__init__()
        self.clock, self.n, self.reads = clock, n, 0
        self.frame: Frame | None = None

    def read(self) -> Frame:
        self.reads += 1
        if self.frame is None or self.reads % self.n == 0:
            self.index += 1
            rgb = np.zeros((8, 8, 3), np.uint8)
            self.frame = Frame(rgb=rgb, t=self.clock(), source="nth", index=self.index)
        return self.frame


def _console(clock: Clock, *, camera: FakeCamera, step_s: float = 0.0) -> Console:
    cfg = ConsoleConfig(viser=False, rate_hz=30.0, max_frame_age_s=5.0)
    return Console(
        cfg,
        camera=camera,
        bus=FakeBus(),
        recognizer=SlowRecognizer(clock, step_s),
        load_recognizer=lambda m: None,  # type: ignore[arg-type,return-value]
        targets=TARGETS,
        clock=clock,
    )


def _run(console: Console, clock: Clock, ticks: int, period_s: float) -> None:
    for _ in range(ticks):
        start = clock.now
        console.loop.run_once()
        clock.now = max(clock.now, start + period_s)


def test_healthy_loop_and_camera_are_ok() -> None:
    clock = Clock()
    c = _console(clock, camera=EveryNthCamera(clock, 1))
    _run(c, clock, 90, 1 / 30)
    h = c.health()
    assert h.status == "ok" and h.warnings == []
    assert h.camera_rate_hz is not None and abs(h.camera_rate_hz - 30.0) < 1.0


def test_slow_camera_degrades_health() -> None:
    clock = Clock()
    c = _console(clock, camera=EveryNthCamera(clock, 5))  # 6 new frames/s at 30 Hz
    _run(c, clock, 90, 1 / 30)
    h = c.health()
    assert h.status == "degraded" and h.devices_healthy
    assert len(h.warnings) == 1 and h.warnings[0].startswith("camera at 6.")
    assert "below 10" in h.warnings[0]


def test_slow_loop_with_overruns_degrades_health() -> None:
    clock = Clock()
    c = _console(clock, camera=EveryNthCamera(clock, 1), step_s=0.05)  # 50 ms per cycle
    _run(c, clock, 60, 1 / 30)
    h = c.health()
    assert h.status == "degraded"
    assert any(w.startswith("control loop at 20.0 Hz, below 27.0 Hz") for w in h.warnings)
    assert any("of recent ticks overran" in w for w in h.warnings)


def test_too_few_ticks_give_no_rate_warning() -> None:
    clock = Clock()
    c = _console(clock, camera=EveryNthCamera(clock, 5), step_s=0.05)
    _run(c, clock, 5, 1 / 30)
    assert c.health().warnings == []
