"""The fixed-rate control loop: read → infer → control → send, in one thread.

Every cycle reads the newest camera frame, runs the recognizer on it, lets the wrist
control unit decide, sends the command to the servo bus, then hands a ``Tick`` to
``on_tick`` (which must be cheap: the console's telemetry hub only stores the newest).

Fail-safes: any fault of a device or the recognizer is caught, reported in
``Tick.faults`` and logged; the device is closed and reconnected with exponential
backoff while the loop keeps running. No autonomous wrist motion happens while the
frame is older than ``stale_frame_s`` or the bus is not healthy; manual commands are
still sent whenever the bus is up.

The deadman runs on the loop's own schedule: when the wrist control unit's heartbeat
timeout for a held arrow falls before the next cycle, the loop starts that cycle just
after the timeout instead (:meth:`ControlLoop.next_cycle_at`) and the schedule continues
from there, so the release does not wait up to one period for the next cycle. A cycle
that starts after a timeout first applies the inputs that have arrived and, when the
timeout releases a key, sends the held command at once (its ``deadman`` section), before
the camera read and the recognizer.

Devices are connected from inside the loop (the thread that runs it), so devices with
thread-bound resources (the simulated arm's GL context) are created where they are used.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from core.frame import Frame
from hardware.base import ArmState, Camera, ServoBus, ServoCommand
from models.inference.estimate import Estimate, Recognizer
from server.control.cycle_timer import CycleTimer
from server.control.wrist import AutonomyStatus, InputEvent, WristControlUnit

log = logging.getLogger(__name__)

SECTIONS = ("read", "infer", "control", "send")

#: An early cycle for a heartbeat expiry starts this long after it (the timeout has
#: passed by the time its control section runs, whatever the clock's resolution).
EXPIRY_MARGIN_S = 0.001


@dataclass(frozen=True)
class Tick:
    index: int
    t: float
    frame: Frame | None
    estimate: Estimate | None
    command: ServoCommand
    arm: ArmState
    autonomy: AutonomyStatus
    timings_ms: dict[str, float]
    overruns: int
    faults: tuple[str, ...]
    frame_age_s: float


class _Reconnector:
    """Connection state of one device with exponential backoff, on the loop's clock."""

    def __init__(self, name: str, device: Any, backoff: tuple[float, float]) -> None:
        self.name = name
        self.device = device
        self.min_s, self.max_s = backoff
        self.connected = False
        self.next_try = -math.inf
        self.delay = self.min_s
        self.failures = 0
        self.reconnects = 0
        self._ever = False

    def ensure(self, now: float) -> str | None:
        """Connect if due; return a fault message, or None when connected."""
        if self.connected:
            return None
        if now < self.next_try:
            return f"{self.name}: disconnected, retrying in {self.next_try - now:.2f} s"
        try:
            self.device.connect()
        except Exception as e:
            self.failed(now, e)
            return f"{self.name}: connect failed: {e}"
        self.connected = True
        self.delay = self.min_s
        if self._ever:
            self.reconnects += 1
            log.info("%s reconnected", self.name)
        self._ever = True
        return None

    def failed(self, now: float, e: BaseException) -> None:
        if self.connected:
            log.warning("%s fault: %s", self.name, e)
        self.connected = False
        self.failures += 1
        try:
            self.device.close()
        except Exception as ce:
            log.debug("closing %s after a fault: %s", self.name, ce)
        self.next_try = now + self.delay
        self.delay = min(self.max_s, self.delay * 2.0)

    def close(self) -> None:
        if self.connected or self._ever:
            try:
                self.device.close()
            except Exception as e:
                log.debug("closing %s: %s", self.name, e)
        self.connected = False


class ControlLoop:
    """See the module docstring. ``run_once()`` runs one cycle without sleeping (tests);
    ``start()`` runs cycles at ``rate_hz`` in a thread until ``stop()``."""

    def __init__(
        self,
        camera: Camera,
        bus: ServoBus,
        recognizer: Recognizer | None,
        unit: WristControlUnit,
        *,
        rate_hz: float = 30.0,
        clock: Callable[[], float] = time.monotonic,
        on_tick: Callable[[Tick], None] | None = None,
        stale_frame_s: float = 0.5,
        reconnect_backoff_s: tuple[float, float] = (0.1, 2.0),
    ) -> None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        lo, hi = reconnect_backoff_s
        if not 0 < lo <= hi:
            raise ValueError(
                f"reconnect_backoff_s must be 0 < min <= max, got {reconnect_backoff_s}"
            )
        self.camera = camera
        self.bus = bus
        self.recognizer = recognizer
        self.unit = unit
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.clock = clock
        self.on_tick = on_tick
        self.stale_frame_s = float(stale_frame_s)
        self._timer = CycleTimer(self.period_s, clock=clock)
        self._cam = _Reconnector("camera", camera, (lo, hi))
        self._bus = _Reconnector("servo bus", bus, (lo, hi))
        self._events: queue.SimpleQueue[tuple[InputEvent, float]] = queue.SimpleQueue()
        self._reset_requested = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()  # guards the counters read by stats()
        self._index = 0
        self._last_frame: Frame | None = None
        self._last_stepped: tuple[str, int, float] | None = None
        self._last_estimate: Estimate | None = None
        self._arm = ArmState(0.0, 0.0, False, clock(), healthy=False, errors=("not connected",))
        self._faults_total = 0
        self._recognizer_errors = 0
        self._last_tick: Tick | None = None
        self._started = threading.Event()
        #: Called on the loop thread at the start of each control section, before queued
        #: inputs are applied: a source of inputs that the loop reads itself (the loop
        #: process's input pipe), so no other thread has to wake up to submit them.
        self.poll_inputs: Callable[[], None] | None = None

    # -- thread-safe inputs ------------------------------------------------------------
    def submit(self, event: InputEvent, *, at: float | None = None) -> None:
        """Queue an operator input; stamped with the loop clock on arrival, or with ``at``
        (the same clock) when it arrived earlier elsewhere (the web process)."""
        self._events.put((event, self.clock() if at is None else min(at, self.clock())))

    def request_reset(self) -> None:
        """Reset the recognizer before the next frame (start of a reach)."""
        self._reset_requested.set()

    # -- one cycle ---------------------------------------------------------------------
    def run_once(self) -> Tick:
        timer = self._timer
        timer.begin()
        now = self.clock()
        faults: list[str] = []
        frame: Frame | None = None
        estimate: Estimate | None = None

        # The deadman is checked before each slow section, the camera read and the
        # recognizer (a timeout that passes during the read releases the key when the
        # read ends, not after the recognizer too), and runs at most once a cycle: the
        # order of the sections in the tick's timings then says when the held command
        # went out (the control section itself applies any timeout that passed later).
        deadman_ran = self._deadman_if_due(faults, ran=False)

        with timer.section("read"):
            msg = self._cam.ensure(now)
            if msg is not None:
                faults.append(msg)
            else:
                try:
                    frame = self.camera.read()
                except Exception as e:
                    self._cam.failed(now, e)
                    faults.append(f"camera: {e}")
            if frame is not None:
                self._last_frame = frame
        t_after_read = self.clock()
        frame_age = math.inf if self._last_frame is None else t_after_read - self._last_frame.t
        frame_fresh = frame is not None and frame_age <= self.stale_frame_s
        if frame is not None and not frame_fresh:
            faults.append(f"camera: frame is {frame_age:.2f} s old (bound {self.stale_frame_s} s)")

        self._deadman_if_due(faults, ran=deadman_ran)
        with timer.section("infer"):
            if self._reset_requested.is_set():
                self._reset_requested.clear()
                self._last_estimate = None
                self._last_stepped = None
                if self.recognizer is not None:
                    try:
                        self.recognizer.reset()
                    except Exception as e:
                        faults.append(f"recognizer: reset failed: {e}")
            if self.recognizer is not None and frame is not None and frame_fresh:
                key = (frame.source, frame.index, frame.t)
                if key == self._last_stepped:
                    estimate = self._last_estimate  # same frame again: do not step twice
                else:
                    try:
                        estimate = self.recognizer.step(frame)
                    except Exception as e:
                        self._recognizer_errors += 1
                        log.warning(
                            "recognizer failed: %s", e, exc_info=self._recognizer_errors == 1
                        )
                        faults.append(f"recognizer: {type(e).__name__}: {e}")
                    self._last_stepped = key
                    self._last_estimate = estimate

        with timer.section("control"):
            self._apply_inputs(faults)
            t_ctl = self.clock()
            try:
                command = self.unit.update(
                    estimate,
                    t_ctl,
                    frame_fresh=frame_fresh,
                    bus_healthy=self._bus.connected and self._arm.healthy,
                    arm_wrist_deg=self._arm.wrist_deg if self._bus.connected else None,
                )
            except Exception as e:
                log.exception("wrist control unit failed")
                faults.append(f"control: {e}")
                command = self.unit.command

        with timer.section("send"):
            t_send = self.clock()
            msg = self._bus.ensure(t_send)
            if msg is not None:
                faults.append(msg)
                self._arm = _unhealthy(self._arm, t_send, "not connected")
            else:
                try:
                    self._arm = self.bus.apply(command)
                except Exception as e:
                    self._bus.failed(t_send, e)
                    faults.append(f"servo bus: {e}")
                    self._arm = _unhealthy(self._arm, t_send, "disconnected")
                else:
                    if self._arm.errors:
                        faults.append("servo bus: errors " + ", ".join(self._arm.errors))

        with self._lock:  # stats() reads the timer's history from another thread
            timings, _ = timer.end()
            self._faults_total += len(faults)
            tick = Tick(
                index=self._index,
                t=now,
                frame=frame,
                estimate=estimate,
                command=command,
                arm=self._arm,
                autonomy=self.unit.status,
                timings_ms=timings,
                overruns=timer.overruns,
                faults=tuple(faults),
                frame_age_s=frame_age,
            )
            self._index += 1
            self._last_tick = tick
        if self.on_tick is not None:
            try:
                self.on_tick(tick)
            except Exception:
                log.exception("on_tick consumer failed")
        return tick

    def _apply_inputs(self, faults: list[str]) -> None:
        """Hand every input that has arrived to the wrist control unit, in order."""
        if self.poll_inputs is not None:
            try:
                self.poll_inputs()
            except Exception as e:
                faults.append(f"input: {e}")
        while True:
            try:
                ev, t_ev = self._events.get_nowait()
            except queue.Empty:
                break
            try:
                self.unit.handle(ev, t_ev)
            except Exception as e:
                faults.append(f"input: {e}")

    def _deadman_if_due(self, faults: list[str], *, ran: bool) -> bool:
        """Run the deadman step (in the ``deadman`` section) when a held arrow's
        heartbeat timeout has passed and this cycle has not run it yet (``ran``);
        return whether the cycle has run it now."""
        if ran:
            return True
        expiry = self.unit.next_expiry()
        if expiry is None or self.clock() <= expiry:
            return False
        with self._timer.section("deadman"):
            self._deadman_step(faults)
        return True

    def _deadman_step(self, faults: list[str]) -> None:
        """A held arrow's heartbeat timeout has passed: take the inputs that have arrived
        (a late heartbeat still counts), and when the timeout releases a key send the
        held command now, before the camera read and the recognizer; the control section
        later in the cycle sends the same command again."""
        self._apply_inputs(faults)
        try:
            released = self.unit.expire(self.clock())
        except Exception as e:
            faults.append(f"control: {e}")
            return
        if not released or not self._bus.connected:
            return
        command = self.unit.command
        t_send = self.clock()
        try:
            self._arm = self.bus.apply(command)
        except Exception as e:
            self._bus.failed(t_send, e)
            faults.append(f"servo bus: {e}")
            self._arm = _unhealthy(self._arm, t_send, "disconnected")

    # -- thread --------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        if self.running:
            return
        self._stop.clear()
        self._started.clear()
        self._thread = threading.Thread(target=self._run, name="control-loop", daemon=True)
        self._thread.start()

    def wait_started(self, timeout: float | None = None) -> bool:
        """Block until the thread ran its first cycle."""
        return self._started.wait(timeout)

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout)
        self._thread = None

    def next_cycle_at(self, scheduled: float) -> float:
        """When the next cycle starts: at ``scheduled`` (one period after the last), or
        earlier, just after the wrist control unit's heartbeat timeout expires (a silent
        client's arrow is then released by that cycle, not up to a period later)."""
        expiry = self.unit.next_expiry()
        if expiry is None:
            return scheduled
        return min(scheduled, expiry + EXPIRY_MARGIN_S)

    def _run(self) -> None:
        next_t = self.clock()
        try:
            while not self._stop.is_set():
                try:
                    self.run_once()
                except Exception:  # run_once catches device faults; this is a last resort
                    log.exception("control cycle failed")
                self._started.set()
                # An early cycle for a heartbeat expiry moves the schedule with it.
                next_t = self.next_cycle_at(next_t + self.period_s)
                delay = next_t - self.clock()
                if delay <= 0:
                    next_t = self.clock()  # behind: do not try to catch up
                    continue
                self._stop.wait(delay)
        finally:
            self.close_devices()

    def close_devices(self) -> None:
        """Close both devices (the thread does this when it stops)."""
        self._cam.close()
        self._bus.close()

    # -- monitoring ----------------------------------------------------------------------
    @property
    def last_tick(self) -> Tick | None:
        return self._last_tick

    def stats(self) -> dict[str, Any]:
        with self._lock:
            return {
                "cycles": self._timer.cycles,
                "overruns": self._timer.overruns,
                "rate_hz": self.rate_hz,
                "sections_ms": self._timer.stats(),
                "faults_total": self._faults_total,
                "recognizer_errors": self._recognizer_errors,
                "camera": {
                    "connected": self._cam.connected,
                    "failures": self._cam.failures,
                    "reconnects": self._cam.reconnects,
                },
                "bus": {
                    "connected": self._bus.connected,
                    "failures": self._bus.failures,
                    "reconnects": self._bus.reconnects,
                    "healthy": self._arm.healthy,
                    "errors": list(self._arm.errors),
                },
                "running": self.running,
            }


def _unhealthy(arm: ArmState, t: float, why: str) -> ArmState:
    return ArmState(
        wrist_deg=arm.wrist_deg,
        wrist_cmd_deg=arm.wrist_cmd_deg,
        gripper_closed=arm.gripper_closed,
        t=t,
        healthy=False,
        errors=(why,),
    )
