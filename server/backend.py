"""The seam between the web layer and the running console: what the routes need.

Implemented by :class:`server.runtime.console.Console` (loop in this process),
:class:`server.runtime.loop_process.LoopProcess` (loop in its own process) and small fakes in
tests. The routes depend on this module, never on ``server.app``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Sequence
from typing import Any, Protocol

from server.runtime.telemetry import Snapshot, TelemetryHub
from server.wire.protocol import (
    PROTOCOL_VERSION,
    AnyControl,
    ControlAck,
    Health,
    HelloMessage,
    Settings,
    SettingsUpdate,
    TargetInfo,
    ViewPreset,
)

log = logging.getLogger(__name__)

#: The refusal of a control message during an emergency stop (every backend says it).
ESTOP_REFUSAL = "emergency stop is on: re-arm before moving the arm"


def refused_during_estop(msg: AnyControl) -> bool:
    """Key presses and demo reaches wait for the re-arm; key releases, heartbeats,
    release_all, stop_run and the emergency stop and re-arm themselves go through."""
    return msg.type in ("keydown", "select_target", "scripted_run")


class ConsoleBackend(Protocol):
    """What the routes need from the running console."""

    @property
    def hub(self) -> TelemetryHub[Snapshot]: ...

    def hello(self) -> HelloMessage: ...

    def get_settings(self) -> Settings: ...

    async def update_settings(self, update: SettingsUpdate) -> Settings:
        """Apply ``update`` atomically; raise ``core.errors.UserError`` (nothing changed)
        when it cannot be applied, e.g. the requested model is not installed."""
        ...

    def health(self) -> Health: ...

    def control(
        self, msg: AnyControl, *, source: str | None = "", at: float | None = None
    ) -> ControlAck:
        """Forward one operator message to the loop; cheap, never blocks. ``source``
        names the control connection it came from (``None``: every connection). ``at``:
        when the web process received it (``time.monotonic()``; ``None``: now), so the
        loop's deadman counts its timeout from there."""
        ...


def hello_message(
    *,
    class_names: Sequence[str],
    targets: Sequence[TargetInfo],
    settings: Settings,
    rate_hz: float,
    viser_url: str | None,
    viser_port: int | None,
    views: Iterable[Any],
) -> HelloMessage:
    """The ``hello`` every backend sends first: the 3-D views' ``camera_presets``
    (name → (position, look_at)) become the page's view presets."""
    return HelloMessage(
        type="hello",
        protocol_version=PROTOCOL_VERSION,
        class_names=list(class_names),
        targets=list(targets),
        settings=settings,
        rate_hz=rate_hz,
        viser_url=viser_url,
        viser_port=viser_port,
        camera=True,
        view_presets=[
            ViewPreset(name=name, position=list(pos), look_at=list(at))
            for v in views
            for name, (pos, at) in getattr(v, "camera_presets", {}).items()
        ],
    )


class Listeners:
    """The in-process observers of a backend (the study recorder, the MCAP recording).

    ``tick_listeners`` are called with each published snapshot (on the thread that
    publishes it), ``control_listeners`` with each operator message and
    ``input_listeners`` with the message and the connection it came from. They must not
    block; one that raises is logged and the others still run.
    """

    def __init__(self) -> None:
        self.tick_listeners: list[Callable[[Snapshot], None]] = []
        self.control_listeners: list[Callable[[AnyControl], None]] = []
        self.input_listeners: list[Callable[[AnyControl, str | None], None]] = []

    def notify_tick(self, snap: Snapshot) -> None:
        for listener in self.tick_listeners:
            try:
                listener(snap)
            except Exception:
                log.exception("tick listener %r failed", listener)

    def notify_control(self, msg: AnyControl, source: str | None) -> None:
        for listener in self.control_listeners:
            try:
                listener(msg)
            except Exception:
                log.exception("control listener %r failed", listener)
        for in_listener in self.input_listeners:
            try:
                in_listener(msg, source)
            except Exception:
                log.exception("input listener %r failed", in_listener)
