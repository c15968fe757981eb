"""Device settings (pydantic): servo channels, the Maestro, the OpenCV camera, the sim arm."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hardware.defaults import DEFAULT_PORT


class ChannelConfig(BaseModel):
    """One Maestro servo channel and its degrees-to-pulse mapping.

    ``pulse_us = neutral_us + direction * deg * us_per_deg``, then clamped to
    [``min_us``, ``max_us``]. The defaults map −90°..90° onto 1000..2000 µs.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    channel: int = Field(default=0, ge=0, le=23)
    min_us: float = Field(default=1000.0, ge=64.0, le=4000.0)
    max_us: float = Field(default=2000.0, ge=64.0, le=4000.0)
    neutral_us: float = Field(default=1500.0, ge=64.0, le=4000.0)
    direction: int = 1
    us_per_deg: float = Field(default=500.0 / 90.0, gt=0.0, le=100.0)
    speed: int = Field(
        default=0, ge=0, le=16383, description="Maestro units (0.25 µs)/(10 ms); 0 = off"
    )
    acceleration: int = Field(default=0, ge=0, le=255, description="Maestro units; 0 = unlimited")

    @model_validator(mode="after")
    def _check(self) -> ChannelConfig:
        if not self.min_us < self.max_us:
            raise ValueError(f"min_us ({self.min_us}) must be below max_us ({self.max_us})")
        if not self.min_us <= self.neutral_us <= self.max_us:
            raise ValueError(
                f"neutral_us ({self.neutral_us}) must lie in [{self.min_us}, {self.max_us}]"
            )
        if self.direction not in (-1, 1):
            raise ValueError(f"direction must be 1 or -1, got {self.direction}")
        return self

    def clamp_us(self, us: float) -> float:
        return min(self.max_us, max(self.min_us, float(us)))

    def deg_to_us(self, deg: float) -> float:
        """Pulse width for ``deg``, clamped to the channel limits."""
        return self.clamp_us(self.neutral_us + self.direction * float(deg) * self.us_per_deg)

    def us_to_deg(self, us: float) -> float:
        return (float(us) - self.neutral_us) / (self.direction * self.us_per_deg)


class MaestroConfig(BaseModel):
    """A Pololu Maestro with the wrist and gripper servos."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    port: str = DEFAULT_PORT
    baudrate: int = Field(default=9600, gt=0)
    timeout_s: float = Field(default=0.1, gt=0.0, le=5.0)
    wrist: ChannelConfig = ChannelConfig(channel=0)
    gripper: ChannelConfig = ChannelConfig(channel=1)
    gripper_open_us: float = 1200.0
    gripper_closed_us: float = 1800.0

    @model_validator(mode="after")
    def _check(self) -> MaestroConfig:
        if self.wrist.channel == self.gripper.channel:
            raise ValueError("wrist and gripper must be on different Maestro channels")
        for name in ("gripper_open_us", "gripper_closed_us"):
            v = getattr(self, name)
            if not self.gripper.min_us <= v <= self.gripper.max_us:
                raise ValueError(
                    f"{name} ({v}) must lie in the gripper channel's "
                    f"[{self.gripper.min_us}, {self.gripper.max_us}] µs"
                )
        return self


class CameraConfig(BaseModel):
    """An OpenCV capture source: a device index, a video file or a stream URL."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    source: int | str = 0
    width: int | None = Field(default=None, gt=0)
    height: int | None = Field(default=None, gt=0)
    fps: float = Field(default=30.0, gt=0.0, le=240.0)
    loop: bool = Field(default=False, description="rewind a video file at its end")
    reconnect_min_s: float = Field(default=0.1, gt=0.0)
    reconnect_max_s: float = Field(default=2.0, gt=0.0)


class SimArmConfig(BaseModel):
    """The simulated arm: a sim.World plus hobby-servo limits for wrist and gripper."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    background: str = "bg0"
    permutation: tuple[int, int, int, int] = (0, 1, 2, 3)
    undefined: bool = False
    width: int = Field(default=224, gt=0, le=1024)
    height: int = Field(default=224, gt=0, le=1024)
    fps: float = Field(default=30.0, gt=0.0, le=240.0)
    wrist_speed_deg_s: float = Field(default=180.0, gt=0.0, le=2000.0)
    gripper_time_s: float = Field(default=0.3, gt=0.0, le=5.0)
    settle_deg: float = Field(default=1.0, gt=0.0, le=10.0)
    max_step_s: float = Field(default=0.1, gt=0.0, le=1.0)
    lighting: float = Field(
        default=1.0, ge=0.0, le=4.0, description="scale of the background's light intensities"
    )
    corruptions: tuple[str, ...] = Field(
        default=(),
        description="camera corruptions applied to every frame, in order, as NAME:SEVERITY "
        "(sim.corruptions, e.g. jpeg:3): a camera the shipped models never saw",
    )

    @model_validator(mode="after")
    def _check_corruptions(self) -> SimArmConfig:
        parse_corruptions(self.corruptions)
        return self


def parse_corruptions(items: tuple[str, ...] | list[str]) -> list[tuple[str, int]]:
    """``("jpeg:3", "gamma:2")`` as (name, severity) pairs; ValueError naming a bad one."""
    out: list[tuple[str, int]] = []
    if not items:
        return out
    from sim.corruptions import CORRUPTIONS, SEVERITIES

    for item in items:
        name, sep, sev = str(item).partition(":")
        if not sep or name not in CORRUPTIONS or not sev.isdigit() or int(sev) not in SEVERITIES:
            raise ValueError(
                f"corruption {item!r} is not NAME:SEVERITY with NAME one of "
                f"{', '.join(CORRUPTIONS)} and SEVERITY {SEVERITIES[0]}..{SEVERITIES[-1]}"
            )
        out.append((name, int(sev)))
    return out
