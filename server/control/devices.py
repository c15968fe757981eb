"""Build the camera and servo bus the control loop drives, real or simulated, from config.

``DevicesConfig`` is pydantic-settings: values come from keyword arguments, a JSON file
(``DevicesConfig.from_file``) and environment variables such as
``GRASP_DEVICE_KIND=real`` or ``GRASP_DEVICE_MAESTRO__PORT=/dev/ttyACM1``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from core.errors import UserError
from hardware.base import Camera, ServoBus
from hardware.config import CameraConfig, MaestroConfig, SimArmConfig
from hardware.maestro import MaestroBus
from hardware.opencv_camera import OpenCVCamera
from hardware.sim_arm import SimArm
from hardware.sim_arm import grasp_angles as sim_grasp_angles


class DevicesConfig(BaseSettings):
    model_config = SettingsConfigDict(
        env_prefix="GRASP_DEVICE_", env_nested_delimiter="__", extra="forbid", frozen=True
    )

    kind: Literal["sim", "real"] = "sim"
    sim: SimArmConfig = SimArmConfig()
    camera: CameraConfig = CameraConfig()
    maestro: MaestroConfig = MaestroConfig()
    #: class index → wrist angle; default: the defined targets' predefined angles
    grasp_angles: dict[int, float] | None = None

    @classmethod
    def from_file(cls, path: Path, **overrides: Any) -> DevicesConfig:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError as e:
            raise UserError(f"device config {path} not found; check the path") from e
        except (OSError, json.JSONDecodeError) as e:
            raise UserError(f"device config {path} is not readable JSON: {e}") from e
        if not isinstance(data, dict):
            raise UserError(f"device config {path} must hold a JSON object")
        data.update(overrides)
        return cls.parse(data, source=str(path))

    @classmethod
    def parse(cls, data: dict[str, Any], *, source: str = "device config") -> DevicesConfig:
        try:
            return cls(**data)
        except ValidationError as e:
            err = e.errors()[0]
            where = ".".join(str(x) for x in err["loc"]) or "(top level)"
            raise UserError(f"{source}: {where}: {err['msg']}") from e


@dataclass
class Devices:
    camera: Camera
    bus: ServoBus
    rate_hz: float
    grasp_angles: dict[int, float]
    kind: str
    sim_arm: SimArm | None = None


def build_devices(
    config: DevicesConfig | None = None, *, clock: Callable[[], float] = time.monotonic
) -> Devices:
    """Construct (not connect) the devices; the control loop connects them in its thread."""
    cfg = config or DevicesConfig()
    angles = dict(cfg.grasp_angles) if cfg.grasp_angles is not None else sim_grasp_angles()
    if cfg.kind == "sim":
        arm = SimArm(cfg.sim, clock=clock)
        return Devices(arm.camera, arm.bus, cfg.sim.fps, angles, "sim", arm)
    camera = OpenCVCamera.from_config(cfg.camera, clock=clock)
    bus = MaestroBus(cfg.maestro, clock=clock)
    return Devices(camera, bus, cfg.camera.fps, angles, "real")
