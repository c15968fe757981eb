"""The control loop in its own process, so that nothing the web server does (a login
flood, many telemetry observers, JSON and JPEG encoding) takes CPU or GIL time from it.

Why a process: the loop and the web server shared one Python process, and with it the
GIL: 16 clients sending failed logins and 20 observers took the 30 Hz loop down to
about 19 Hz even with cheap throttled answers (docs/security.md). A second process has
its own interpreter and GIL; the operating system schedules it like any other.

Design:

* the **loop process** (:func:`_loop_main`) builds the ordinary in-process
  :class:`~server.runtime.console.Console` (devices, recognizer, wrist control unit, the demo's
  reach director; no 3-D view, no web server) and runs its control-loop thread. Each
  tick is handed to a one-slot mailbox that a sender thread ships to the web process:
  the loop never blocks on the pipe; when the web process reads slowly, older ticks are
  dropped (telemetry is newest-wins anyway) while released keys are merged, not lost.
  Operator input comes on its own pipe that the loop thread reads itself at the start
  of each control section (no other thread has to wake up and take the GIL first);
  each event keeps the time it reached the web process (the machine's monotonic clock,
  which both processes share), so the deadman measures from when the client spoke. A
  command thread applies settings changes (answered) and stop.
* the **web process** uses :class:`LoopProcess` as the app's backend: it owns the
  telemetry hub, the study recorder's listeners and the 3-D view, answers ``hello``,
  ``get_settings`` and ``health`` from what the loop process reported, validates demo
  requests itself so that every control message is acknowledged at once, and forwards
  the rest over the pipe.

If the loop process dies (a crash, ``kill -9``), the reader sees its pipe close at once
(end of file, no polling) and every stream says so: health turns ``degraded`` with the
reason and a loop rate of 0, telemetry clients get an ``error`` message, the camera
endpoints send no stale frame, control messages are refused with the reason, and the
backend's ``loop_listeners`` hear ``down`` (the study recorder notes the gap in the
running session and its recording). The web process cannot drive the servos (the loop
process owns them): a Maestro with its serial timeout set sends them home by itself
(docs/hardware.md). A supervisor thread then starts a new loop process, after 0.5 s and
doubling up to 10 s while it keeps dying soon after a start; the new one gets the
settings in force, comes up in an emergency stop (no key held, no reach, wrist held)
until someone re-arms, and the listeners hear ``up`` with the length of the gap. The
lease and a running study session live in the web process and carry over.

This module imports no HTTP code: it is control-side code that the web side calls.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import faulthandler
import itertools
import logging
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection, wait
from typing import Any

from core.errors import UserError
from server.backend import ESTOP_REFUSAL, Listeners, hello_message, refused_during_estop
from server.runtime.telemetry import Snapshot, TelemetryHub, snapshot_hub
from server.settings import ConsoleConfig
from server.wire.protocol import (
    PROTOCOL_VERSION,
    AnyControl,
    ControlAck,
    EmergencyStop,
    Health,
    HelloMessage,
    Key,
    KeyDown,
    KeyUp,
    ScriptedRun,
    SelectTarget,
    Settings,
    SettingsUpdate,
    StopRun,
    TargetInfo,
)

log = logging.getLogger(__name__)

#: Ticks between two health reports of the loop process.
HEALTH_EVERY = 5
START_TIMEOUT_S = 120.0


# --------------------------------------------------------------------------- loop process


class _Mailbox:
    """Ticks on their way to the web process: a short FIFO of ``depth`` ticks, plus every
    released key since the last take.

    A sender held up for a few ticks (a busy CPU) loses none of them, so recordings made
    in the web process stay complete; beyond ``depth`` the oldest tick is dropped (and
    counted), so the web side never falls more than ``depth`` ticks behind the loop.
    ``put`` never blocks: it runs on the loop thread.
    """

    def __init__(self, depth: int = 8) -> None:
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self._cv = threading.Condition()
        self._items: collections.deque[tuple[Snapshot, Any, Health | None]] = collections.deque()
        self._depth = depth
        self._released: dict[str, set[str]] = {}
        self._closed = False
        self.dropped = 0

    def put(
        self, snap: Snapshot, pose: Any, health: Health | None, released: dict[str, set[str]]
    ) -> None:
        with self._cv:
            self._items.append((snap, pose, health))
            if len(self._items) > self._depth:
                _, _, old_health = self._items.popleft()
                self.dropped += 1
                first = self._items[0]
                if first[2] is None and old_health is not None:  # keep the newer health
                    self._items[0] = (first[0], first[1], old_health)
            for src, keys in released.items():
                self._released.setdefault(src, set()).update(keys)
            self._cv.notify()

    def take(
        self,
    ) -> tuple[list[tuple[Snapshot, Any, Health | None]], dict[str, set[str]]] | None:
        """Every waiting tick, oldest first, and the released keys; None once closed."""
        with self._cv:
            while not self._items and not self._closed:
                self._cv.wait(0.5)
            if not self._items:
                return None
            items, released = list(self._items), self._released
            self._items.clear()
            self._released = {}
            return items, released

    @property
    def depth(self) -> int:
        return self._depth

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()


def _raise_priority(nice: int) -> None:
    """Run the loop process at niceness ``nice`` relative to the web process (negative:
    ahead of it when the CPU is saturated). Lowering niceness needs the privilege to do
    so (root or CAP_SYS_NICE); without it the loop runs at normal priority (logged)."""
    if nice == 0:
        return
    try:
        os.nice(nice)
    except (PermissionError, OSError) as e:
        log.warning("control loop keeps normal priority (niceness %+d refused: %s)", nice, e)
    else:
        log.info("control loop runs at niceness %+d", nice)


#: Asks the loop process for its threads' stacks (faulthandler) when a stop hangs.
DUMP_SIGNAL = signal.SIGUSR1


def _loop_main(
    config: ConsoleConfig, require_model: bool, conn: Connection, inputs: Connection
) -> None:
    """Entry point of the loop process."""
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)-7s %(name)s: %(message)s"
    )
    from server.runtime.assembly import build_console

    # Ctrl-C reaches the whole process group: the web process stops this one in order.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A stop that hangs asks for every thread's stack (to stderr) before it terminates.
    faulthandler.register(DUMP_SIGNAL, all_threads=True)
    _raise_priority(config.loop_nice)
    send_lock = threading.Lock()

    def send(msg: tuple[Any, ...]) -> None:
        with send_lock:
            conn.send(msg)

    try:
        console = build_console(
            config.model_copy(update={"viser": False}), require_model=require_model
        )
    except BaseException as e:
        send(("failed", f"{type(e).__name__}: {e}" if not isinstance(e, UserError) else str(e)))
        return
    console.released_in_acks = False
    box = _Mailbox()
    count = itertools.count()

    def on_tick(snap: Snapshot) -> None:  # the loop thread: never blocks
        n = next(count)
        pose = console.director.forearm_pose() if console.director is not None else None
        health = console.health() if n % HEALTH_EVERY == 0 else None
        box.put(snap, pose, health, console.take_released())

    def sender() -> None:
        while True:
            got = box.take()
            if got is None:
                return
            items, released = got
            try:
                for k, (snap, pose, health) in enumerate(items):
                    last = k == len(items) - 1
                    send(("tick", snap, pose, health, released if last else {}))
            except (OSError, EOFError, ValueError):
                return

    def poll_inputs() -> None:  # the loop thread, before each control section
        while inputs.poll(0):
            _, msg, source, at = inputs.recv()
            console.control(msg, source=source, at=at)

    console.tick_listeners.append(on_tick)
    console.loop.poll_inputs = poll_inputs
    try:
        console.start()
    except BaseException as e:
        send(("failed", str(e)))
        return
    send(
        (
            "ready",
            {
                "class_names": list(console.class_names),
                "targets": [t.model_dump() for t in console.targets],
                "settings": console.get_settings().model_dump(),
                "demo": console.director is not None,
                "model": None if console.recognizer is None else console.recognizer.model_name,
            },
        )
    )
    threading.Thread(target=sender, name="loop-sender", daemon=True).start()  # after ready
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break  # the web process is gone: stop
            kind = msg[0]
            if kind == "settings":
                _, req, update = msg
                try:
                    got = asyncio.run(console.update_settings(update))
                    send(("settings", req, got.model_dump(), None))
                except UserError as e:
                    send(("settings", req, None, str(e)))
                except Exception as e:
                    log.exception("settings change failed")
                    send(("settings", req, None, f"{type(e).__name__}: {e}"))
            elif kind == "run":
                _, req, name = msg
                try:
                    got = asyncio.run(console.select_run(name))
                    send(("settings", req, got.model_dump(), None))
                except UserError as e:
                    send(("settings", req, None, str(e)))
                except Exception as e:
                    log.exception("switching to run %s failed", name)
                    send(("settings", req, None, f"{type(e).__name__}: {e}"))
            elif kind == "stop":
                break
    finally:
        box.close()
        console.stop()
        if box.dropped:
            log.warning(
                "%d ticks were dropped on the way to the web process (it fell more than %d "
                "ticks behind)",
                box.dropped,
                box.depth,
            )


# --------------------------------------------------------------------------- web process


def _process_state(pid: int) -> str:
    """The kernel's view of ``pid`` (state and wait channel), for the log; Linux only."""
    try:
        with open(f"/proc/{pid}/status") as f:
            state = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("State:")), "?")
    except OSError:
        return "state unknown"
    try:
        with open(f"/proc/{pid}/wchan") as f:
            wchan = f.read().strip() or "-"
    except OSError:
        wchan = "?"
    return f"state {state}, waiting in {wchan}"


class LoopProcess(Listeners):
    """The app's backend (``server.backend.ConsoleBackend``) over a loop in another process."""

    #: stop(): how long the loop process gets to stop after the stop message, then after
    #: SIGTERM, then after SIGKILL (a thread in uninterruptible sleep, e.g. in a driver or
    #: on a loaded disk, delays even SIGKILL).
    STOP_WAIT_S = 15.0
    TERM_WAIT_S = 5.0
    KILL_WAIT_S = 30.0
    #: restarts: the first wait, the longest, and how long a loop must have run for the
    #: next crash to start the backoff afresh
    RESTART_FIRST_S = 0.5
    RESTART_MAX_S = 10.0
    RESTART_RESET_S = 30.0

    def __init__(
        self,
        config: ConsoleConfig,
        *,
        require_model: bool = True,
        child_main: Callable[..., None] | None = None,
        restart: bool = True,
    ) -> None:
        """``child_main`` is what the child process runs (default: the control loop; tests
        give a module-level function that fails). ``restart``: start a new loop process
        when the running one dies."""
        self.config = config
        self._require_model = require_model
        self._ctx = mp.get_context("spawn")
        self._child_main = _loop_main if child_main is None else child_main
        self._restart = restart
        self._spawn()
        self._inputs_lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._lock = threading.Lock()
        self._hub: TelemetryHub[Snapshot] = snapshot_hub(
            camera_hz=config.camera_hz, jpeg_quality=config.jpeg_quality
        )
        self._settings = config.wire_settings()
        self.class_names: tuple[str, ...] = ()
        self.targets: list[TargetInfo] = []
        self._demo = False
        #: the emergency stop as this side last sent it (the child's console mirrors it)
        self._estop = False
        self.model: str | None = None
        #: The run folder under ``runs_dir`` the loop process's recognizer comes from; None:
        #: the shipped model.
        self.run: str | None = None
        self._health: Health | None = None
        self._pose: Any = None
        self._released: dict[str, set[str]] = {}
        self._pending: dict[int, tuple[asyncio.AbstractEventLoop, asyncio.Future[Any]]] = {}
        self._ids = itertools.count(1)
        self._reader: threading.Thread | None = None
        self._dead: str | None = None
        self._stopping = False
        self._reaped_elsewhere = False
        self._started_at = time.monotonic()
        Listeners.__init__(self)  # in-process observers (server.backend.Listeners)
        self.viser_url: str | None = None
        self.viser_port: int | None = None
        self.viser_upstream: str | None = None
        self.viser_secret: str | None = None  # what the proxy shows viser (private_port)
        self._views: list[Any] = []
        self._model_lock: asyncio.Lock | None = None
        #: called with ("down", {"reason"}) when the loop process dies and ("up",
        #: {"reason", "gap_s", "restarts"}) when a new one runs (any thread; must not block)
        self.loop_listeners: list[Callable[[str, dict[str, Any]], None]] = []
        self.restarts = 0
        self._down_since: float | None = None
        self._proc_started = 0.0
        self._next_delay = self.RESTART_FIRST_S
        self._restart_note: str | None = None  # why the running loop is a restarted one
        self._halt = threading.Event()  # set by stop(): no more restarts
        self._supervisor: threading.Thread | None = None

    def _spawn(self) -> None:
        """A new (not yet started) loop process and its pipes."""
        self._conn, child = self._ctx.Pipe(duplex=True)
        # Operator input on its own pipe, read by the loop thread itself at each tick.
        child_inputs, self._inputs = self._ctx.Pipe(duplex=False)
        self._proc = self._ctx.Process(
            target=self._child_main,
            args=(self.config, self._require_model, child, child_inputs),
            name="grasp-control-loop",
            daemon=True,
        )
        self._child_conn = child
        self._child_inputs = child_inputs
        self._reaped_elsewhere = False

    # -- lifecycle -----------------------------------------------------------------------
    def add_view(self, view: Any) -> None:
        self._views.append(view)

    def forearm_pose(self) -> Any:
        """The simulated forearm's pose as last reported (None before a reach)."""
        return self._pose

    def start(self, timeout: float = START_TIMEOUT_S) -> None:
        info = self._launch(timeout)
        self.class_names = tuple(info["class_names"])
        self.targets = [TargetInfo.model_validate(t) for t in info["targets"]]
        self._settings = Settings.model_validate(info["settings"])
        self._demo = bool(info["demo"])
        self.model = info["model"]
        self._start_reader()
        for v in self._views:
            v.start()
            upstream = getattr(v, "url", None)
            if upstream is not None:
                from server.runtime.console import VISER_PATH

                self.viser_upstream = upstream.rstrip("/")
                self.viser_secret = getattr(v, "secret", None)
                self.viser_url = VISER_PATH
        log.info("control loop running in process %s", self._proc.pid)

    def _launch(self, timeout: float) -> dict[str, Any]:
        """Start the process made by :meth:`_spawn` and wait for its ``ready``."""
        self._proc.start()
        self._proc_started = time.monotonic()
        self._child_conn.close()  # the child's ends live in the child now
        self._child_inputs.close()
        if not self._conn.poll(timeout):
            self._proc.terminate()
            raise RuntimeError(f"the control-loop process did not start within {timeout} s")
        try:
            kind, info = self._conn.recv()
        except EOFError:  # the child died before it could report
            self._proc.join(10)
            raise UserError(
                "the control-loop process exited during start-up (exit code "
                f"{self._proc.exitcode}) before it reported; see the log above"
            ) from None
        if kind == "failed":
            self._proc.join(10)
            raise UserError(f"the control loop could not start: {info}")
        return dict(info)

    def _start_reader(self) -> None:
        self._reader = threading.Thread(
            target=self._read, args=(self._conn, self._proc), name="loop-reader", daemon=True
        )
        self._reader.start()

    # -- a dead loop process -----------------------------------------------------------
    def _notify_loop(self, event: str, data: dict[str, Any]) -> None:
        for listener in list(self.loop_listeners):
            try:
                listener(event, data)
            except Exception:
                log.exception("loop listener %r failed", listener)

    def _on_exit(self, proc: Any) -> None:
        """The reader saw the loop process's pipe close: say so everywhere, then restart."""
        self._hub.set_down("control loop down: its process stopped")
        proc.join(1.0)
        code = proc.exitcode
        why = f"control-loop process exited (code {code})"
        self._dead = why
        self._down_since = time.monotonic()
        for loop, fut in list(self._pending.values()):
            loop.call_soon_threadsafe(_fail, fut, why)
        if self._stopping:
            return
        log.error("%s", why)
        restarting = self._restart and not self._halt.is_set()
        self._hub.set_down(f"control loop down: {why}" + ("; restarting it" if restarting else ""))
        self._notify_loop("down", {"reason": why})
        if not restarting:
            return
        if time.monotonic() - self._proc_started >= self.RESTART_RESET_S:
            self._next_delay = self.RESTART_FIRST_S
        self._supervisor = threading.Thread(
            target=self._supervise, args=(why,), name="loop-supervisor", daemon=True
        )
        self._supervisor.start()

    def _supervise(self, why: str) -> None:
        """Start a new loop process, with backoff, until one runs or stop() is called."""
        while True:
            delay = self._next_delay
            self._next_delay = min(delay * 2, self.RESTART_MAX_S)
            if self._halt.wait(delay):
                return
            try:
                self._relaunch(why)
            except Exception as e:
                log.error(
                    "restarting the control loop failed (%s); next try in %.1f s",
                    e,
                    self._next_delay,
                )
                self._hub.set_down(f"control loop down: {why}; restarting failed: {e}")
                continue
            return

    def _relaunch(self, why: str) -> None:
        settings = self._settings
        with self._send_lock, self._inputs_lock:
            for c in (self._conn, self._inputs):
                with contextlib.suppress(OSError):
                    c.close()
            self._spawn()
        try:
            self._launch(START_TIMEOUT_S)
            # The safe state: held in an emergency stop until someone re-arms.
            self._inputs.send(
                ("control", EmergencyStop(type="estop"), "loop-restart", time.monotonic())
            )
            self._apply_settings_directly(settings)
        except BaseException:
            with contextlib.suppress(Exception):
                self._proc.kill()
                self._proc.join(5)
            raise
        if self._halt.is_set():  # stop() came while this one started
            return
        self._estop = True
        self.restarts += 1
        gap = time.monotonic() - (self._down_since or time.monotonic())
        self._restart_note = (
            f"the control loop was restarted after {why} ({gap:.1f} s without it); it is "
            "held in an emergency stop until re-armed"
        )
        self._health = None
        self._dead = None
        self._down_since = None
        self._start_reader()
        self._hub.set_down(None)
        log.warning("%s", self._restart_note)
        self._notify_loop("up", {"reason": why, "gap_s": gap, "restarts": self.restarts})

    def _apply_settings_directly(self, settings: Settings) -> None:
        """Give a new loop process the settings in force, and the run folder its
        recognizer came from (before its reader runs)."""
        if self.run is not None:
            self._answer_directly(("run", 0, self.run))
        update = SettingsUpdate.model_validate(settings.model_dump())
        self._answer_directly(("settings", 0, update))

    def _answer_directly(self, request: tuple[Any, ...]) -> None:
        self._conn.send(request)
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not self._conn.poll(left):
                raise RuntimeError("the new control loop did not answer its settings")
            msg = self._conn.recv()
            if msg[0] != "settings":
                continue  # ticks before the answer
            _, _, got, err = msg
            if err is not None:
                raise RuntimeError(f"the new control loop refused the settings: {err}")
            self._settings = Settings.model_validate(got)
            return

    def stop(self) -> None:
        self._stopping = True
        self._halt.set()
        sup = self._supervisor
        if sup is not None and sup is not threading.current_thread():
            sup.join(START_TIMEOUT_S)
        for v in reversed(self._views):
            try:
                v.stop()
            except Exception:
                log.exception("stopping %r failed", v)
        if self.running:
            with contextlib.suppress(OSError, ValueError):
                self._send(("stop",))
            self._proc.join(self.STOP_WAIT_S)
        if self.running and self._proc.pid is not None:
            log.warning(
                "the control-loop process did not stop within %.0f s (%s); its threads' "
                "stacks follow on stderr; terminating it",
                self.STOP_WAIT_S,
                _process_state(self._proc.pid),
            )
            with contextlib.suppress(OSError):
                os.kill(self._proc.pid, DUMP_SIGNAL)
            time.sleep(0.5)
            if self.running:
                self._proc.terminate()
            self._proc.join(self.TERM_WAIT_S)
        if self.running and self._proc.pid is not None:
            log.error(
                "the control-loop process ignored SIGTERM (%s); killing it",
                _process_state(self._proc.pid),
            )
            self._proc.kill()
            self._proc.join(self.KILL_WAIT_S)
        if self.running and self._proc.pid is not None:
            log.error(
                "the control-loop process outlived SIGKILL for %.0f s (%s)",
                self.KILL_WAIT_S,
                _process_state(self._proc.pid),
            )
        self._conn.close()
        self._inputs.close()

    @property
    def running(self) -> bool:
        """Whether the loop process still runs.

        ``Process.is_alive()`` learns of the exit from ``waitpid``; when something else in
        this process collected the child's exit status first (seen in full test runs), it
        says "alive" for ever, and signalling that pid could hit an unrelated process that
        reuses it. The child's end of the sentinel pipe closes when it exits, whoever
        reaps it, so that is asked too.
        """
        if not self._proc.is_alive():
            return False
        if wait([self._proc.sentinel], 0):
            if not self._reaped_elsewhere:
                self._reaped_elsewhere = True
                log.warning(
                    "the control-loop process has exited, but its exit status was "
                    "collected elsewhere in this process (exit code unknown)"
                )
            return False
        return True

    @property
    def loop_pid(self) -> int | None:
        return self._proc.pid

    # -- from the loop process -------------------------------------------------------------
    def _read(self, conn: Connection, proc: Any) -> None:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                self._on_exit(proc)
                return
            kind = msg[0]
            if kind == "tick":
                _, snap, pose, health, released = msg
                self._pose = pose
                if health is not None:
                    self._health = health
                if released:
                    with self._lock:
                        for src, keys in released.items():
                            self._released.setdefault(src, set()).update(keys)
                self._hub.publish(snap)
                self.notify_tick(snap)
            elif kind == "settings":
                _, req, got, err = msg
                entry = self._pending.pop(req, None)
                if entry is not None:
                    loop, fut = entry
                    loop.call_soon_threadsafe(_resolve, fut, got, err)

    def _send(self, msg: tuple[Any, ...]) -> None:
        with self._send_lock:
            self._conn.send(msg)

    # -- ConsoleBackend --------------------------------------------------------------------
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
        if self._model_lock is None:
            self._model_lock = asyncio.Lock()
        async with self._model_lock:
            Settings.model_validate(
                {**self._settings.model_dump(), **update.model_dump(exclude_none=True)}
            )
            if self._dead is not None:
                raise UserError(f"settings cannot change: {self._dead}")
            loop = asyncio.get_running_loop()
            fut: asyncio.Future[Any] = loop.create_future()
            req = next(self._ids)
            self._pending[req] = (loop, fut)
            self._send(("settings", req, update))
            try:
                got = await asyncio.wait_for(fut, START_TIMEOUT_S)
            finally:
                self._pending.pop(req, None)
            new = Settings.model_validate(got)
            if new.model != self._settings.model:
                self.run = None  # the loop process loaded the shipped model of the new kind
            self._settings = new
            return self._settings

    async def select_run(self, run: str | None) -> Settings:
        """The loop process's recognizer from run folder ``run`` (None: the shipped one)."""
        if self._model_lock is None:
            self._model_lock = asyncio.Lock()
        async with self._model_lock:
            if self._dead is not None:
                raise UserError(f"the model cannot change: {self._dead}")
            loop = asyncio.get_running_loop()
            fut: asyncio.Future[Any] = loop.create_future()
            req = next(self._ids)
            self._pending[req] = (loop, fut)
            self._send(("run", req, run))
            try:
                got = await asyncio.wait_for(fut, START_TIMEOUT_S)
            finally:
                self._pending.pop(req, None)
            self._settings = Settings.model_validate(got)
            self.run = run
            return self._settings

    def control(
        self, msg: AnyControl, *, source: str | None = "", at: float | None = None
    ) -> ControlAck:
        """``at``: when the message was received (monotonic clock, which the loop process
        shares); the loop applies it with that stamp. ``None``: stamped now."""
        self.notify_control(msg, source)
        err: str | None = None
        if msg.type in ("estop", "rearm") and self._dead is None:
            self._estop = msg.type == "estop"
        if self._estop and refused_during_estop(msg):
            # the child drops these too; refusing here says so to the operator
            err = ESTOP_REFUSAL
        elif isinstance(msg, SelectTarget | ScriptedRun | StopRun):
            from server.control.director import demo_request_error

            if not self._demo:
                err = "reaches are simulated; start the console with --devices sim"
            else:
                err = demo_request_error(msg, len(self.targets))
        if err is None and self._dead is not None:
            err = self._dead
        if err is None:
            try:
                with self._inputs_lock:
                    stamp = time.monotonic() if at is None else at
                    self._inputs.send(("control", msg, source, stamp))
            except (OSError, ValueError) as e:
                err = f"the control loop is not reachable: {e}"
        released: list[Key] = []
        if source:
            with self._lock:
                got = self._released.pop(source, None)
            released = sorted(got) if got else []  # type: ignore[arg-type]
        if isinstance(msg, KeyDown | KeyUp) and err is not None:
            log.warning("%s of %s not delivered: %s", msg.type, msg.key, err)
        return ControlAck(
            type="ack", ok=err is None, for_type=msg.type, error=err, released=released
        )

    def health(self) -> Health:
        h = self._health
        uptime = time.monotonic() - self._started_at
        clients = {
            "telemetry_clients": self._hub.telemetry_clients,
            "camera_clients": self._hub.camera_clients,
            "uptime_s": uptime,
        }
        note = self._restart_note if self._estop else None
        if h is None:
            return Health(
                status="starting" if self._dead is None and note is None else "degraded",
                warnings=[] if note is None else [note],
                protocol_version=PROTOCOL_VERSION,
                uptime_s=uptime,
                loop_rate_hz=0.0,
                target_rate_hz=self.config.rate_hz,
                ticks=0,
                overruns=0,
                devices_healthy=False,
                faults=[] if self._dead is None else [self._dead],
                devices=self.config.devices.kind,
                model=self.model,
                telemetry_clients=self._hub.telemetry_clients,
                camera_clients=self._hub.camera_clients,
            )
        if self._dead is not None:
            return h.model_copy(
                update={
                    **clients,
                    "status": "degraded",
                    "faults": [*h.faults, self._dead],
                    "loop_rate_hz": 0.0,
                    "camera_rate_hz": None if h.camera_rate_hz is None else 0.0,
                }
            )
        if note is not None:
            return h.model_copy(
                update={**clients, "status": "degraded", "warnings": [*h.warnings, note]}
            )
        return h.model_copy(update=clients)


def _resolve(fut: asyncio.Future[Any], got: Any, err: str | None) -> None:
    if fut.done():
        return
    if err is not None:
        fut.set_exception(UserError(err))
    else:
        fut.set_result(got)


def _fail(fut: asyncio.Future[Any], why: str | None) -> None:
    if not fut.done():
        fut.set_exception(UserError(why or "the control loop stopped"))


def build_loop_process(config: ConsoleConfig, *, require_model: bool = True) -> LoopProcess:
    """A :class:`LoopProcess` for ``config`` with the 3-D view (in this process) when
    ``config.viser``; the loop process starts with :meth:`LoopProcess.start`."""
    lp = LoopProcess(config, require_model=require_model)
    if config.viser:
        from server.view3d.viser_view import console_view

        lp.add_view(
            console_view(lp.hub, config, lp.forearm_pose if config.devices.kind == "sim" else None)
        )
    return lp
