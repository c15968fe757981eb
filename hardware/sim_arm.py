"""The simulated prosthetic arm: a ``sim.world.World`` behind the device interfaces.

``SimArm`` owns one World. ``arm.camera`` is its forearm camera as a ``Camera``;
``arm.bus`` drives its wrist and gripper like hobby servos (the commanded wrist angle
moves towards the target at most ``wrist_speed_deg_s``; the world's position actuators
then follow it) as a ``ServoBus``. A reach driver moves the forearm along a
``sim.trajectories.Trajectory`` in sim time: ``start_reach(trajectory)`` (thread-safe),
``reach_active``, ``advance(dt)``.

Time: ``sync()`` advances the world to the injected ``clock`` (steps of at most
``max_step_s``); ``camera.read()`` calls it before rendering, so inside the control loop
sim time follows the loop's clock, and with a fake clock everything is deterministic.

Threads: a GL context belongs to the thread that made it. The World is created by
``connect()`` (either view's ``connect`` connects the arm), so call it from the thread
that renders: the ``ControlLoop`` connects its devices from its own thread.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from core.frame import Frame
from hardware.base import ArmState, Camera, DeviceError, ServoBus, ServoCommand
from hardware.config import SimArmConfig, parse_corruptions

log = logging.getLogger(__name__)

WRIST_LIMITS = (-90.0, 90.0)
#: The most wall time one ``sync()`` simulates; a longer gap (a stall) is skipped.
MAX_CATCH_UP_S = 1.0


class ArmWorld(Protocol):
    """The part of ``sim.world.World`` the arm uses."""

    def set_forearm_pose(
        self, position: np.ndarray, forward: np.ndarray, roll_deg: float = 0.0
    ) -> None: ...

    def set_wrist(self, deg: float) -> None: ...

    def set_gripper(self, closed: bool) -> None: ...

    def step(self, dt: float) -> None: ...

    def wrist_deg(self) -> float: ...

    def gripper_closed(self) -> bool: ...

    def render(self) -> np.ndarray: ...

    def close(self) -> None: ...


class TrajectoryLike(Protocol):
    """The part of ``sim.trajectories.Trajectory`` the reach driver uses."""

    target_slot: int
    t: np.ndarray
    position: np.ndarray
    forward: np.ndarray
    roll_deg: np.ndarray


def _default_world(cfg: SimArmConfig) -> ArmWorld:
    from sim.world import World

    w: ArmWorld = World(
        background=cfg.background,
        permutation=tuple(cfg.permutation),
        undefined=cfg.undefined,
        width=cfg.width,
        height=cfg.height,
    )
    if cfg.lighting != 1.0:
        w.set_lighting(cfg.lighting)  # type: ignore[attr-defined]
    return w


def rest_pose() -> tuple[np.ndarray, np.ndarray]:
    """Forearm pose between reaches: the centre seat, looking at the middle of the row."""
    from sim.scene import SEATS, slot_positions

    pos = np.asarray(SEATS[len(SEATS) // 2], dtype=float)
    aim = slot_positions().mean(axis=0)
    fwd = aim - pos
    return pos, fwd / np.linalg.norm(fwd)


def grasp_angles() -> dict[int, float]:
    """Class index → predefined grasp angle of the defined targets."""
    from sim.scene import DEFINED_TARGETS

    return {i: float(o.grasp_angle_deg) for i, o in enumerate(DEFINED_TARGETS)}


def slot_class(cfg: SimArmConfig, slot: int) -> int:
    """Class index of the object in ``slot`` (negative for undefined objects)."""
    from sim.scene import slot_classes

    return int(slot_classes(cfg.permutation, undefined=cfg.undefined)[slot])


class SimArm:
    def __init__(
        self,
        config: SimArmConfig | None = None,
        *,
        world_factory: Callable[[SimArmConfig], ArmWorld] | None = None,
        clock: Callable[[], float] = time.monotonic,
        rest: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        self.config = config or SimArmConfig()
        self._factory = world_factory or _default_world
        self.clock = clock
        self._rest = rest
        self._world: ArmWorld | None = None
        self._owner: int | None = None
        self._users: set[str] = set()  # views that are connected
        self._lock = threading.Lock()
        self._pending: TrajectoryLike | None = None
        self._reach: TrajectoryLike | None = None
        self._reach_t = 0.0
        self._reach_active = False
        self._reaches = 0
        self._last_sync: float | None = None
        self.sim_time = 0.0
        # servo model
        self._wrist_target = 0.0
        self._wrist_setpoint = 0.0
        self._gripper_cmd = False
        self._frames = 0
        self._corruptions = parse_corruptions(self.config.corruptions)
        self.camera = SimCamera(self)
        self.bus = SimServoBus(self)

    # -- lifetime --------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._world is not None

    def connect(self) -> None:
        if self._world is not None:
            return
        try:
            self._world = self._factory(self.config)
        except Exception as e:
            raise DeviceError(f"simulated arm: cannot build the world: {e}") from e
        self._owner = threading.get_ident()
        pos, fwd = self._rest if self._rest is not None else rest_pose()
        self._rest = (pos, fwd)
        self._world.set_forearm_pose(pos, fwd, 0.0)
        self._world.set_wrist(self._wrist_setpoint)
        self._world.set_gripper(self._gripper_cmd)
        self._last_sync = self.clock()
        log.info("simulated arm ready (%dx%d)", self.config.width, self.config.height)

    def close(self) -> None:
        """Close the world (both views)."""
        self._users.clear()
        w, self._world = self._world, None
        self._last_sync = None
        if w is not None:
            w.close()

    def _attach(self, view: str) -> None:
        self.connect()
        self._users.add(view)

    def _detach(self, view: str) -> None:
        self._users.discard(view)
        if not self._users:
            self.close()

    def _require(self) -> ArmWorld:
        if self._world is None:
            raise DeviceError("simulated arm is not connected")
        return self._world

    # -- reach driver ------------------------------------------------------------------
    def start_reach(self, trajectory: TrajectoryLike) -> None:
        """Begin moving the forearm along ``trajectory`` (from its first frame) on the
        next ``advance``. Safe to call from any thread."""
        if len(trajectory.t) == 0:
            raise ValueError("trajectory has no frames")
        with self._lock:
            self._pending = trajectory
            self._reach_active = True

    def cancel_reach(self) -> None:
        with self._lock:
            self._pending = None
            self._reach = None
            self._reach_active = False

    @property
    def reach_active(self) -> bool:
        return self._reach_active

    @property
    def reach_progress(self) -> float:
        r = self._reach
        if r is None:
            return 0.0 if self._reach_active else 1.0
        span = float(r.t[-1] - r.t[0])
        return 1.0 if span <= 0 else min(1.0, self._reach_t / span)

    @property
    def reach_target_slot(self) -> int | None:
        r = self._pending or self._reach
        return None if r is None else int(r.target_slot)

    @property
    def reaches_started(self) -> int:
        return self._reaches

    def _pose_at(self, r: TrajectoryLike, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        ts = np.asarray(r.t, dtype=float) - float(r.t[0])
        t = min(max(t, 0.0), float(ts[-1]))
        i = int(np.searchsorted(ts, t, side="right")) - 1
        i = max(0, min(i, len(ts) - 1))
        if i >= len(ts) - 1:
            return (
                np.asarray(r.position[-1], float),
                np.asarray(r.forward[-1], float),
                float(r.roll_deg[-1]),
            )
        a = (t - ts[i]) / max(1e-12, ts[i + 1] - ts[i])
        pos = (1 - a) * np.asarray(r.position[i], float) + a * np.asarray(r.position[i + 1], float)
        fwd = (1 - a) * np.asarray(r.forward[i], float) + a * np.asarray(r.forward[i + 1], float)
        n = float(np.linalg.norm(fwd))
        fwd = fwd / n if n > 0 else np.asarray(r.forward[i], float)
        roll = (1 - a) * float(r.roll_deg[i]) + a * float(r.roll_deg[i + 1])
        return pos, fwd, roll

    # -- time --------------------------------------------------------------------------
    def sync(self) -> None:
        """Advance the world to the clock."""
        self._require()
        now = self.clock()
        last = self._last_sync if self._last_sync is not None else now
        gap = now - last
        self._last_sync = now
        if gap <= 0:
            return
        if gap > MAX_CATCH_UP_S:
            log.warning("simulated arm fell %.2f s behind; skipping ahead", gap)
            gap = MAX_CATCH_UP_S
        step = self.config.max_step_s
        while gap > 1e-12:
            dt = min(step, gap)
            self.advance(dt)
            gap -= dt

    def advance(self, dt: float) -> None:
        """Simulate ``dt`` seconds: reach pose, servo speed limit, physics."""
        world = self._require()
        if dt <= 0:
            return
        with self._lock:
            if self._pending is not None:
                self._reach, self._pending = self._pending, None
                self._reach_t = 0.0
                self._reaches += 1
            reach = self._reach
        if reach is not None:
            self._reach_t += dt
            pos, fwd, roll = self._pose_at(reach, self._reach_t)
            world.set_forearm_pose(pos, fwd, roll)
            if self._reach_t >= float(reach.t[-1] - reach.t[0]):
                with self._lock:
                    if self._reach is reach and self._pending is None:
                        self._reach = None
                        self._reach_active = False
        # hobby servo: the pulse setpoint slews at a limited speed
        max_move = self.config.wrist_speed_deg_s * dt
        err = self._wrist_target - self._wrist_setpoint
        self._wrist_setpoint += max(-max_move, min(max_move, err))
        world.set_wrist(self._wrist_setpoint)
        world.set_gripper(self._gripper_cmd)
        world.step(dt)
        self.sim_time += dt

    # -- servo and camera internals --------------------------------------------------------
    def _command(self, cmd: ServoCommand) -> float:
        lo, hi = WRIST_LIMITS
        w = float(cmd.wrist_deg)
        if not math.isfinite(w):
            raise DeviceError(f"simulated arm: wrist command {w} is not a number")
        self._wrist_target = min(hi, max(lo, w))
        self._gripper_cmd = bool(cmd.gripper_closed)
        return self._wrist_target

    def arm_state(self) -> ArmState:
        world = self._require()
        return ArmState(
            wrist_deg=float(world.wrist_deg()),
            wrist_cmd_deg=self._wrist_target,
            gripper_closed=bool(world.gripper_closed()),
            t=self.clock(),
            healthy=True,
        )

    @property
    def settled(self) -> bool:
        """The wrist is within ``settle_deg`` of its target."""
        w = self._require()
        return abs(float(w.wrist_deg()) - self._wrist_target) <= self.config.settle_deg

    def _frame(self) -> Frame:
        world = self._require()
        if self._owner is not None and self._owner != threading.get_ident():
            raise DeviceError(
                "simulated arm: render from the thread that connected it (GL context)"
            )
        self.sync()
        rgb = np.ascontiguousarray(np.asarray(world.render(), dtype=np.uint8)[..., :3])
        self._frames += 1
        if self._corruptions:
            from sim.corruptions import corrupt

            for name, severity in self._corruptions:  # the same draw for a frame index
                rgb = corrupt(rgb, name, severity, seed=(self._frames,))
        return Frame(
            rgb=rgb,
            t=self.clock(),
            source="sim",
            index=self._frames,
            meta={"sim_time": self.sim_time, "reach_active": self._reach_active},
        )


class SimCamera(Camera):
    """The simulated forearm camera (connects the arm)."""

    def __init__(self, arm: SimArm) -> None:
        self.arm = arm

    def connect(self) -> None:
        self.arm._attach("camera")

    def close(self) -> None:
        self.arm._detach("camera")

    def read(self) -> Frame:
        return self.arm._frame()


class SimServoBus(ServoBus):
    """The simulated wrist and gripper servos (connects the arm)."""

    def __init__(self, arm: SimArm) -> None:
        self.arm = arm

    def connect(self) -> None:
        self.arm._attach("bus")

    def close(self) -> None:
        self.arm._detach("bus")

    def apply(self, cmd: ServoCommand) -> ArmState:
        self.arm._require()
        self.arm._command(cmd)
        return self.arm.arm_state()

    def state(self) -> ArmState:
        return self.arm.arm_state()


def describe(arm: SimArm) -> dict[str, Any]:
    """A small status dict for consoles."""
    return {
        "sim_time": arm.sim_time,
        "reach_active": arm.reach_active,
        "reach_progress": arm.reach_progress,
        "reach_target_slot": arm.reach_target_slot,
        "connected": arm.connected,
    }
