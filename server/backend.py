"""The seam between the web layer and the running console: what the routes need.

Implemented by :class:`server.console.Console` (loop in this process),
:class:`server.loop_process.LoopProcess` (loop in its own process) and small fakes in
tests. The routes depend on this module, never on ``server.app``.
"""

from __future__ import annotations

from typing import Protocol

from server.protocol import (
    AnyControl,
    ControlAck,
    Health,
    HelloMessage,
    Settings,
    SettingsUpdate,
)
from server.telemetry import Snapshot, TelemetryHub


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

    def control(self, msg: AnyControl, *, source: str | None = "") -> ControlAck:
        """Forward one operator message to the loop; cheap, never blocks. ``source``
        names the control connection it came from (``None``: every connection)."""
        ...
