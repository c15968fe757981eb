"""The running console: devices, recognizer, wrist control unit, control loop, telemetry
hub and the 3-D view, started and stopped together; the web app serves it through the
:class:`~server.backend.ConsoleBackend` interface.

:class:`Console` is built from ready components (so tests can hand it small devices);
:func:`server.runtime.assembly.build_console` makes them from a
:class:`~server.settings.ConsoleConfig`. The control code it wires (loop, wrist control
unit, demo director, rates) lives in :mod:`server.control` and needs no HTTP.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from core.errors import UserError
from hardware.base import Camera, ServoBus
from models.inference.estimate import Recognizer
from server.backend import ESTOP_REFUSAL, Listeners, hello_message, refused_during_estop
from server.control.director import ReachArm, ReachDirector, TrajectoryFactory, human_reach
from server.control.loop import ControlLoop, Tick
from server.control.rates import LoopRates, RateLimits
from server.control.wrist import InputEvent, WristConfig, WristControlUnit
from server.runtime.telemetry import Snapshot, TelemetryHub, snapshot_hub
from server.settings import ConsoleConfig
from server.wire.protocol import (
    NO_REACH,
    PROTOCOL_VERSION,
    AnyControl,
    ControlAck,
    Health,
    HelloMessage,
    Key,
    KeyDown,
    KeyUp,
    ModelName,
    ScriptedRun,
    SelectTarget,
    Settings,
    SettingsUpdate,
    StopRun,
    TargetInfo,
)
from server.wire.vocabulary import MODEL_NAMES

log = logging.getLogger(__name__)

RecognizerLoader = Callable[[ModelName], Recognizer]
#: Loads the recognizer of a run folder, by its name under ``runs_dir``.
RunLoader = Callable[[str], Recognizer]


#: Where clients load the 3-D view: proxied by the web server (the same origin).
VISER_PATH = "/viser/"


# --------------------------------------------------------------------------- the console


class Console(Listeners):
    """Implements ``server.backend.ConsoleBackend`` over a real :class:`ControlLoop`."""

    def __init__(
        self,
        config: ConsoleConfig,
        *,
        camera: Camera,
        bus: ServoBus,
        recognizer: Recognizer | None,
        load_recognizer: RecognizerLoader,
        targets: Sequence[TargetInfo],
        arm: ReachArm | None = None,
        slot_of_target: Sequence[int] | None = None,
        trajectory: TrajectoryFactory = human_reach,
        clock: Callable[[], float] = time.monotonic,
        load_run: RunLoader | None = None,
    ) -> None:
        self.config = config
        self.targets = list(targets)
        self._load_recognizer = load_recognizer
        self._load_run = load_run
        #: The run folder (a name under ``config.runs_dir``) the recognizer comes from;
        #: None: the shipped model of ``settings.model``.
        self.run: str | None = None
        self._clock = clock
        self._started_at = clock()
        self._lock = threading.Lock()
        self._settings = config.wire_settings()
        self._model_lock = asyncio.Lock()
        self.recognizer = recognizer
        self.class_names = (
            tuple(recognizer.class_names)
            if recognizer is not None
            else tuple(t.name for t in self.targets)
        )
        self.unit = WristControlUnit(
            WristConfig(
                threshold=config.threshold,
                suspend_s=config.suspend_s,
                manual_rate_deg_s=config.manual_rate_deg_s,
                mode=config.mode,
                grasp_angles={t.index: t.grasp_angle_deg for t in self.targets},
                target_names={t.index: t.name for t in self.targets},
                heartbeat_timeout_s=config.heartbeat_timeout_s,
                hysteresis=config.hysteresis,
                dwell_frames=config.dwell_frames,
            )
        )
        self._hub: TelemetryHub[Snapshot] = snapshot_hub(
            camera_hz=config.camera_hz, jpeg_quality=config.jpeg_quality
        )
        self.loop = ControlLoop(
            camera,
            bus,
            recognizer,
            self.unit,
            rate_hz=config.rate_hz,
            clock=clock,
            on_tick=self._on_tick,
            stale_frame_s=config.max_frame_age_s,
        )
        self.director: ReachDirector | None = None
        if arm is not None:
            self.director = ReachDirector(
                arm,
                self.targets,
                slot_of_target=slot_of_target or list(range(len(self.targets))),
                on_reach_start=self.loop.request_reset,
                trajectory=trajectory,
                seed=config.seed,
            )
        # Keys the deadman released per connection, reported in that connection's next ack
        # (or, with released_in_acks False, taken by take_released: server.runtime.loop_process).
        self._released: dict[str, set[str]] = {}
        self.released_in_acks = True
        self.rates = LoopRates(
            RateLimits(
                rate_hz=config.rate_hz,
                min_rate_fraction=config.health_min_rate_fraction,
                max_overrun_fraction=config.health_max_overrun_fraction,
                min_camera_hz=config.health_min_camera_hz,
            )
        )
        # In-process observers: tick listeners run on the loop thread after each tick,
        # control and input listeners on the server thread for each control message.
        Listeners.__init__(self)
        self._estop = False  # set by an estop control message, cleared by rearm
        self.viser_url: str | None = None  # what clients load: VISER_PATH when running
        self.viser_port: int | None = None  # no separate port is exposed to clients
        self.viser_upstream: str | None = None  # viser's own address, loopback only
        self.viser_secret: str | None = None  # what the proxy shows viser (private_port)
        self._views: list[Any] = []

    # -- loop thread -------------------------------------------------------------------
    def _on_tick(self, tick: Tick) -> None:
        expired = self.unit.take_expired()  # the unit belongs to this (the loop) thread
        if expired:
            with self._lock:
                for e in expired:
                    keys = self._released.setdefault(e.source, set())
                    keys.update(k for k in e.keys if k in ("space", "left", "right"))
                if len(self._released) > 1000:  # connections that never asked again
                    self._released.clear()
        reach = self.director.poll() if self.director is not None else NO_REACH
        s = self._settings
        frame = None if tick.frame is None else (tick.frame.source, tick.frame.index)
        self.rates.record(tick.t, tick.overruns, frame)
        snap = Snapshot(
            tick=tick,
            class_names=self.class_names,
            threshold=s.threshold,
            mode=s.mode,
            reach=reach,
        )
        self._hub.publish(snap)
        self.notify_tick(snap)

    # -- lifecycle ---------------------------------------------------------------------
    def add_view(self, view: Any) -> None:
        """Something with ``start()``/``stop()`` started and stopped with the console
        (the Viser view); its ``url`` is advertised to clients."""
        self._views.append(view)

    def start(self, timeout: float = 60.0) -> None:
        for v in self._views:
            v.start()
            upstream = getattr(v, "url", None)
            if upstream is not None:
                # Clients see the view only through the console's origin, behind its
                # login (server/routes/viser_proxy.py); viser listens on loopback.
                self.viser_upstream = upstream.rstrip("/")
                self.viser_secret = getattr(v, "secret", None)
                self.viser_url = VISER_PATH
        self.loop.start()
        if not self.loop.wait_started(timeout):
            raise RuntimeError(f"control loop did not run its first cycle within {timeout} s")

    def stop(self) -> None:
        self.loop.stop()
        for v in reversed(self._views):
            try:
                v.stop()
            except Exception:
                log.exception("stopping %r failed", v)

    # -- ConsoleBackend ------------------------------------------------------------------
    @property
    def hub(self) -> TelemetryHub[Snapshot]:
        return self._hub

    def hello(self) -> HelloMessage:
        return hello_message(
            class_names=self.class_names,
            targets=self.targets,
            settings=self._settings,
            rate_hz=self.config.rate_hz,
            viser_url=self.viser_url,
            viser_port=self.viser_port,
            views=self._views,
        )

    def get_settings(self) -> Settings:
        return self._settings

    async def update_settings(self, update: SettingsUpdate) -> Settings:
        async with self._model_lock:  # one model switch at a time
            cur = self._settings
            new = Settings.model_validate(
                {**cur.model_dump(), **update.model_dump(exclude_none=True)}
            )
            recognizer = None
            if new.model != cur.model:
                # Load first: if this fails nothing has changed.
                recognizer = await asyncio.to_thread(self._load_recognizer, new.model)
                names = tuple(recognizer.class_names)
                if names != self.class_names:
                    raise UserError(
                        f"model {new.model} knows classes {names}, the console runs with "
                        f"{self.class_names}; install matching checkpoints"
                    )
            with self._lock:
                if new.threshold != cur.threshold:
                    self.unit.set_threshold(new.threshold)
                if new.mode != cur.mode:
                    self.unit.set_mode(new.mode)
                if new.suspend_s != cur.suspend_s:
                    self.unit.set_suspend_s(new.suspend_s)
                if new.hysteresis != cur.hysteresis:
                    self.unit.set_hysteresis(new.hysteresis)
                if new.dwell_frames != cur.dwell_frames:
                    self.unit.set_dwell_frames(new.dwell_frames)
                if recognizer is not None:
                    self.recognizer = recognizer
                    self.loop.recognizer = recognizer
                    self.loop.request_reset()
                    self.run = None  # the shipped model of the new kind
                self._settings = new
            log.info("settings: %s", new.model_dump())
            return new

    async def select_run(self, run: str | None) -> Settings:
        """Switch the recognizer to the run folder ``run`` under ``config.runs_dir`` (None:
        back to the shipped model of the current kind). The run is loaded first: when it
        cannot be (missing, another kind of head, other classes) nothing changes
        (``UserError``). ``settings.model`` becomes the run's head kind."""
        async with self._model_lock:
            cur = self._settings
            if run is None:
                recognizer = await asyncio.to_thread(self._load_recognizer, cur.model)
            else:
                if self._load_run is None:
                    raise UserError("this console cannot load run folders")
                recognizer = await asyncio.to_thread(self._load_run, run)
            names = tuple(recognizer.class_names)
            if names != self.class_names:
                raise UserError(
                    f"run {run} knows classes {names}, the console runs with "
                    f"{self.class_names}; adapt a run of the same classes"
                )
            kind = recognizer.model_name
            if kind not in MODEL_NAMES:
                raise UserError(f"run {run} is a {kind} head; the console runs bmlp or bgru")
            new = cur.model_copy(update={"model": kind})
            with self._lock:
                self.recognizer = recognizer
                self.loop.recognizer = recognizer
                self.loop.request_reset()
                self._settings = new
                self.run = run
            log.info("recognizer: %s (%s)", run or f"shipped {kind}", kind)
            return new

    def control(
        self, msg: AnyControl, *, source: str | None = "", at: float | None = None
    ) -> ControlAck:
        """``source`` names the connection (held keys and heartbeats are tracked per
        connection); ``None`` with ``release_all`` releases the keys of every one. ``at``:
        when the message arrived (monotonic clock), if earlier than now."""
        err: str | None = None
        self.notify_control(msg, source)
        if self._estop and refused_during_estop(msg):
            err = ESTOP_REFUSAL
        elif isinstance(msg, KeyDown | KeyUp):
            self.loop.submit(
                InputEvent(kind=msg.type, key=msg.key, t=self._clock(), source=source or ""),
                at=at,
            )
        elif msg.type == "heartbeat":
            self.loop.submit(
                InputEvent(kind="heartbeat", t=self._clock(), source=source or ""), at=at
            )
        elif msg.type == "release_all":
            self.loop.submit(InputEvent(kind="release_all", t=self._clock(), source=source), at=at)
        elif msg.type in ("estop", "rearm"):
            self._estop = msg.type == "estop"
            self.loop.submit(InputEvent(kind=msg.type, t=self._clock(), source=source or ""), at=at)
            if self._estop and self.director is not None:
                self.director.request(StopRun(type="stop_run"))
            log.warning("emergency stop %s", "ON" if self._estop else "released (re-armed)")
        elif isinstance(msg, SelectTarget | ScriptedRun | StopRun):
            if self.director is None:
                err = "reaches are simulated; start the console with --devices sim"
            else:
                err = self.director.request(msg)
        released: list[Key] = []
        if source and self.released_in_acks:
            with self._lock:
                got = self._released.pop(source, None)
            released = sorted(got) if got else []  # type: ignore[arg-type]
        return ControlAck(
            type="ack", ok=err is None, for_type=msg.type, error=err, released=released
        )

    def take_released(self) -> dict[str, set[str]]:
        """Every connection's keys the deadman released since the last call."""
        with self._lock:
            out, self._released = self._released, {}
        return out

    def health(self) -> Health:
        stats = self.loop.stats()
        last = self.loop.last_tick
        faults = list(last.faults) if last is not None else []
        healthy = (
            last is not None
            and bool(stats["camera"]["connected"])
            and bool(stats["bus"]["connected"])
            and bool(stats["bus"]["healthy"])
        )
        camera_hz = self.rates.camera_hz()
        warnings = self.rates.warnings(camera_hz)
        if last is None:
            status = "starting"
        elif healthy and not faults and not warnings:
            status = "ok"
        else:
            status = "degraded"
        return Health(
            status=status,  # type: ignore[arg-type]
            protocol_version=PROTOCOL_VERSION,
            uptime_s=self._clock() - self._started_at,
            loop_rate_hz=self.rates.loop_hz(),
            target_rate_hz=self.config.rate_hz,
            ticks=int(stats["cycles"]),
            overruns=int(stats["overruns"]),
            devices_healthy=healthy,
            faults=faults,
            devices=self.config.devices.kind,
            model=None if self.recognizer is None else self.recognizer.model_name,
            telemetry_clients=self._hub.telemetry_clients,
            camera_clients=self._hub.camera_clients,
            camera_rate_hz=camera_hz,
            warnings=warnings,
        )
