"""Records the running console into the study session: the bridge between the
control loop and :class:`server.study.service.StudyService`.

:class:`ConsoleRecorder` is attached to a :class:`server.runtime.console.Console` through its
``tick_listeners`` (loop thread) and ``control_listeners`` (web-server thread). It turns
ticks into events and hands them to :meth:`StudyService.record`, which only queues
(the writer thread commits), so the loop is never blocked. While no session runs
nothing is recorded.

Events (``kind`` → ``data``):

- ``manual``: every operator key event — ``{"type": "keydown"|"keyup", "key": …}``
  (heartbeats are not recorded; ``release_all`` is);
- ``autonomous``: the wrist control unit started an autonomous rotation —
  ``{"target", "angle_deg", "p"}`` (on each transition into ``active`` or to a new
  target);
- ``estimate``: estimate summary, throttled to ``estimate_hz`` (5 Hz) —
  ``{"target", "p", "entropy", "mi", "du", "probs"}``;
- ``wrist``: the wrist/gripper trace at the same rate — ``{"cmd_deg", "arm_deg",
  "gripper_closed", "autonomy"}``;
- ``settings``: θ and mode at the session start and on every change —
  ``{"threshold", "mode"}``;
- ``loop``: the control loop stopped or runs again (a loop process that died and was
  restarted) — ``{"state": "down", "reason"}`` and ``{"state": "up", "reason", "gap_s",
  "restarts"}``: nothing was controlled or recorded between the two. The session's
  MCAP recording gets the same events on ``/study``.
"""

from __future__ import annotations

import logging
from typing import Any, Protocol

from server.runtime.telemetry import Snapshot
from server.study.service import StudyService
from server.wire.protocol import AnyControl

log = logging.getLogger(__name__)


class _Listenable(Protocol):
    tick_listeners: list[Any]
    control_listeners: list[Any]


def _f(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if x == x and abs(x) != float("inf") else None


class ConsoleRecorder:
    """Feeds console ticks and operator input into the running study session."""

    def __init__(self, service: StudyService, *, estimate_hz: float = 5.0) -> None:
        if not estimate_hz > 0:
            raise ValueError("estimate_hz must be positive")
        self.service = service
        self.period_s = 1.0 / float(estimate_hz)
        self._last_trace: float | None = None
        self._settings: tuple[float, str] | None = None
        self._autonomy: tuple[str, int | None] | None = None
        self._session: int | None = None
        self._console: _Listenable | None = None

    def attach(self, console: _Listenable) -> None:
        console.tick_listeners.append(self.on_tick)
        console.control_listeners.append(self.on_control)
        loop = getattr(console, "loop_listeners", None)
        if loop is not None:  # a loop in its own process, which can die and restart
            loop.append(self.on_loop)
        self._console = console

    def detach(self) -> None:
        c = self._console
        if c is not None:
            if self.on_tick in c.tick_listeners:
                c.tick_listeners.remove(self.on_tick)
            if self.on_control in c.control_listeners:
                c.control_listeners.remove(self.on_control)
            loop = getattr(c, "loop_listeners", None)
            if loop is not None and self.on_loop in loop:
                loop.remove(self.on_loop)
            self._console = None

    # -- the loop process's supervisor -------------------------------------------------
    def on_loop(self, event: str, data: dict[str, Any]) -> None:
        """The control loop went ``down`` or is ``up`` again: the gap goes on record."""
        self.service.record("loop", {"state": event, **data})
        if event == "up":
            self._settings = None  # the new loop's settings go on record afresh
            self._autonomy = None

    # -- web-server thread -------------------------------------------------------------
    def on_control(self, msg: AnyControl) -> None:
        if msg.type in ("keydown", "keyup"):
            self.service.record("manual", {"type": msg.type, "key": getattr(msg, "key", None)})
        elif msg.type == "release_all":
            self.service.record("manual", {"type": "release_all", "key": None})

    # -- loop thread ---------------------------------------------------------------------
    def on_tick(self, snap: Snapshot) -> None:
        sid = self.service.running_session_id
        if sid is None:
            self._session = None
            return
        if sid != self._session:  # a new (or resumed) session: record everything afresh
            self._session = sid
            self._last_trace = None
            self._settings = None
            self._autonomy = None
        tick = snap.tick
        settings = (float(snap.threshold), str(snap.mode))
        if settings != self._settings:
            self._settings = settings
            self.service.record("settings", {"threshold": settings[0], "mode": settings[1]})
        state = str(getattr(tick.autonomy.state, "value", tick.autonomy.state))
        est = tick.estimate
        target = None if est is None else int(est.target)
        key = (state, target if state == "active" else None)
        if key != self._autonomy:
            if state == "active":
                self.service.record(
                    "autonomous",
                    {
                        "target": target,
                        "angle_deg": _f(tick.command.wrist_deg),
                        "p": None if est is None else _f(est.p_calibrated),
                    },
                )
            self._autonomy = key
        now = float(tick.t)
        if self._last_trace is not None and now - self._last_trace < self.period_s:
            return
        self._last_trace = now
        if est is not None:
            self.service.record(
                "estimate",
                {
                    "target": target,
                    "p": _f(est.p_calibrated),
                    "entropy": _f(est.entropy),
                    "mi": _f(est.mutual_info),
                    "du": _f(est.data_uncertainty),
                    "probs": [_f(p) for p in est.probs],
                },
            )
        arm_deg = getattr(tick.arm, "wrist_deg", None)
        self.service.record(
            "wrist",
            {
                "cmd_deg": _f(tick.command.wrist_deg),
                "arm_deg": _f(arm_deg),
                "gripper_closed": bool(tick.command.gripper_closed),
                "autonomy": state,
            },
        )
