"""Rendering the frames and label columns of planned trials, in this process or in a pool
of worker processes."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

import numpy as np

from sim import scene
from sim.artifacts import FrameContext, apply_artifact, draw_artifacts
from sim.dataset.plan import TrialSpec, make_trajectory, trial_rng
from sim.dataset.storage import encode_frames
from sim.presets import Preset
from sim.trajectories import Layout, Trajectory


class WorldLike(Protocol):
    """The part of ``sim.world.World`` the generator uses."""

    def configure(self, background: str, permutation: tuple[int, ...], undefined: bool) -> None: ...

    def set_forearm_pose(
        self, position: np.ndarray, forward: np.ndarray, roll_deg: float = 0.0
    ) -> None: ...

    def render(self) -> np.ndarray: ...

    def close(self) -> None: ...


WorldFactory = Callable[[int], WorldLike]


def _default_world(size: int) -> WorldLike:
    from sim.world import World

    w: WorldLike = World(width=size, height=size)
    return w


def render_trial(
    world: WorldLike,
    spec: TrialSpec,
    traj: Trajectory,
    rng: np.random.Generator,
    layout: Layout,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Render every frame of ``traj`` with its artifacts; returns frames and label columns."""
    world.configure(spec.background, spec.permutation, spec.undefined)
    n = len(traj)
    artifacts = draw_artifacts(n, spec.artifact_rate, rng)
    classes = scene.slot_classes(spec.permutation, undefined=spec.undefined)
    obj = scene.scene_objects(spec.permutation, undefined=spec.undefined)[spec.target_slot]
    centre = scene.slot_positions()[spec.target_slot] + np.array([0.0, 0.0, obj.height / 2.0])
    distance = np.linalg.norm(traj.position - centre[None, :], axis=1)
    frames: np.ndarray | None = None
    for i in range(n):
        pos, fwd, roll = traj.position[i], traj.forward[i], float(traj.roll_deg[i])
        world.set_forearm_pose(pos, fwd, roll)
        img = np.asarray(world.render())
        kind = str(artifacts[i])
        if kind != "none":

            def rerender(d: np.ndarray, pos: np.ndarray = pos, roll: float = roll) -> np.ndarray:
                world.set_forearm_pose(pos, d, roll)
                return np.asarray(world.render())

            ctx = FrameContext(
                forward=fwd,
                velocity=traj.velocity[i],
                roll_deg=roll,
                distance=float(distance[i]),
                fps=traj.fps,
                fovy_deg=layout.fovy_deg,
                render=rerender,
            )
            img = apply_artifact(kind, img, rng, ctx)
        if frames is None:
            frames = np.empty((n, *img.shape), dtype=np.uint8)
        frames[i] = img
    assert frames is not None
    cls = classes[spec.target_slot]
    if spec.kind == "grtj":
        path = f"seat{spec.seat}-{spec.orientation}"
    else:
        path = str(traj.meta.get("path", ""))
    vel = traj.velocity.astype(np.float32)
    labels: dict[str, np.ndarray] = {
        "trial": np.full(n, spec.index, dtype=np.int32),
        "step": np.arange(n, dtype=np.int32),
        "time": traj.t.astype(np.float32),
        "target": np.full(n, cls if cls >= 0 else -1, dtype=np.int16),
        "target_name": np.full(n, obj.name, dtype="<U16"),
        "target_defined": np.full(n, cls >= 0, dtype=bool),
        "target_slot": np.full(n, spec.target_slot, dtype=np.int8),
        "segment": traj.segment.astype("<U1"),
        "evident": traj.evident.astype(bool),
        "distance": distance.astype(np.float32),
        "vel_x": vel[:, 0],
        "vel_y": vel[:, 1],
        "vel_z": vel[:, 2],
        "speed": np.linalg.norm(vel, axis=1).astype(np.float32),
        "background": np.full(n, spec.background, dtype="<U8"),
        "permutation": np.full(n, "".join(str(c) for c in spec.permutation), dtype="<U4"),
        "undefined": np.full(n, spec.undefined, dtype=bool),
        "artifact": artifacts.astype("<U12"),
        "kind": np.full(n, spec.kind, dtype="<U4"),
        "path": np.full(n, path, dtype="<U20"),
        "cam_x": traj.position[:, 0].astype(np.float32),
        "cam_y": traj.position[:, 1].astype(np.float32),
        "cam_z": traj.position[:, 2].astype(np.float32),
        "fwd_x": traj.forward[:, 0].astype(np.float32),
        "fwd_y": traj.forward[:, 1].astype(np.float32),
        "fwd_z": traj.forward[:, 2].astype(np.float32),
        "roll": traj.roll_deg.astype(np.float32),
    }
    return frames, labels


_WORKER: dict[str, Any] = {}


def _render_encoded(
    world: WorldLike, spec: TrialSpec, seed: int, preset: Preset, layout: Layout
) -> tuple[list[bytes] | np.ndarray, dict[str, np.ndarray]]:
    rng = trial_rng(seed, spec)
    traj = make_trajectory(spec, rng, layout, preset.fps)
    frames, labels = render_trial(world, spec, traj, rng, layout)
    return encode_frames(frames, preset.storage, preset.jpeg_quality), labels


def _worker_init(factory: WorldFactory, preset: Preset, layout: Layout) -> None:
    _WORKER["world"] = factory(preset.size)
    _WORKER["preset"], _WORKER["layout"] = preset, layout


def _worker_trial(
    job: tuple[TrialSpec, int],
) -> tuple[list[bytes] | np.ndarray, dict[str, np.ndarray]]:
    spec, seed = job
    return _render_encoded(_WORKER["world"], spec, seed, _WORKER["preset"], _WORKER["layout"])


class _Renderer:
    """Renders trials in order, in this process or in a pool of worker processes.

    The world (or the pool) is created on first use, so a run that only skips
    complete splits renders nothing.
    """

    def __init__(self, factory: WorldFactory, preset: Preset, layout: Layout, workers: int) -> None:
        self.factory, self.preset, self.layout, self.workers = factory, preset, layout, workers
        self._world: WorldLike | None = None
        self._pool: Any = None

    def trials(
        self, specs: Sequence[TrialSpec], seed: int
    ) -> Iterator[tuple[list[bytes] | np.ndarray, dict[str, np.ndarray]]]:
        if self.workers == 1:
            if self._world is None:
                self._world = self.factory(self.preset.size)
            for spec in specs:
                yield _render_encoded(self._world, spec, seed, self.preset, self.layout)
            return
        if self._pool is None:
            import multiprocessing as mp

            self._pool = mp.get_context("spawn").Pool(
                self.workers,
                initializer=_worker_init,
                initargs=(self.factory, self.preset, self.layout),
            )
        yield from self._pool.imap(_worker_trial, [(s, seed) for s in specs], chunksize=1)

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None
