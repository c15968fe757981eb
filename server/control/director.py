"""The demo's simulated user: turns the operator's ``select_target`` /
``scripted_run`` / ``stop_run`` requests into human-like reaches of the simulated arm
(``sim.trajectories.human_trial``) while the recognizer runs on its forearm camera.

Needs no HTTP: :class:`~server.runtime.console.Console` owns one when the arm is simulated.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from server.wire.protocol import NO_REACH, Reach, ScriptedRun, SelectTarget, StopRun, TargetInfo

log = logging.getLogger(__name__)


def default_targets() -> list[TargetInfo]:
    """The defined objects of the simulated scene, class index = position."""
    from sim.scene import DEFINED_TARGETS

    return [
        TargetInfo(index=i, name=o.name, grasp_angle_deg=float(o.grasp_angle_deg))
        for i, o in enumerate(DEFINED_TARGETS)
    ]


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
