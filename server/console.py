"""The running console: devices, recognizer, wrist control unit, control loop, telemetry
hub, the 3-D view and the web app, started and stopped together.

:class:`Console` is built from ready components (so tests can hand it small devices);
:func:`build_console` makes them from a :class:`~server.settings.ConsoleConfig`:
simulated arm or real devices, and the shipped recognizer from ``models/checkpoints/``.

In the demo, :class:`ReachDirector` plays the simulated user: the operator picks a
target (or starts a scripted run) and the arm performs a human-like reach
(``sim.trajectories.human_trial``) while the recognizer runs on the rendered forearm
camera.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from core.errors import UserError
from hardware.base import Camera, ServoBus
from models.estimate import Recognizer
from server.control_loop import ControlLoop, Tick
from server.protocol import (
    PROTOCOL_VERSION,
    AnyControl,
    ControlAck,
    Health,
    HelloMessage,
    Key,
    KeyDown,
    KeyUp,
    ModelName,
    Reach,
    ScriptedRun,
    SelectTarget,
    Settings,
    SettingsUpdate,
    StopRun,
    TargetInfo,
    ViewPreset,
)
from server.settings import ConsoleConfig
from server.telemetry import NO_REACH, Snapshot, TelemetryHub, snapshot_hub
from server.wrist_control import InputEvent, WristConfig, WristControlUnit

log = logging.getLogger(__name__)

RecognizerLoader = Callable[[ModelName], Recognizer]

#: Where clients load the 3-D view: proxied by the web server (the same origin).
VISER_PATH = "/viser/"


def default_targets() -> list[TargetInfo]:
    """The defined objects of the simulated scene, class index = position."""
    from sim.scene import DEFINED_TARGETS

    return [
        TargetInfo(index=i, name=o.name, grasp_angle_deg=float(o.grasp_angle_deg))
        for i, o in enumerate(DEFINED_TARGETS)
    ]


# --------------------------------------------------------------------------- the demo user


class ReachArm(Protocol):
    """What the director needs of the simulated arm (``hardware.sim_arm.SimArm``)."""

    def start_reach(self, trajectory: Any) -> None: ...

    @property
    def reach_active(self) -> bool: ...


TrajectoryFactory = Callable[[int, np.random.Generator], Any]


def human_reach(target_slot: int, rng: np.random.Generator) -> Any:
    """A human-like reach to ``target_slot`` from a random seat."""
    from sim.trajectories import N_SEATS, human_trial

    return human_trial(target_slot, rng, seat=int(rng.integers(N_SEATS)))


@dataclass(frozen=True)
class _Request:
    targets: tuple[int, ...]  # empty: stop


def demo_request_error(msg: SelectTarget | ScriptedRun | StopRun, n_targets: int) -> str | None:
    """Why a demo request cannot be carried out with ``n_targets`` objects (None: it can)."""

    def check(target: int) -> str | None:
        if not 0 <= target < n_targets:
            return f"target {target} does not exist; pick 0..{n_targets - 1}"
        return None

    if isinstance(msg, SelectTarget):
        return check(msg.target)
    if isinstance(msg, ScriptedRun) and msg.targets is not None:
        if not msg.targets:
            return "scripted_run targets is empty; give at least one target or omit it"
        for t in msg.targets:
            err = check(t)
            if err:
                return err
    return None


class ReachDirector:
    """Turns ``select_target`` / ``scripted_run`` / ``stop_run`` into simulated reaches.

    :meth:`request` is called from the web server (validates, queues, never blocks);
    :meth:`poll` runs on the control-loop thread after each tick (the simulated arm
    belongs to that thread): it starts queued reaches and advances a scripted run when
    the current reach has ended. ``on_reach_start`` resets the recognizer.
    """

    def __init__(
        self,
        arm: ReachArm,
        targets: Sequence[TargetInfo],
        *,
        slot_of_target: Sequence[int],
        on_reach_start: Callable[[], None],
        trajectory: TrajectoryFactory = human_reach,
        seed: int = 0,
    ) -> None:
        if len(slot_of_target) != len(targets):
            raise ValueError("slot_of_target needs one slot per target")
        self.arm = arm
        self.targets = list(targets)
        self.slot_of_target = list(slot_of_target)
        self.on_reach_start = on_reach_start
        self.trajectory = trajectory
        self.seed = int(seed)
        self.reaches = 0
        self._requests: queue.SimpleQueue[_Request] = queue.SimpleQueue()
        self._plan: list[int] = []
        self._position: int | None = None
        self._current: int | None = None
        self._scripted = False
        self._run_length = 0
        self._reach = NO_REACH
        self._traj: tuple[Any, float] | None = None

    def request(self, msg: SelectTarget | ScriptedRun | StopRun) -> str | None:
        """Queue a demo request; returns an error message when it is invalid."""
        err = demo_request_error(msg, len(self.targets))
        if err is not None:
            return err
        if isinstance(msg, StopRun):
            self._requests.put(_Request(()))
            return None
        if isinstance(msg, SelectTarget):
            self._requests.put(_Request((msg.target,)))
            return None
        if msg.targets is not None:
            plan = tuple(msg.targets)
        else:
            rng = np.random.default_rng(msg.seed)
            plan = tuple(int(x) for x in rng.integers(len(self.targets), size=msg.count))
        log.info("scripted run of %d reaches: %s", len(plan), list(plan))
        self._requests.put(_Request(plan))
        return None

    @property
    def reach(self) -> Reach:
        return self._reach

    def poll(self) -> Reach:
        """Advance the demo (control-loop thread); returns the reach status."""
        new: _Request | None = None
        while True:
            try:
                new = self._requests.get_nowait()
            except queue.Empty:
                break
        if new is not None:
            if not new.targets:
                cancel = getattr(self.arm, "cancel_reach", None)
                if cancel is not None:
                    cancel()
            self._plan = list(new.targets)
            self._scripted = len(new.targets) > 1
            self._position = None
            self._current = None
            if self._plan:
                self._start_next(interrupt=True)
        elif self._current is not None and not self.arm.reach_active:
            if self._plan:
                self._start_next(interrupt=False)
            else:
                self._current = None
                self._position = None
        active = self._current is not None and self.arm.reach_active
        cur = self._current
        self._reach = Reach(
            active=active,
            target=cur,
            target_name=None if cur is None else self.targets[cur].name,
            run_position=self._position if self._scripted else None,
            run_length=self._run_length if self._scripted else None,
        )
        return self._reach

    def _start_next(self, *, interrupt: bool) -> None:
        if interrupt:
            self._run_length = len(self._plan)
        target = self._plan.pop(0)
        self._position = 0 if self._position is None else self._position + 1
        rng = np.random.default_rng([self.seed, self.reaches])
        traj = self.trajectory(self.slot_of_target[target], rng)
        self.reaches += 1
        self._current = target
        log.info("reach %d to %s (seed %d)", self.reaches, self.targets[target].name, self.seed)
        self.arm.start_reach(traj)
        self._traj = (traj, time.monotonic())
        self.on_reach_start()

    def forearm_pose(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """Where the simulated forearm is (camera position, viewing direction, roll),
        following the current reach on the wall clock; None before the first reach.
        Safe from any thread (reads one reference)."""
        got = self._traj
        if got is None:
            return None
        traj, t0 = got
        ts = np.asarray(traj.t, float) - float(traj.t[0])
        t = min(max(time.monotonic() - t0, 0.0), float(ts[-1]))
        i = int(np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1))
        return (
            np.asarray(traj.position[i], float),
            np.asarray(traj.forward[i], float),
            float(traj.roll_deg[i]),
        )


# --------------------------------------------------------------------------- the console


class Console:
    """Implements ``server.app.ConsoleBackend`` over a real :class:`ControlLoop`."""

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
    ) -> None:
        self.config = config
        self.targets = list(targets)
        self._load_recognizer = load_recognizer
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
        self._tick_times: collections.deque[float] = collections.deque(maxlen=91)
        # Keys the deadman released per connection, reported in that connection's next ack
        # (or, with released_in_acks False, taken by take_released: server.loop_process).
        self._released: dict[str, set[str]] = {}
        self.released_in_acks = True
        # (tick time, overruns so far, frame) of the last ~3 s: health's recent rates.
        self._recent: collections.deque[tuple[float, int, tuple[str, int] | None]] = (
            collections.deque(maxlen=max(2, int(3 * config.rate_hz) + 1))
        )
        # In-process observers (the study recorder): called on the loop thread after
        # each tick / on the server thread for each control message; must not block.
        self.tick_listeners: list[Callable[[Snapshot], None]] = []
        self.control_listeners: list[Callable[[AnyControl], None]] = []
        # The recording (server/recording/): each control message with its connection.
        self.input_listeners: list[Callable[[AnyControl, str | None], None]] = []
        self._estop = False  # set by an estop control message, cleared by rearm
        self.viser_url: str | None = None  # what clients load: VISER_PATH when running
        self.viser_port: int | None = None  # no separate port is exposed to clients
        self.viser_upstream: str | None = None  # viser's own address, loopback only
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
        self._tick_times.append(tick.t)
        frame = None if tick.frame is None else (tick.frame.source, tick.frame.index)
        self._recent.append((tick.t, tick.overruns, frame))
        snap = Snapshot(
            tick=tick,
            class_names=self.class_names,
            threshold=s.threshold,
            mode=s.mode,
            reach=reach,
        )
        self._hub.publish(snap)
        for listener in self.tick_listeners:
            try:
                listener(snap)
            except Exception:
                log.exception("tick listener %r failed", listener)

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
        return HelloMessage(
            type="hello",
            protocol_version=PROTOCOL_VERSION,
            class_names=list(self.class_names),
            targets=self.targets,
            settings=self._settings,
            rate_hz=self.config.rate_hz,
            viser_url=self.viser_url,
            viser_port=self.viser_port,
            camera=True,
            view_presets=[
                ViewPreset(name=name, position=list(pos), look_at=list(at))
                for v in self._views
                for name, (pos, at) in getattr(v, "camera_presets", {}).items()
            ],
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
                self._settings = new
            log.info("settings: %s", new.model_dump())
            return new

    def control(
        self, msg: AnyControl, *, source: str | None = "", at: float | None = None
    ) -> ControlAck:
        """``source`` names the connection (held keys and heartbeats are tracked per
        connection); ``None`` with ``release_all`` releases the keys of every one. ``at``:
        when the message arrived (monotonic clock), if earlier than now."""
        err: str | None = None
        for listener in self.control_listeners:
            try:
                listener(msg)
            except Exception:
                log.exception("control listener %r failed", listener)
        for in_listener in self.input_listeners:  # recording hook
            try:
                in_listener(msg, source)
            except Exception:
                log.exception("input listener %r failed", in_listener)
        if isinstance(msg, KeyDown) and self._estop:
            err = "emergency stop is on: re-arm before moving the arm"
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
        elif self._estop and msg.type != "stop_run":
            err = "emergency stop is on: re-arm before moving the arm"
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

    def measured_rate_hz(self) -> float:
        ts = list(self._tick_times)
        if len(ts) < 2 or ts[-1] <= ts[0]:
            return 0.0
        return (len(ts) - 1) / (ts[-1] - ts[0])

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
        camera_hz = self.camera_rate_hz()
        warnings = self.rate_warnings(camera_hz)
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
            loop_rate_hz=self.measured_rate_hz(),
            target_rate_hz=self.config.rate_hz,
            ticks=int(stats["cycles"]),
            overruns=int(stats["overruns"]),
            devices_healthy=healthy,
            faults=faults,
            devices=self.config.devices,
            model=None if self.recognizer is None else self.recognizer.model_name,
            telemetry_clients=self._hub.telemetry_clients,
            camera_clients=self._hub.camera_clients,
            camera_rate_hz=camera_hz,
            warnings=warnings,
        )

    def camera_rate_hz(self) -> float | None:
        """New camera frames per second over the recent ticks (None: too few ticks)."""
        recent = list(self._recent)
        if len(recent) < 2 or recent[-1][0] - recent[0][0] < 1.0:
            return None
        frames = {f for _, _, f in recent[1:] if f is not None}
        return len(frames) / (recent[-1][0] - recent[0][0])

    def rate_warnings(self, camera_hz: float | None) -> list[str]:
        """What runs below its configured value (empty before a second of ticks)."""
        recent = list(self._recent)
        if len(recent) < 2 or recent[-1][0] - recent[0][0] < 1.0:
            return []
        cfg = self.config
        out: list[str] = []
        rate = self.measured_rate_hz()
        floor = cfg.health_min_rate_fraction * cfg.rate_hz
        if rate < floor:
            out.append(
                f"control loop at {rate:.1f} Hz, below {floor:.1f} Hz "
                f"({cfg.health_min_rate_fraction:.0%} of {cfg.rate_hz:g} Hz)"
            )
        ticks = len(recent) - 1
        over = (recent[-1][1] - recent[0][1]) / ticks
        if over > cfg.health_max_overrun_fraction:
            out.append(
                f"{over:.0%} of recent ticks overran their period "
                f"(more than {cfg.health_max_overrun_fraction:.0%})"
            )
        if camera_hz is not None and camera_hz < cfg.health_min_camera_hz:
            out.append(f"camera at {camera_hz:.1f} frames/s, below {cfg.health_min_camera_hz:g}")
        return out


# --------------------------------------------------------------------------- building


def shipped_run_dir(checkpoints: Path, model: ModelName) -> Path:
    """The run folder of the shipped ``model``; ``UserError`` when it is not installed."""
    run_dir = Path(checkpoints) / model
    if not (run_dir.is_dir() and any(run_dir.iterdir())):
        raise UserError(
            f"no trained {model} model in {run_dir}: the shipped checkpoints are missing; "
            f"train one (grasp train) or pass --checkpoints FOLDER"
        )
    return run_dir


def recognizer_loader(config: ConsoleConfig) -> RecognizerLoader:
    """Loads the shipped recognizer for a model name (``UserError`` when missing)."""

    def load(model: ModelName) -> Recognizer:
        from models.recognizer import load_recognizer

        run_dir = shipped_run_dir(config.checkpoints, model)
        log.info("loading %s recognizer from %s", model, run_dir)
        rec: Recognizer = load_recognizer(run_dir, seed=config.seed)
        return rec

    return load


def build_console(config: ConsoleConfig, *, require_model: bool = True) -> Console:
    """Devices (sim or real), the shipped recognizer and the Viser view, from config.

    ``require_model`` False runs without a recognizer when the shipped model is missing
    (benchmarks of the transport path); otherwise a missing model is a ``UserError``.
    """
    from server.devices import DevicesConfig, build_devices

    loader = recognizer_loader(config)
    recognizer: Recognizer | None
    try:
        recognizer = loader(config.model)  # fails early, before any device is opened
    except UserError:
        if require_model:
            raise
        log.warning("no shipped %s model: running without a recognizer", config.model)
        recognizer = None
    targets = default_targets()
    devices = build_devices(
        DevicesConfig(
            kind=config.devices, sim=config.sim, camera=config.camera, maestro=config.maestro
        )
    )
    targets = [
        TargetInfo(
            index=t.index,
            name=t.name,
            grasp_angle_deg=devices.grasp_angles.get(t.index, t.grasp_angle_deg),
        )
        for t in targets
    ]
    slots: list[int] | None = None
    if devices.sim_arm is not None:
        perm = list(config.sim.permutation)
        slots = [perm.index(t.index) for t in targets]
    console = Console(
        config,
        camera=devices.camera,
        bus=devices.bus,
        recognizer=recognizer,
        load_recognizer=loader,
        targets=targets,
        arm=devices.sim_arm,
        slot_of_target=slots,
    )
    if config.viser:
        from server.viser_view import console_view

        director = console.director
        console.add_view(
            console_view(
                console.hub, config, director.forearm_pose if director is not None else None
            )
        )
    return console
