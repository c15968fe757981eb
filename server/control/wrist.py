"""The wrist control unit of the shared-control pipeline (paper Section II-E).

A pure state machine: it is fed operator input events and recognizer estimates, each
with the time they happened, and answers with the ``ServoCommand`` to send. It does no
I/O and never sleeps, so it is tested with a fake clock.

Rules:

- Manual control is always enabled. Space toggles the gripper; the left/right arrows
  rotate the wrist continuously while held (left = towards −90°, right = towards +90°)
  at ``manual_rate_deg_s``, clamped to [−90°, 90°]. Auto-repeated keydowns of a key that
  is already held are ignored.
- A manual wrist command suspends autonomous control: while an arrow is held and for
  ``suspend_s`` (3 s) after the last arrow is released.
- Otherwise, with a fresh frame, a healthy servo bus and an estimate: a calibrated
  probability below θ holds the current command; at or above θ the wrist is sent to
  the predicted object's predefined grasp angle (the paper's rule, the default).
- Optional, off by default: ``hysteresis`` h — while the unit is acting on target k,
  it keeps acting on k until p falls below θ − h (not θ), so p hovering around θ does
  not flicker between active and holding; ``dwell_frames`` n — a target must be
  predicted with p ≥ θ on n consecutive frames before the unit acts on it (also when
  switching from another target), so one confident wrong frame does not turn the
  wrist. h = 0 and n = 1 are exactly the paper's rule.
- The density gate: an estimate whose frame looks unlike the training images
  (``Estimate.in_distribution`` False, ``models.inference.density``) never moves the
  wrist, whatever its calibrated probability; the state is blocked and the reason says
  so (:data:`DENSITY_GATE_REASON`).
- Pure manual control ("manual" mode) is the same unit with θ = 1: it never moves the
  wrist by itself (a calibrated probability of exactly 1.0 does not count either).
- Heartbeat, per connection: every input event carries the ``source`` it came from
  (one control connection). Held keys and the time of the last input are tracked per
  source; when a source that holds an arrow has sent nothing for
  ``heartbeat_timeout_s``, *its* keys are released at the moment the timeout expired,
  so a held arrow stops within that bound when its client goes silent, whatever other
  connections keep sending (:meth:`~WristControlUnit.next_expiry` says when that will
  be, so the control loop acts at that moment rather than at its next cycle). A key
  held by several sources stays held until every one of them released it.
  ``release_all`` releases the keys of its source (window lost focus, connection
  closed); with ``source`` None (lease change) it releases every key.
  Each release the unit made by itself is reported once by :meth:`take_expired`.
- Emergency stop (``estop``, from any source): every key of every source is released, the
  wrist command is frozen where the wrist is, keydowns are ignored (no manual motion, no
  gripper toggle) and autonomy is blocked, until ``rearm``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Literal

from core.errors import UserError
from hardware.base import ServoCommand
from models.inference.estimate import Estimate
from server.wire.vocabulary import (
    DWELL_FRAMES,
    GRASP_ANGLE_DEG,
    HEARTBEAT_TIMEOUT_S,
    HYSTERESIS,
    MANUAL_RATE_DEG_S,
    MODES,
    SUSPEND_S,
    THRESHOLD,
    Key,
    Mode,
)

log = logging.getLogger(__name__)

WRIST_MIN_DEG = GRASP_ANGLE_DEG.lo
WRIST_MAX_DEG = GRASP_ANGLE_DEG.hi

EventKind = Literal["keydown", "keyup", "heartbeat", "release_all", "estop", "rearm"]
EVENT_KINDS: tuple[str, ...] = ("keydown", "keyup", "heartbeat", "release_all", "estop", "rearm")

_ARROW_SIGN: dict[str, float] = {"left": -1.0, "right": 1.0}

#: The autonomy reason when the density gate holds the wrist.
DENSITY_GATE_REASON = "not acting: the image looks unlike the training images (density gate)"


class WristConfigError(UserError, ValueError):
    """A control-unit setting outside its allowed range."""


@dataclass(frozen=True, slots=True)
class InputEvent:
    """One operator input. ``t`` is the client's timestamp (informational); the unit
    uses the ``now`` it is handed with the event."""

    kind: EventKind
    key: Key | None = None
    t: float = 0.0
    source: str | None = ""  # the connection it came from; None only for release_all

    def __post_init__(self) -> None:
        if self.kind not in EVENT_KINDS:
            raise ValueError(f"unknown input event kind {self.kind!r}")
        if self.kind in ("keydown", "keyup") and self.key not in ("space", "left", "right"):
            raise ValueError(f"{self.kind} needs key 'space', 'left' or 'right', got {self.key!r}")
        if self.source is None and self.kind != "release_all":
            raise ValueError(f"{self.kind} needs a source; only release_all may have none")


@dataclass(frozen=True, slots=True)
class ExpiredKeys:
    """Keys the unit released by itself because ``source`` went silent."""

    source: str
    keys: frozenset[str]
    at: float


class AutonomyState(StrEnum):
    ACTIVE = "active"  # the vision framework is driving the wrist
    HOLDING = "holding"  # below θ (or manual mode): keep the current position
    SUSPENDED = "suspended"  # a manual wrist command is in progress or was recent
    BLOCKED = "blocked"  # stale frame, unhealthy bus, no estimate or the density gate


@dataclass(frozen=True, slots=True)
class AutonomyStatus:
    state: AutonomyState
    suspended_until: float | None
    reason: str
    p_calibrated: float | None = None
    target: int | None = None
    estop: bool = False  # the emergency stop is on


@dataclass(slots=True)
class WristConfig:
    threshold: float = 0.5
    suspend_s: float = 3.0
    manual_rate_deg_s: float = 60.0
    mode: Mode = "shared"
    grasp_angles: dict[int, float] = field(default_factory=dict)
    #: class index → object name, for the reasons (``rotating to 45° for the mug``); a
    #: class without a name reads ``class N``
    target_names: dict[int, str] = field(default_factory=dict)
    heartbeat_timeout_s: float = 0.25
    hysteresis: float = 0.0
    dwell_frames: int = 1

    def validate(self) -> None:
        """Refuse values outside the ranges of ``server.wire.vocabulary`` (the same ones the
        console configuration and the settings API use)."""
        if not isinstance(self.dwell_frames, int):
            raise WristConfigError(f"dwell_frames must be an integer, got {self.dwell_frames!r}")
        for limit, value in (
            (HYSTERESIS, self.hysteresis),
            (DWELL_FRAMES, self.dwell_frames),
            (THRESHOLD, self.threshold),
            (SUSPEND_S, self.suspend_s),
            (MANUAL_RATE_DEG_S, self.manual_rate_deg_s),
            (HEARTBEAT_TIMEOUT_S, self.heartbeat_timeout_s),
        ):
            limit.checked(value, WristConfigError)
        if self.mode not in MODES:
            raise WristConfigError(f"mode must be 'shared' or 'manual', got {self.mode!r}")
        for k, a in self.grasp_angles.items():
            GRASP_ANGLE_DEG.checked(
                a,
                lambda msg, k=k: WristConfigError(f"class {k}: {msg}"),  # type: ignore[misc]
            )

    def what(self, target: int) -> str:
        """How a reason names class ``target``: its object, else its index."""
        name = self.target_names.get(target)
        return f"the {name}" if name else f"class {target}"

    @property
    def effective_threshold(self) -> float:
        """θ as used: 1 in manual mode."""
        return 1.0 if self.mode == "manual" else self.threshold


def _clamp(deg: float) -> float:
    return min(WRIST_MAX_DEG, max(WRIST_MIN_DEG, deg))


class WristControlUnit:
    """(input events, estimate, time) → ServoCommand. See the module docstring."""

    def __init__(
        self,
        config: WristConfig | None = None,
        *,
        initial_wrist_deg: float = 0.0,
        initial_gripper_closed: bool = False,
    ) -> None:
        cfg = replace(config) if config is not None else WristConfig()
        cfg.grasp_angles = dict(cfg.grasp_angles)
        cfg.target_names = dict(cfg.target_names)
        cfg.validate()
        self._cfg = cfg
        self._wrist = _clamp(float(initial_wrist_deg))
        self._gripper = bool(initial_gripper_closed)
        self._held_by: dict[str, set[str]] = {}  # source → keys it holds
        self._integrated_to: float | None = None  # time up to which arrow motion is applied
        self._last_input: dict[str, float] = {}  # source → time of its last input
        self._expired: list[ExpiredKeys] = []
        self._last_manual_end: float | None = None  # last time a manual wrist command ended
        self._measured: float | None = None
        self._estopped = False
        self._status = AutonomyStatus(AutonomyState.BLOCKED, None, "no estimate yet")
        self._acting_on: int | None = None  # target of the last ACTIVE decision
        self._dwelling = False  # the last decision waited for a target's dwell
        self._streak: tuple[int, int, object] | None = None  # (target, frames, last frame)

    # -- configuration ---------------------------------------------------------------
    @property
    def config(self) -> WristConfig:
        """A copy of the current settings (change them with the ``set_*`` methods)."""
        c = replace(self._cfg)
        c.grasp_angles = dict(self._cfg.grasp_angles)
        c.target_names = dict(self._cfg.target_names)
        return c

    def set_threshold(self, threshold: float) -> None:
        self._set(threshold=float(threshold))

    def set_mode(self, mode: Mode) -> None:
        self._set(mode=mode)

    def set_suspend_s(self, suspend_s: float) -> None:
        self._set(suspend_s=float(suspend_s))

    def set_manual_rate(self, deg_s: float) -> None:
        self._set(manual_rate_deg_s=float(deg_s))

    def set_hysteresis(self, hysteresis: float) -> None:
        self._set(hysteresis=float(hysteresis))

    def set_dwell_frames(self, frames: int) -> None:
        self._set(dwell_frames=int(frames))

    def set_grasp_angles(self, angles: dict[int, float]) -> None:
        self._set(grasp_angles={int(k): float(v) for k, v in angles.items()})

    def _set(self, **changes: object) -> None:
        new = replace(self._cfg, **changes)  # type: ignore[arg-type]
        new.validate()
        self._cfg = new

    # -- state -------------------------------------------------------------------------
    @property
    def status(self) -> AutonomyStatus:
        return self._status

    @property
    def command(self) -> ServoCommand:
        return ServoCommand(wrist_deg=self._wrist, gripper_closed=self._gripper)

    @property
    def estopped(self) -> bool:
        """True from an ``estop`` event until ``rearm``."""
        return self._estopped

    @property
    def _held(self) -> frozenset[str]:
        """Every key held by any source."""
        out: set[str] = set()
        for keys in self._held_by.values():
            out |= keys
        return frozenset(out)

    @property
    def held_keys(self) -> frozenset[str]:
        return self._held

    def held_by(self, source: str) -> frozenset[str]:
        return frozenset(self._held_by.get(source, ()))

    def next_expiry(self) -> float | None:
        """When the heartbeat timeout next releases a key: the earliest ``last input +
        heartbeat_timeout_s`` of the sources that hold an arrow; None while none does.
        The control loop wakes then (not at its next cycle), so a silent client's arrow
        stops within the timeout plus the time to send one command."""
        timeout = self._cfg.heartbeat_timeout_s
        due = [
            self._last_input.get(src, -math.inf) + timeout
            for src, keys in self._held_by.items()
            if keys & _ARROW_SIGN.keys()
        ]
        return min(due) if due else None

    def expire(self, now: float) -> bool:
        """Apply the heartbeat timeout up to ``now`` and nothing else (no autonomy
        decision): True when it released a key. The control loop calls it at the start
        of the cycle after an expiry, so the held command goes out before that cycle's
        camera read and recognizer."""
        before = self._held
        self._expire_heartbeat(now)
        return self._held != before

    def take_expired(self) -> list[ExpiredKeys]:
        """The keys released by the heartbeat timeout since the last call (oldest first)."""
        out, self._expired = self._expired, []
        return out

    def suspended_until(self) -> float | None:
        """End of the current suspension: None while no manual wrist command was made;
        ``math.inf`` while an arrow is held."""
        if self._held & _ARROW_SIGN.keys():
            return math.inf
        if self._last_manual_end is None:
            return None
        return self._last_manual_end + self._cfg.suspend_s

    # -- inputs ------------------------------------------------------------------------
    def handle(self, event: InputEvent, now: float) -> None:
        """Apply one operator input that arrived at ``now``."""
        self._expire_heartbeat(now)
        self._integrate(now)
        src = event.source
        if src is None:  # release_all of every source (checked in InputEvent)
            self._release(list(self._held_by), now)
            return
        self._last_input[src] = now
        if event.kind == "heartbeat":
            return
        if event.kind == "release_all":
            self._release([src], now)
            return
        if event.kind == "estop":
            self._release(list(self._held_by), now)
            if self._measured is not None:
                self._wrist = _clamp(self._measured)  # stop where the wrist is
            self._estopped = True
            return
        if event.kind == "rearm":
            self._estopped = False
            return
        if self._estopped and event.kind == "keydown":
            return  # no motion until re-armed
        key = event.key
        assert key is not None  # checked in InputEvent
        mine = self._held_by.setdefault(src, set())
        if event.kind == "keydown":
            if key in mine:
                return  # auto-repeat
            held_before = self._held
            mine.add(key)
            if key in held_before:
                return  # another connection holds it already: nothing new happens
            if key == "space":
                self._gripper = not self._gripper
            else:
                if not held_before & _ARROW_SIGN.keys() and self._measured is not None:
                    # Start manual rotation from where the wrist actually is.
                    self._wrist = _clamp(self._measured)
                self._integrated_to = now
        else:  # keyup
            if key not in mine:
                return
            mine.discard(key)
            if key in _ARROW_SIGN and not self._held & _ARROW_SIGN.keys():
                self._last_manual_end = now

    def update(
        self,
        estimate: Estimate | None,
        now: float,
        *,
        frame_fresh: bool = True,
        bus_healthy: bool = True,
        arm_wrist_deg: float | None = None,
    ) -> ServoCommand:
        """Advance to ``now`` and return the command to send.

        ``arm_wrist_deg`` (optional) is the measured wrist angle; manual rotation starts
        from it so that an arrow press never first jumps to a stale target.
        """
        self._expire_heartbeat(now)
        self._integrate(now)
        if arm_wrist_deg is not None and math.isfinite(arm_wrist_deg):
            self._measured = float(arm_wrist_deg)
        self._dwelling = False
        self._status = self._decide(estimate, now, frame_fresh, bus_healthy)
        if self._status.state is AutonomyState.ACTIVE:
            self._acting_on = self._status.target
        elif not self._dwelling:  # waiting out another target's dwell keeps the current one
            self._acting_on = None
            if self._status.state is not AutonomyState.HOLDING:
                self._streak = None
        return self.command

    # -- internals -----------------------------------------------------------------------
    def _decide(
        self, estimate: Estimate | None, now: float, frame_fresh: bool, bus_healthy: bool
    ) -> AutonomyStatus:
        p = None if estimate is None else float(estimate.p_calibrated)
        target = None if estimate is None else int(estimate.target)
        if self._estopped:
            return AutonomyStatus(
                AutonomyState.BLOCKED, None, "emergency stop: re-arm to move", p, target, True
            )
        until = self.suspended_until()
        if until is not None and now < until:
            reason = "manual wrist command held" if math.isinf(until) else "manual override"
            return AutonomyStatus(AutonomyState.SUSPENDED, until, reason, p, target)
        if not frame_fresh:
            return AutonomyStatus(AutonomyState.BLOCKED, None, "camera frame is stale", p, target)
        if not bus_healthy:
            return AutonomyStatus(AutonomyState.BLOCKED, None, "servo bus unhealthy", p, target)
        if estimate is None or p is None or target is None:
            return AutonomyStatus(AutonomyState.BLOCKED, None, "no estimate", p, target)
        if self._cfg.mode == "manual":
            return AutonomyStatus(AutonomyState.HOLDING, None, "manual mode (θ = 1)", p, target)
        if not getattr(estimate, "in_distribution", True):
            self._streak = None
            return AutonomyStatus(AutonomyState.BLOCKED, None, DENSITY_GATE_REASON, p, target)
        theta = self._cfg.threshold
        keeping = self._acting_on == target
        floor = theta - self._cfg.hysteresis if keeping else theta
        if not math.isfinite(p) or p < floor:
            self._streak = None
            below = f"θ − h = {floor:g}" if keeping and self._cfg.hysteresis else f"θ = {theta}"
            return AutonomyStatus(
                AutonomyState.HOLDING, None, f"p = {p:.3f} below {below}", p, target
            )
        frames = self._count_frame(target, estimate)
        if not keeping and frames < self._cfg.dwell_frames:
            self._dwelling = True
            return AutonomyStatus(
                AutonomyState.HOLDING,
                None,
                f"p ≥ θ for {self._cfg.what(target)} on {frames} of "
                f"{self._cfg.dwell_frames} frames",
                p,
                target,
            )
        angle = self._cfg.grasp_angles.get(target)
        if angle is None:
            return AutonomyStatus(
                AutonomyState.HOLDING,
                None,
                f"no grasp angle for {self._cfg.what(target)}",
                p,
                target,
            )
        self._wrist = _clamp(angle)
        return AutonomyStatus(
            AutonomyState.ACTIVE,
            None,
            f"rotating to {angle:g}° for {self._cfg.what(target)}",
            p,
            target,
        )

    def _count_frame(self, target: int, estimate: Estimate | None) -> int:
        """Consecutive frames on which ``target`` had p ≥ θ, this one included (the same
        frame seen again on a later tick counts once)."""
        frame = getattr(estimate, "frame_index", None)
        if self._streak is not None and self._streak[0] == target:
            _, n, last = self._streak
            if frame is None or frame != last:
                n += 1
        else:
            n = 1
        self._streak = (target, n, frame)
        return n

    def _rate(self) -> float:
        return sum(_ARROW_SIGN[k] for k in self._held if k in _ARROW_SIGN)

    def _integrate(self, now: float) -> None:
        if self._integrated_to is None or now <= self._integrated_to:
            if self._integrated_to is None:
                self._integrated_to = now
            return
        rate = self._rate()
        if rate:
            self._wrist = _clamp(
                self._wrist + rate * self._cfg.manual_rate_deg_s * (now - self._integrated_to)
            )
        self._integrated_to = now

    def _release(self, sources: list[str], at: float) -> None:
        """Release every key of ``sources`` at time ``at``."""
        arrows_before = bool(self._held & _ARROW_SIGN.keys())
        self._integrate(at)
        for src in sources:
            self._held_by.pop(src, None)
        if arrows_before and not self._held & _ARROW_SIGN.keys():
            self._last_manual_end = at

    def _expire_heartbeat(self, now: float) -> None:
        timeout = self._cfg.heartbeat_timeout_s
        due = sorted(
            (self._last_input.get(src, -math.inf) + timeout, src)
            for src, keys in self._held_by.items()
            if keys & _ARROW_SIGN.keys()
        )
        for deadline, src in due:
            if now <= deadline:
                break
            keys = frozenset(self._held_by.get(src, ()))
            at = max(deadline, self._integrated_to or deadline)
            self._release([src], at)
            self._expired.append(ExpiredKeys(src, keys, at))
            del self._expired[:-100]  # bounded when nobody takes them
            log.info("released %s of %s: no input for %.2f s", sorted(keys), src, timeout)
        # Forget sources that hold nothing and went silent long ago (bounded memory).
        for src in [s for s, t in self._last_input.items() if now - t > 60.0]:
            if not self._held_by.get(src):
                self._last_input.pop(src, None)
                self._held_by.pop(src, None)
