"""The simulated camera in a world the shipped models never saw: camera corruptions on
every frame and a lighting scale (``grasp demo --corrupt/--lighting``)."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from hardware.config import SimArmConfig, parse_corruptions
from hardware.sim_arm import SimArm
from sim.corruptions import corrupt


class FlatWorld:
    """A world whose render is a fixed gradient; poses and servos do nothing."""

    def set_forearm_pose(self, position, forward, roll_deg=0.0):
        pass

    def set_wrist(self, deg: float) -> None:
        pass

    def set_gripper(self, closed: bool) -> None:
        pass

    def step(self, dt: float) -> None:
        pass

    def wrist_deg(self) -> float:
        return 0.0

    def gripper_closed(self) -> bool:
        return False

    def render(self) -> np.ndarray:
        x = np.linspace(0, 255, 32, dtype=np.float64)
        return np.stack([np.tile(x, (32, 1))] * 3, axis=-1).astype(np.uint8)

    def close(self) -> None:
        pass


def test_every_frame_gets_the_corruptions_in_order() -> None:
    cfg = SimArmConfig(corruptions=("gaussian_noise:3", "jpeg:4"))
    arm = SimArm(cfg, world_factory=lambda _: FlatWorld(), clock=lambda: 0.0)
    clean = FlatWorld().render()
    with arm.camera, arm.bus:
        frames = [arm.camera.read() for _ in range(2)]
    for k, f in enumerate(frames, start=1):
        want = corrupt(corrupt(clean, "gaussian_noise", 3, seed=(k,)), "jpeg", 4, seed=(k,))
        assert np.array_equal(f.rgb, want)
    assert not np.array_equal(frames[0].rgb, frames[1].rgb)  # a fresh draw per frame


def test_bad_corruptions_are_refused_with_the_choices() -> None:
    assert parse_corruptions(["jpeg:1", "occlusion:5"]) == [("jpeg", 1), ("occlusion", 5)]
    for bad in ("jpeg", "jpeg:6", "jpeg:x", "fog:2"):
        with pytest.raises(ValidationError, match="NAME:SEVERITY"):
            SimArmConfig(corruptions=(bad,))
    with pytest.raises(ValidationError):
        SimArmConfig(lighting=-1.0)


def test_lighting_scales_the_rendered_scene() -> None:
    means = []
    for scale in (1.0, 0.4):
        arm = SimArm(SimArmConfig(background="bg4", width=64, height=64, lighting=scale))
        with arm.camera, arm.bus:
            means.append(float(arm.camera.read().rgb.mean()))
    assert means[1] < 0.8 * means[0]
