"""The simulated participant of the simulated study: what they do and when.

One grasp-and-place action of the simulated participant (all times × the participant's
speed factor; delays × (1 + ``dual_task_slowdown``) because of the counting task):

1. *return* (not for the first action): bring the hand back to rest after the previous
   placement — a minimum-jerk movement of ``return_m``;
2. *reaction*: ``reaction_s`` ± ``reaction_sd_s`` before the reach starts;
3. *reach*: a minimum-jerk human-like reach (``sim.trajectories.human_trial``, centre
   seat) to the object's column; far-row objects are ``row_spacing_m`` further away
   (the reach starts that much further back). The recognizer is reset at its start and
   runs only during the reach and the grasp (during transport the wrist must hold);
4. *wrist*: in **manual** mode the participant starts rotating ``rotate_delay_s`` after
   reach onset, holds the arrow key at the unit's manual rate and releases it after
   overshooting the grasp angle by ``overshoot_frac`` (± ``overshoot_sd``) of the
   rotation (they anticipate where the wrist stops: the commanded angle plus one tick
   of motion); after ``correction_delay_s`` they correct (without overshoot) until
   within ``tolerance_deg``. In **shared** mode they let the unit act; if by
   ``shared_patience`` of the reach duration (or on arrival) the unit is not taking the
   wrist to the grasp angle (no rotation, or a wrong angle), they take over after
   ``correction_delay_s`` with the same motor model — which suspends autonomy for 3 s;
5. *grasp*: once the hand has arrived and the wrist is within tolerance, after
   ``grasp_delay_s`` they press space (gripper closes in the arm's gripper time);
6. *transport and place*: a minimum-jerk movement of ``row_spacing_m`` to the other row,
   ``grasp_delay_s`` to press space again, the gripper opens; the clinician's split
   mark is here.

The session time is the sum of the six actions (start → last placement). Movement
durations use the human-like reach model: ``duration = (0.75 s + 1.1 s/m × distance)``
× (1 ± 15 %) (``sim.trajectories.GrTjParams``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from core.errors import UserError
from server.study.protocol import (
    Action,
    Mode,
)


class World(Protocol):
    """What the participant acts in: the simulated study's clock, arm, control loop and
    keys (:class:`server.study.simulate.Simulation` is the one; this module does not import
    it, so that the participant's behaviour reads on its own)."""

    rng: np.random.Generator
    cfg: Any  # SimConfig: participant, rate_hz, idle_hz, manual_rate_deg_s
    clock: Any  # .now, simulated seconds
    recognizer: Any
    loop: Any  # the ControlLoop
    unit: Any  # the WristControlUnit
    arm: Any  # the SimArm
    gripper_s: float

    def key(self, kind: str, key: str) -> None: ...
    def heartbeat(self) -> None: ...
    def tick(self, dt: float | None = None) -> None: ...
    def arm_wrist(self) -> float: ...
    def reach(self, column: int, *, far: bool, speed: float) -> Any: ...


SEAT = 1  # the participant sits at the centre of the row


@dataclass
class ParticipantModel:
    """The simulated participant (seconds, degrees, metres). See the module docstring."""

    reaction_s: float = 0.30
    reaction_sd_s: float = 0.06
    dual_task_slowdown: float = 0.25  # delays × (1 + this) while counting backward
    rotate_delay_s: float = 0.25  # manual mode: reach onset → start rotating
    overshoot_frac: float = 0.10
    overshoot_sd: float = 0.05
    correction_delay_s: float = 0.30
    tolerance_deg: float = 8.0
    shared_patience: float = 0.6  # shared mode: take over when the unit has not acted
    # by this fraction of the reach duration
    grasp_delay_s: float = 0.25
    row_spacing_m: float = 0.20
    return_m: float = 0.35
    speed_sd: float = 0.08  # between-participant SD of the speed factor (1 = nominal)

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise UserError(f"participant parameter {f.name} must be a number >= 0, got {v}")
        if self.tolerance_deg <= 0:
            raise UserError("participant parameter tolerance_deg must be > 0")


def movement_s(distance_m: float, speed: float, rng: np.random.Generator) -> float:
    """A minimum-jerk movement's duration (the human-like reach model's rule)."""
    from sim.trajectories import GrTjParams

    p = GrTjParams()
    return (
        (p.duration_base + p.duration_per_metre * distance_m)
        * (1.0 + p.duration_jitter * rng.uniform(-1.0, 1.0))
        * speed
    )


# --------------------------------------------------------------------------- key presses


@dataclass
class _Motor:
    """The participant's hand on the arrow keys: one rotation towards ``goal``."""

    goal: float
    start_at: float
    overshoot_deg: float
    tolerance: float
    correction_delay: float
    key: str | None = None
    release_at_deg: float | None = None
    pause_until: float | None = None
    corrections: int = 0
    done: bool = False


@dataclass
class ActionLog:
    step: int
    object: str
    t_start: float
    t_reach: float
    t_arrive: float
    t_ready: float
    t_end: float
    needed_rotation: bool  # the wrist was not at the grasp angle when the action began
    autonomous: bool  # the unit rotated the wrist to the grasp angle by itself
    manual_presses: int


class _Session:
    """Runs one session's six actions on the loop; the participant presses keys."""

    def __init__(self, sim: World, mode: Mode, actions: list[Action], speed: float) -> None:
        self.sim = sim
        self.mode = mode
        self.actions = actions
        self.speed = speed
        self.rng = sim.rng
        self.pm = sim.cfg.participant
        self.slow = 1.0 + self.pm.dual_task_slowdown
        self.presses = 0

    # -- primitives ---------------------------------------------------------------------
    def key(self, kind: str, key: str) -> None:
        self.sim.key(kind, key)
        if kind == "keydown":
            self.presses += 1

    def run_until(self, t_end: float) -> None:
        """Let time pass with no key held and the recognizer off (the wrist holds):
        the loop ticks at ``idle_hz`` (cheaper), the last step lands on ``t_end``."""
        self.sim.loop.recognizer = None
        while self.sim.clock.now < t_end - 1e-9:
            self.sim.tick(min(1.0 / self.sim.cfg.idle_hz, t_end - self.sim.clock.now))

    def delay(self, mean: float) -> float:
        return max(0.05, self.rng.normal(mean, self.pm.reaction_sd_s)) * self.slow

    def motor(self, goal: float, start_at: float, *, overshoot: bool) -> _Motor:
        frac = max(0.0, self.rng.normal(self.pm.overshoot_frac, self.pm.overshoot_sd))
        here = self.sim.arm_wrist()
        return _Motor(
            goal=goal,
            start_at=start_at,
            overshoot_deg=frac * abs(goal - here) if overshoot else 0.0,
            tolerance=self.pm.tolerance_deg,
            correction_delay=self.delay(self.pm.correction_delay_s),
        )

    def drive(self, m: _Motor) -> None:
        """Advance the hand on the keys by one tick's decision."""
        now = self.sim.clock.now
        w = self.sim.arm_wrist()
        if m.done or now < m.start_at:
            return
        if m.key is None:
            if m.pause_until is not None and now < m.pause_until:
                return
            err = m.goal - w
            if abs(err) <= m.tolerance:
                m.done = True
                return
            first = m.pause_until is None
            m.key = "right" if err > 0 else "left"
            sign = 1.0 if err > 0 else -1.0
            extra = m.overshoot_deg if first else 0.0
            m.release_at_deg = m.goal + sign * extra
            if not first:
                m.corrections += 1
            self.key("keydown", m.key)
            return
        # holding: release once the wrist will end past the release point (or at the end
        # stop). The participant anticipates where it stops: the commanded angle (the
        # servo follows it) plus the motion until the key-up takes effect (one tick).
        assert m.release_at_deg is not None
        sign = 1.0 if m.key == "right" else -1.0
        cmd = self.sim.unit.command.wrist_deg
        step = self.sim.cfg.manual_rate_deg_s / self.sim.cfg.rate_hz
        if sign * (cmd + sign * step - m.release_at_deg) >= 0 or abs(cmd) >= 90.0:
            self.key("keyup", m.key)
            m.key = None
            m.pause_until = now + m.correction_delay
        else:
            self.sim.heartbeat()

    # -- one action -----------------------------------------------------------------------
    def action(self, a: Action, first: bool) -> ActionLog:
        sim, pm = self.sim, self.pm
        t_start = sim.clock.now
        if not first:
            self.run_until(sim.clock.now + movement_s(pm.return_m, self.speed, self.rng))
        self.run_until(sim.clock.now + self.delay(pm.reaction_s))
        goal = a.object.grasp_angle_deg
        far = a.from_mark.startswith("F")
        traj = sim.reach(a.column, far=far, speed=self.speed)
        t_reach = sim.clock.now
        arrive_at = t_reach + float(traj.meta["duration"])
        patience_at = t_reach + pm.shared_patience * float(traj.meta["duration"])
        sim.arm.start_reach(traj)
        sim.loop.request_reset()
        motor: _Motor | None = None
        if self.mode == "manual":
            motor = self.motor(goal, t_reach + self.delay(pm.rotate_delay_s), overshoot=True)
        sim.loop.recognizer = sim.recognizer
        autonomous = False
        needed = abs(sim.arm_wrist() - goal) > pm.tolerance_deg  # a rotation is needed
        t_arrive: float | None = None
        while True:
            sim.tick()
            now = sim.clock.now
            if t_arrive is None and now >= arrive_at:
                t_arrive = now
            if motor is not None:
                self.drive(motor)
            elif t_arrive is not None or now >= patience_at:
                # shared mode: is the unit taking the wrist to the grasp angle?
                cmd = sim.unit.command.wrist_deg
                if abs(cmd - goal) > 0.5:  # no (or to a wrong angle): take over
                    motor = self.motor(
                        goal, now + self.delay(pm.correction_delay_s), overshoot=True
                    )
                elif t_arrive is not None and abs(sim.arm_wrist() - goal) <= pm.tolerance_deg:
                    autonomous = needed
                    break
            if (
                t_arrive is not None
                and motor is not None
                and motor.done
                and abs(sim.arm_wrist() - goal) <= pm.tolerance_deg
            ):
                break
            if now - t_reach > 30.0:
                raise RuntimeError("simulated participant could not reach the grasp angle")
        t_ready = sim.clock.now
        # grasp, transport, place
        self.run_until(t_ready + self.delay(pm.grasp_delay_s))
        self.key("keydown", "space")
        sim.tick()
        self.key("keyup", "space")
        self.run_until(sim.clock.now + sim.gripper_s)
        self.run_until(sim.clock.now + movement_s(pm.row_spacing_m, self.speed, self.rng))
        self.run_until(sim.clock.now + self.delay(pm.grasp_delay_s))
        self.key("keydown", "space")
        sim.tick()
        self.key("keyup", "space")
        self.run_until(sim.clock.now + sim.gripper_s)
        return ActionLog(
            step=a.step,
            object=a.object.name,
            t_start=t_start,
            t_reach=t_reach,
            t_arrive=arrive_at,
            t_ready=t_ready,
            t_end=sim.clock.now,
            needed_rotation=needed,
            autonomous=autonomous,
            manual_presses=self.presses,
        )
