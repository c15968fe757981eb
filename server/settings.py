"""Console configuration: defaults < config file < ``GRASP_*`` environment < CLI flags.

This is the one configuration of the console: the server, the operator settings and,
nested under ``devices``, the camera and servos (:class:`~server.control.devices.DevicesConfig`).
The config file is TOML or JSON with the same keys as :class:`ConsoleConfig`, e.g.::

    host = "127.0.0.1"
    port = 8000
    threshold = 0.6
    [devices]
    kind = "real"
    grasp_angles = { 0 = 0.0, 1 = 45.0, 2 = 90.0 }
    [devices.camera]
    source = 0
    [devices.maestro]
    port = "/dev/ttyACM0"

``devices = "real"`` is short for ``[devices] kind = "real"``. Environment variables use
the prefix ``GRASP_`` and ``__`` for nesting (``GRASP_PORT=9000``,
``GRASP_DEVICES__KIND=real``, ``GRASP_DEVICES__MAESTRO__PORT=/dev/ttyACM1``).
docs/console.md lists every setting.
"""

from __future__ import annotations

import ipaddress
import json
import tomllib
from collections.abc import Mapping
from contextvars import ContextVar
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator
from pydantic.fields import FieldInfo
from pydantic_settings import (
    BaseSettings,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from core.errors import UserError
from server.control.devices import DevicesConfig
from server.serving.limits import (
    BODY_TIMEOUT_S,
    HEADER_TIMEOUT_S,
    MAX_CONNECTIONS,
    MAX_CONNECTIONS_PER_CLIENT,
    ServerLimits,
    check_proxy_addresses,
)
from server.wire.protocol import Settings as WireSettings
from server.wire.vocabulary import (
    DWELL_FRAMES,
    HEARTBEAT_TIMEOUT_S,
    HYSTERESIS,
    MANUAL_RATE_DEG_S,
    SUSPEND_S,
    THRESHOLD,
    Mode,
    ModelName,
)

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CHECKPOINTS = ROOT / "models" / "checkpoints"
DEFAULT_WEB_DIST = ROOT / "web" / "dist"
DEFAULT_DATABASE = ROOT / "data" / "console.db"
DEFAULT_DATABASE_URL = f"sqlite:///{DEFAULT_DATABASE}"
DEFAULT_RECORDINGS = ROOT / "data" / "recordings"
DEFAULT_RUNS = ROOT / "runs"

_config_file: ContextVar[dict[str, Any] | None] = ContextVar("_config_file", default=None)


class _FileSource(PydanticBaseSettingsSource):
    """Values read from the ``--config`` file (lower priority than the environment)."""

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        data = _config_file.get() or {}
        return data.get(field_name), field_name, False

    def __call__(self) -> dict[str, Any]:
        data = _config_file.get() or {}
        return {k: v for k, v in data.items() if k in self.settings_cls.model_fields}


class ConsoleConfig(BaseSettings):
    """Everything ``grasp serve`` needs. Binds 127.0.0.1 unless told otherwise."""

    model_config = SettingsConfigDict(
        env_prefix="GRASP_", env_nested_delimiter="__", extra="forbid", frozen=True
    )

    host: str = Field("127.0.0.1", description="interface to bind; 0.0.0.0 exposes the console")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port (0 = any free port)")
    viser_port: int = Field(8080, ge=0, le=65535, description="3-D view port (0 = any free)")
    viser: bool = Field(True, description="run the Viser 3-D view")
    loop_process: bool = Field(
        True, description="run the control loop in its own process (docs/console.md)"
    )
    loop_nice: int = Field(
        -5, ge=-20, le=19, description="niceness change of the loop process (needs privilege)"
    )
    devices: DevicesConfig = Field(
        DevicesConfig(),
        description="camera and servos, simulated or real (server/control/devices.py)",
    )
    model: ModelName = Field("bmlp", description="recognizer the loop runs (a shipped model)")
    checkpoints: Path = Field(DEFAULT_CHECKPOINTS, description="folder of trained models")
    backbone_runtime: Literal["auto", "onnx", "onnx-int8", "torch"] = Field(
        "auto",
        description="how the backbone runs: auto (ONNX fp32), onnx-int8 (docs/backbone.md)",
    )
    threshold: float = THRESHOLD.field(0.5, description="θ: autonomy acts when p̂ ≥ θ")
    mode: Mode = Field("shared", description="shared control, or manual (autonomy off)")
    suspend_s: float = SUSPEND_S.field(3.0, description="autonomy pause after a manual command")
    manual_rate_deg_s: float = MANUAL_RATE_DEG_S.field(
        60.0, description="wrist speed while an arrow key is held"
    )
    heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S.field(
        0.25, description="held keys are released when a controller is silent this long"
    )
    hysteresis: float = HYSTERESIS.field(0.0, description="autonomy: keep acting to θ − h")
    dwell_frames: int = DWELL_FRAMES.field(1, description="autonomy: frames ≥ θ before acting")
    rate_hz: float = Field(30.0, gt=0.0, le=240.0, description="control-loop rate")
    max_frame_age_s: float = Field(0.2, gt=0.0, le=5.0, description="older frames block autonomy")
    camera_hz: float = Field(15.0, gt=0.0, le=60.0, description="JPEG stream rate cap")
    jpeg_quality: int = Field(80, ge=10, le=100, description="JPEG quality of the camera stream")
    viser_hz: float = Field(20.0, gt=0.0, le=60.0, description="3-D view update rate cap")
    health_min_rate_fraction: float = Field(
        0.9, ge=0.0, le=1.0, description="health warns below this fraction of rate_hz"
    )
    health_max_overrun_fraction: float = Field(
        0.1, ge=0.0, le=1.0, description="health warns when more recent ticks overran"
    )
    health_min_camera_hz: float = Field(
        10.0, ge=0.0, le=240.0, description="health warns below this many new frames/s"
    )
    web_dist: Path = Field(DEFAULT_WEB_DIST, description="built web client served at /")
    database_url: str = Field(
        DEFAULT_DATABASE_URL,
        description="SQLAlchemy URL of the console database (users, audit log, study)",
    )
    ssl_certfile: Path | None = Field(None, description="TLS certificate (PEM) for HTTPS")
    ssl_keyfile: Path | None = Field(None, description="TLS private key (PEM) for HTTPS")
    insecure_remote: bool = Field(
        False, description="allow a non-loopback bind without TLS (passwords in clear text)"
    )
    forwarded_allow_ips: Annotated[list[str], NoDecode] = Field(
        [],
        description="reverse proxies (IPs or networks) whose X-Forwarded-For/-Proto are "
        "trusted; empty: none, the client address is the TCP peer (docs/security.md)",
    )
    header_timeout_s: float = Field(
        HEADER_TIMEOUT_S, gt=0.0, le=300.0, description="a client's time to send request headers"
    )
    body_timeout_s: float = Field(
        BODY_TIMEOUT_S, gt=0.0, le=300.0, description="a client's time to send a request body"
    )
    max_connections: int = Field(
        MAX_CONNECTIONS, ge=1, le=100_000, description="open connections; more get 503"
    )
    max_connections_per_client: int = Field(
        MAX_CONNECTIONS_PER_CLIENT,
        ge=1,
        le=100_000,
        description="open connections from one address (trusted proxies excepted)",
    )
    lease_absent_release_s: float = Field(
        30.0,
        ge=0.0,
        le=86_400.0,
        description="release the control lease when its holder has had no control "
        "connection this long (0: never)",
    )
    runs_dir: Path = Field(
        DEFAULT_RUNS,
        description="folder of run folders (grasp adapt, grasp train) the console's model "
        "picker lists and can switch to",
    )
    recordings_dir: Path = Field(
        DEFAULT_RECORDINGS, description="MCAP recordings: every study session, free runs"
    )
    record: bool = Field(False, description="record free runs too (docs/recording.md)")
    record_camera: Literal["jpeg", "png"] = Field(
        "jpeg", description="camera frames in recordings: JPEG, or lossless PNG (exact replay)"
    )
    seed: int = Field(0, ge=0, description="seed of the MC-dropout masks and the demo reaches")

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # Flags (init kwargs) > environment > config file > defaults.
        return (init_settings, env_settings, _FileSource(settings_cls))

    @model_validator(mode="after")
    def _refuse_insecure_remote(self) -> ConsoleConfig:
        if (self.ssl_certfile is None) != (self.ssl_keyfile is None):
            raise ValueError("give both ssl_certfile and ssl_keyfile for TLS, or neither")
        if self.ssl_certfile is None and not self.insecure_remote and not is_loopback(self.host):
            raise ValueError(
                f"host {self.host} is reachable from other machines and TLS is off: pass "
                "--ssl-certfile/--ssl-keyfile, or --insecure-remote on a trusted network"
            )
        return self

    @field_validator("forwarded_allow_ips", mode="before")
    @classmethod
    def _split_proxies(cls, v: Any) -> Any:
        # "10.0.0.5,10.0.0.6" (a flag, GRASP_FORWARDED_ALLOW_IPS) or a JSON/TOML list
        if isinstance(v, str):
            v = v.strip()
            return json.loads(v) if v.startswith("[") else [p for p in v.split(",") if p.strip()]
        return v

    @field_validator("forwarded_allow_ips")
    @classmethod
    def _check_proxies(cls, v: list[str]) -> list[str]:
        return list(check_proxy_addresses(v))

    @property
    def tls(self) -> bool:
        return self.ssl_certfile is not None

    def server_limits(self) -> ServerLimits:
        """What the web server enforces on its clients (:mod:`server.serving`)."""
        return ServerLimits(
            header_timeout_s=self.header_timeout_s,
            body_timeout_s=self.body_timeout_s,
            max_connections=self.max_connections,
            max_connections_per_client=self.max_connections_per_client,
            forwarded_allow_ips=tuple(self.forwarded_allow_ips),
        )

    def wire_settings(self) -> WireSettings:
        return WireSettings(
            threshold=self.threshold,
            mode=self.mode,
            suspend_s=self.suspend_s,
            model=self.model,
            hysteresis=self.hysteresis,
            dwell_frames=self.dwell_frames,
        )


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1)."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def read_config_file(path: Path) -> dict[str, Any]:
    """The key/value table of a TOML or JSON config file; ``UserError`` when unreadable."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"config file {path} not found; check the --config path") from None
    except OSError as e:
        raise UserError(f"cannot read config file {path}: {e.strerror}") from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(raw)
        else:
            data = tomllib.loads(raw.decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as e:
        raise UserError(f"config file {path} is not valid TOML/JSON: {e}") from None
    if not isinstance(data, dict):
        raise UserError(f"config file {path} must hold a table of settings")
    return data


#: Device tables that used to sit at the top level of the config file.
_MOVED_UNDER_DEVICES = ("camera", "maestro", "sim", "grasp_angles")


def _kind_as_table(data: dict[str, Any]) -> dict[str, Any]:
    """``devices = "real"`` as ``{"devices": {"kind": "real"}}``, so that it merges with
    device settings from the other sources instead of replacing them."""
    if isinstance(data.get("devices"), str):
        return {**data, "devices": {"kind": data["devices"]}}
    return data


def load_config(
    path: Path | None = None, overrides: Mapping[str, Any] | None = None
) -> ConsoleConfig:
    """Build the config from defaults, ``path``, the environment and ``overrides``
    (CLI flags; ``None`` values are ignored). Invalid values raise ``UserError``."""
    data = read_config_file(path) if path is not None else None
    if data is not None:
        unknown = sorted(set(data) - set(ConsoleConfig.model_fields))
        if unknown:
            moved = [k for k in unknown if k in _MOVED_UNDER_DEVICES]
            hint = (
                f"; {', '.join(moved)} now go(es) under [devices] (e.g. [devices.{moved[0]}])"
                if moved
                else ""
            )
            raise UserError(f"config file {path}: unknown setting(s) {', '.join(unknown)}{hint}")
        data = _kind_as_table(data)
    flags = _kind_as_table({k: v for k, v in (overrides or {}).items() if v is not None})
    token = _config_file.set(data)
    try:
        return ConsoleConfig(**flags)
    except ValidationError as e:
        first = e.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "config"
        raise UserError(
            f"invalid setting {where}: {first['msg']} (from flags, GRASP_* environment or "
            f"{path or 'defaults'})"
        ) from None
    finally:
        _config_file.reset(token)
