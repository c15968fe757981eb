"""Build the camera and servo bus the control loop drives, real or simulated, from the
``devices`` table of the console configuration (:class:`DevicesConfig`, nested in
``server.settings.ConsoleConfig``: ``[devices]`` in the config file,
``GRASP_DEVICES__MAESTRO__PORT=/dev/ttyACM1`` in the environment, ``--devices real`` on the
command line).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from hardware.config import CameraConfig, MaestroConfig, SimArmConfig
from server.wire.vocabulary import GRASP_ANGLE_DEG

if TYPE_CHECKING:  # the drivers import OpenCV, MuJoCo and pyserial: only when building
    from hardware.base import Camera, ServoBus
    from hardware.sim_arm import SimArm

DeviceKind = Literal["sim", "real"]


class DevicesConfig(BaseModel):
    """Which devices the console drives and how they are set up. A bare string is the
    kind alone (``devices = "real"``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: DeviceKind = Field(default="sim", description="simulated arm, or real camera and servos")
    sim: SimArmConfig = Field(default=SimArmConfig(), description="the simulated arm (kind sim)")
    camera: CameraConfig = Field(
        default=CameraConfig(), description="the OpenCV camera (kind real)"
    )
    maestro: MaestroConfig = Field(
        default=MaestroConfig(), description="the servo controller (real)"
    )
    grasp_angles: dict[int, float] | None = Field(
        default=None,
        description="class index → wrist angle in degrees; default: the defined targets' "
        "predefined angles",
    )

    @model_validator(mode="before")
    @classmethod
    def _kind_alone(cls, data: Any) -> Any:
        return {"kind": data} if isinstance(data, str) else data

    @field_validator("grasp_angles")
    @classmethod
    def _angles_in_range(cls, v: dict[int, float] | None) -> dict[int, float] | None:
        for k, a in (v or {}).items():
            if not GRASP_ANGLE_DEG.contains(a):
                raise ValueError(f"class {k}: {GRASP_ANGLE_DEG.message(a)}")
        return v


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
    from hardware.maestro import MaestroBus
    from hardware.opencv_camera import OpenCVCamera
    from hardware.sim_arm import SimArm
    from hardware.sim_arm import grasp_angles as sim_grasp_angles

    cfg = config or DevicesConfig()
    angles = dict(cfg.grasp_angles) if cfg.grasp_angles is not None else sim_grasp_angles()
    if cfg.kind == "sim":
        arm = SimArm(cfg.sim, clock=clock)
        return Devices(arm.camera, arm.bus, cfg.sim.fps, angles, "sim", arm)
    camera = OpenCVCamera.from_config(cfg.camera, clock=clock)
    bus = MaestroBus(cfg.maestro, clock=clock)
    return Devices(camera, bus, cfg.camera.fps, angles, "real")
