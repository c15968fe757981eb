"""The console's wire protocol: every message between the server and the browser.

This module is the single source of truth. ``server/wire/tsgen.py`` generates the web
client's TypeScript types (``web/src/generated/protocol.ts``) from these models and
``python -m server.wire.tsgen --check`` fails when the committed file has drifted.
``docs/protocol.md`` documents each message.

Directions:

* server → client, ``/ws/telemetry`` (JSON text): one :class:`HelloMessage` on connect,
  then :class:`TelemetryMessage` at the control-loop rate (coalesced per client). A
  client that opens it with ``?window=N`` gets flow control: at most N telemetry messages
  it has not yet answered with a :class:`TelemetryCredit` (client → server), each the
  newest when sent, so a busy client never has a backlog of stale state queued.
* client → server, ``/ws/control`` (JSON text): :data:`ControlMessage` (a union
  discriminated by ``type``); the server answers each with a :class:`ControlAck`.
* ``/ws/camera``: binary messages, each one JPEG image (no JSON).
* REST: ``GET /api/health`` → :class:`Health`; ``GET /api/settings`` → :class:`Settings`;
  ``PUT /api/settings`` with :class:`SettingsUpdate` → :class:`Settings`.

Times are seconds on the server's monotonic clock (the clock the camera stamps frames
with); they are comparable with each other, not with the browser's clock.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from server.wire.vocabulary import (
    DWELL_FRAMES,
    HYSTERESIS,
    SUSPEND_S,
    THRESHOLD,
    AutonomyStateName,
    Key,
    Mode,
    ModelName,
)

#: Bumped when a change breaks a client or server of the previous version (a field removed
#: or renamed, a meaning changed); additions a peer may ignore (an optional field, a
#: message a client opts into) keep it.
PROTOCOL_VERSION = 1


class _Wire(BaseModel):
    """Base of every wire model: unknown fields are rejected, nothing is coerced silently."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class _Input(_Wire):
    """Base of every message a client sends: strict types (``true`` is not 1.0, ``"0.5"``
    is not a number) and finite numbers only (NaN, ±Infinity and 1e400 are refused)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


#: Strict range checks of input models, with the range in the message (server.wire.vocabulary).
Threshold = Annotated[float, THRESHOLD.validator()]
SuspendS = Annotated[float, SUSPEND_S.validator()]
Hysteresis = Annotated[float, HYSTERESIS.validator()]

#: Upper bound of every integer a client sends (ids, seeds, targets): SQLite's INTEGER.
MAX_INT = 2**63 - 1

#: Longest explicit target list of a scripted run (as many as ``count`` allows).
MAX_RUN_LENGTH = 100

#: Largest ``/ws/control`` text message accepted (bytes of UTF-8).
MAX_CONTROL_MESSAGE = 16 * 1024


# --------------------------------------------------------------------------- telemetry


class Autonomy(_Wire):
    """What the wrist control unit is doing about autonomous wrist motion.

    ``active``: rotating (or rotated) to the predicted target's grasp angle;
    ``holding``: calibrated probability below θ (or manual mode), the wrist keeps its
    position; ``suspended``: a manual wrist command paused autonomy until
    ``suspended_until``; ``blocked``: a fail-safe forbids autonomous motion (stale frames,
    unhealthy servo bus); ``reason`` says which.
    """

    state: AutonomyStateName
    suspended_until: float | None = Field(description="server time when suspension ends")
    reason: str | None
    estop: bool = Field(
        default=False, description="emergency stop on: nothing moves until a rearm message"
    )


class Wrist(_Wire):
    """Wrist angles in degrees (0 = gravity direction, range −90…90)."""

    commanded_deg: float = Field(description="what the control unit asked for")
    sent_deg: float = Field(description="what the servo bus actually sent (after clamping)")
    actual_deg: float = Field(description="measured / estimated position")


class Gripper(_Wire):
    commanded_closed: bool
    actual_closed: bool


class Reach(_Wire):
    """The simulated user's reach (demo) — ``active`` False with real devices."""

    active: bool
    target: int | None = Field(description="index of the object being reached for")
    target_name: str | None
    run_position: int | None = Field(description="0-based position within a scripted run")
    run_length: int | None = Field(description="number of reaches in the scripted run")


#: No reach under way: real devices, or the simulated user at rest.
NO_REACH = Reach(active=False, target=None, target_name=None, run_position=None, run_length=None)


class TelemetryMessage(_Wire):
    """One control-loop tick, as sent on ``/ws/telemetry``.

    Recognition fields are ``null`` until the recognizer has produced an estimate.
    ``probs`` is aligned with ``class_names``.
    """

    type: Literal["telemetry"]
    seq: int = Field(description="telemetry sequence number; gaps mean this client skipped")
    tick: int = Field(description="control-loop tick index")
    t: float = Field(description="server time of the tick")
    frame_id: int | None
    frame_t: float | None = Field(description="capture time of the frame")
    frame_age_s: float | None
    class_names: list[str]
    probs: list[float] | None
    target: int | None = Field(description="predicted target index")
    target_name: str | None
    entropy: float | None = Field(description="predictive entropy, eq. (8)")
    mutual_info: float | None = Field(description="mutual information, eq. (9)")
    data_uncertainty: float | None = Field(description="mean aleatoric variance")
    p_calibrated: float | None = Field(description="calibrated probability that target is right")
    model: str | None
    threshold: float = Field(description="θ: autonomy acts when p_calibrated ≥ θ")
    mode: Mode
    autonomy: Autonomy
    wrist: Wrist
    gripper: Gripper
    latency_ms: dict[str, float] = Field(
        description="per-stage times of this tick: loop sections and recognizer stages"
    )
    overruns: int = Field(description="ticks that overran their period since start")
    faults: list[str] = Field(description="active device faults, empty when healthy")
    devices_healthy: bool
    reach: Reach


class TargetInfo(_Wire):
    """One graspable object the operator can pick (number key = ``index + 1``)."""

    index: int
    name: str
    grasp_angle_deg: float


class ViewPreset(_Wire):
    """A camera viewpoint of the 3-D view (world metres, z up)."""

    name: str
    position: list[float] = Field(min_length=3, max_length=3)
    look_at: list[float] = Field(min_length=3, max_length=3)


class HelloMessage(_Wire):
    """First message on ``/ws/telemetry``: what the client needs before the first tick."""

    type: Literal["hello"]
    protocol_version: int
    class_names: list[str]
    targets: list[TargetInfo]
    settings: Settings
    rate_hz: float = Field(description="nominal control-loop rate")
    viser_url: str | None = Field(description="URL of the 3-D view, null when not running")
    viser_port: int | None = Field(
        default=None,
        description="port of the 3-D view: with the page's own host name it gives a URL "
        "that also works from other machines",
    )
    camera: bool = Field(description="whether /ws/camera serves frames")
    view_presets: list[ViewPreset] = Field(
        default_factory=list,
        description="camera viewpoints of the 3-D view, the default first",
    )
    replay: str | None = Field(
        default=None,
        description="set when the console plays back a recording (grasp replay --serve): "
        "what is played, e.g. 'session-3.mcap at 2×'; null for a live run",
    )
    telemetry_window: int | None = Field(
        default=None,
        description="flow control in force on this socket: at most this many telemetry "
        "messages not yet answered by a credit message (the ?window=N the client opened it "
        "with); null: every tick is pushed (coalesced only when the socket is slow)",
    )


#: Query parameter of ``/ws/telemetry`` that turns on flow control, and its largest value.
TELEMETRY_WINDOW_PARAM = "window"
MAX_TELEMETRY_WINDOW = 8


class TelemetryCredit(_Input):
    """Client → server on ``/ws/telemetry`` opened with ``?window=N``: the client has
    handled ``n`` telemetry messages and can take as many more. The server never has more
    than N telemetry messages unanswered; while it has, it sends nothing and, when credit
    comes back, sends the newest tick (``seq`` jumps over the ones skipped)."""

    type: Literal["credit"]
    n: int = Field(default=1, ge=1, le=MAX_TELEMETRY_WINDOW)


# --------------------------------------------------------------------------- control


class KeyDown(_Input):
    """A key went down. Clients must not send auto-repeats (the server ignores them)."""

    type: Literal["keydown"]
    key: Key


class KeyUp(_Input):
    type: Literal["keyup"]
    key: Key


class Heartbeat(_Input):
    """Sent by the operator page at least every 100 ms while any key is held; when
    heartbeats stop, the server releases held keys (fail-safe)."""

    type: Literal["heartbeat"]


class ReleaseAll(_Input):
    """Release every held key (e.g. the window lost focus)."""

    type: Literal["release_all"]


class SelectTarget(_Input):
    """Demo: the simulated user reaches for object ``target``."""

    type: Literal["select_target"]
    target: int = Field(ge=0, le=MAX_INT)


class ScriptedRun(_Input):
    """Demo: a sequence of reaches. ``targets`` null ⇒ the server picks
    ``count`` targets (seeded by ``seed``)."""

    type: Literal["scripted_run"]
    targets: list[Annotated[int, Field(ge=0, le=MAX_INT)]] | None = Field(
        default=None, max_length=MAX_RUN_LENGTH
    )
    count: int = Field(default=6, ge=1, le=MAX_RUN_LENGTH)
    seed: int = Field(default=0, ge=0, le=MAX_INT)


class StopRun(_Input):
    """Demo: stop the current reach or scripted run."""

    type: Literal["stop_run"]


class EmergencyStop(_Wire):
    """Stop all motion now: keys released, the wrist held where it is, demo reaches
    stopped, keys and autonomy refused until :class:`Rearm`. Accepted from any user who
    may control, with or without the control lease."""

    type: Literal["estop"]


class Rearm(_Wire):
    """End an emergency stop: manual keys work again and autonomy may act."""

    type: Literal["rearm"]


AnyControl = (
    KeyDown
    | KeyUp
    | Heartbeat
    | ReleaseAll
    | SelectTarget
    | ScriptedRun
    | StopRun
    | EmergencyStop
    | Rearm
)

ControlMessage = Annotated[AnyControl, Field(discriminator="type")]
"""Any message a client may send on ``/ws/control``."""

CONTROL_ADAPTER: TypeAdapter[AnyControl] = TypeAdapter(ControlMessage)


class ControlAck(_Wire):
    """The server's answer to each control message: ``ok`` False with ``error`` saying
    what was wrong (the message was ignored)."""

    type: Literal["ack"]
    ok: bool
    for_type: str | None = Field(description="type of the message answered")
    error: str | None
    released: list[Key] = Field(
        default_factory=list,
        description="keys the server released for this connection since its previous ack "
        "because no input arrived within the heartbeat timeout (the fail-safe); a client "
        "whose key is still down should say so and send keydown again",
    )


# --------------------------------------------------------------------------- REST


class Settings(_Wire):
    """The operator-adjustable settings (``GET``/``PUT /api/settings``)."""

    threshold: float = THRESHOLD.field(description="θ; 1 = pure manual control")
    mode: Mode
    suspend_s: float = SUSPEND_S.field(description="autonomy pause after manual input")
    model: ModelName
    hysteresis: float = HYSTERESIS.field(
        0.0,
        description="while acting on a target, keep acting until p < θ − hysteresis "
        "(0: the paper's rule)",
    )
    dwell_frames: int = DWELL_FRAMES.field(
        1,
        description="consecutive frames with p ≥ θ before acting on a target (1: the paper's rule)",
    )


class SettingsUpdate(_Input):
    """A partial change: omitted fields keep their value. Invalid values are rejected
    as a whole (HTTP 422, saying the allowed range) and nothing changes: out-of-range
    numbers are refused, never clamped."""

    threshold: Threshold | None = Field(default=None, json_schema_extra=THRESHOLD.schema())
    mode: Mode | None = None
    suspend_s: SuspendS | None = Field(default=None, json_schema_extra=SUSPEND_S.schema())
    model: ModelName | None = None
    hysteresis: Hysteresis | None = Field(default=None, json_schema_extra=HYSTERESIS.schema())
    dwell_frames: int | None = DWELL_FRAMES.field(None)


class Health(_Wire):
    """``GET /api/health``."""

    status: Literal["ok", "degraded", "starting"]
    protocol_version: int
    uptime_s: float
    loop_rate_hz: float = Field(description="measured control-loop rate")
    target_rate_hz: float
    ticks: int
    overruns: int
    devices_healthy: bool
    faults: list[str]
    devices: Literal["sim", "real"]
    model: str | None
    telemetry_clients: int
    camera_clients: int
    camera_rate_hz: float | None = Field(
        default=None, description="new camera frames per second (recent ticks)"
    )
    warnings: list[str] = Field(
        default_factory=list,
        description="why status is degraded although the devices are healthy: loop rate, "
        "overruns or camera rate below their configured values",
    )


class ErrorMessage(_Wire):
    """Sent before the server closes a WebSocket because of a bad message; on
    ``/ws/telemetry`` also once when the control loop stops (the socket stays open and
    telemetry resumes when the loop runs again)."""

    type: Literal["error"]
    error: str


HelloMessage.model_rebuild()

#: Models exported to TypeScript, in output order.
WIRE_MODELS: tuple[type[BaseModel], ...] = (
    Autonomy,
    Wrist,
    Gripper,
    Reach,
    TelemetryMessage,
    TargetInfo,
    Settings,
    SettingsUpdate,
    ViewPreset,
    HelloMessage,
    TelemetryCredit,
    KeyDown,
    KeyUp,
    Heartbeat,
    ReleaseAll,
    SelectTarget,
    ScriptedRun,
    StopRun,
    EmergencyStop,
    Rearm,
    ControlAck,
    Health,
    ErrorMessage,
)

#: Literal type aliases exported to TypeScript.
WIRE_ALIASES: dict[str, Any] = {
    "Mode": Mode,
    "ModelName": ModelName,
    "AutonomyStateName": AutonomyStateName,
    "Key": Key,
}

#: Union type aliases exported to TypeScript: name → member models.
WIRE_UNIONS: dict[str, tuple[type[BaseModel], ...]] = {
    "ControlMessage": (
        KeyDown,
        KeyUp,
        Heartbeat,
        ReleaseAll,
        SelectTarget,
        ScriptedRun,
        StopRun,
        EmergencyStop,
        Rearm,
    ),
    "ServerMessage": (HelloMessage, TelemetryMessage, ErrorMessage),
    "ControlReply": (ControlAck, ErrorMessage),
}


def parse_control(text: str | bytes) -> AnyControl:
    """Parse one control message; raises ``pydantic.ValidationError`` when invalid."""
    return CONTROL_ADAPTER.validate_json(text)
