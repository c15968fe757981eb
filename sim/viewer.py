"""A Viser 3-D view of the world, built from the scene description, playing reaches.

The scene (floor, table, targets, the background's clutter) comes from ``sim.scene``:
the same parts that ``sim.mjcf`` turns into MuJoCo geoms become triangle meshes here
(:func:`part_mesh`). The arm (forearm, hand turned by the wrist, fingers) and the
forearm camera's frustum, showing the rendered image, follow a trajectory:
``sim.trajectories.synthetic_trial`` (segmented SyTj reaches) or
:func:`straight_approach` (a straight line from a seat to the target).

Offline: viser 1.1.1 ships its web client prebuilt (``viser/client/build/index.html``)
and, for a non-editable install, only checks that this file exists; it never runs
Node/npm then. :func:`check_viser_offline` refuses to start when the prebuilt client is
missing instead of letting viser try to build (and download) it.

Threads: the ``World`` that renders the camera image is created and used by the thread
that calls :func:`run_viewer`; viser serves clients from its own threads.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from core.errors import UserError
from sim import scene as S
from sim.geometry import mat_to_quat
from sim.meshes import part_mesh, rgb255

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- geometry


def _yaw_mat(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class SceneMesh:
    """One coloured triangle mesh of the viewer scene, in world coordinates."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    color: tuple[int, int, int]


def scene_meshes(
    background: str, permutation: tuple[int, ...], *, undefined: bool
) -> list[SceneMesh]:
    """Every static mesh of a configuration: floor, table, targets and clutter."""
    bg = S.background(background)
    out: list[SceneMesh] = []
    hx, hy = S.ROOM_SIZE[0] / 2, S.ROOM_SIZE[1] / 2
    floor = S.Part("box", (hx, hy, 0.005), (0.0, 0.0, -0.005))
    v, f = part_mesh(floor)
    out.append(SceneMesh("/room/floor", v, f, rgb255((*bg.floor.rgb1, 1.0))))
    tx, ty = S.TABLE_SIZE[0] / 2, S.TABLE_SIZE[1] / 2
    top = S.Part(
        "box", (tx, ty, S.TABLE_THICKNESS / 2), (0, 0, S.TABLE_TOP_Z - S.TABLE_THICKNESS / 2)
    )
    v, f = part_mesh(top)
    out.append(SceneMesh("/table/top", v, f, rgb255((*bg.table.rgb1, 1.0))))
    leg_h = (S.TABLE_TOP_Z - S.TABLE_THICKNESS) / 2
    for i, (sx, sy) in enumerate(((-1, -1), (-1, 1), (1, -1), (1, 1))):
        leg = S.Part("box", (0.025, 0.025, leg_h), (sx * (tx - 0.05), sy * (ty - 0.05), leg_h))
        v, f = part_mesh(leg)
        out.append(SceneMesh(f"/table/leg{i}", v, f, rgb255((*bg.table.rgb2, 1.0))))
    slots = S.slot_positions()
    for slot, obj in enumerate(S.scene_objects(permutation, undefined=undefined)):
        for k, part in enumerate(obj.parts()):
            v, f = part_mesh(part)
            out.append(
                SceneMesh(f"/objects/slot{slot}_{obj.name}/p{k}", v + slots[slot], f,
                          rgb255(part.rgba or obj.rgba))
            )  # fmt: skip
    for item in bg.clutter:
        rot = _yaw_mat(item.yaw_deg)
        for k, part in enumerate(item.parts):
            v, f = part_mesh(part)
            v = v @ rot.T + np.asarray(item.pos)
            out.append(
                SceneMesh(f"/clutter/{item.name}/p{k}", v.astype(np.float32), f,
                          rgb255(part.rgba or item.rgba))
            )  # fmt: skip
    return out


# --------------------------------------------------------------------------- trajectories


class Reach(Protocol):
    """What the viewer plays (``sim.trajectories.Trajectory`` has these fields)."""

    t: np.ndarray
    position: np.ndarray
    forward: np.ndarray
    roll_deg: np.ndarray
    segment: np.ndarray
    target_slot: int


@dataclass
class StraightReach:
    """A straight-line reach (the fallback when ``sim.trajectories`` is not available)."""

    target_slot: int
    t: np.ndarray
    position: np.ndarray
    forward: np.ndarray
    roll_deg: np.ndarray
    segment: np.ndarray
    meta: dict[str, object] = field(default_factory=dict)


def straight_approach(
    slot: int, *, seat: int = 1, n: int = 60, fps: float = 30.0, stop_distance: float = 0.17
) -> StraightReach:
    """Move the camera from seat ``seat`` straight towards the object in ``slot`` with a
    smooth (minimum-jerk) speed profile, looking at it, stopping ``stop_distance`` short
    of its centre. Segment "A" for the first 60 %, "E" (evident) after."""
    if not 0 <= slot < S.N_SLOTS:
        raise ValueError(f"slot must be 0..{S.N_SLOTS - 1}, got {slot}")
    aim = S.slot_positions()[slot] + np.array([0.0, 0.0, 0.06])
    start = np.asarray(S.SEATS[seat % len(S.SEATS)], dtype=np.float64)
    d = aim - start
    dist = float(np.linalg.norm(d))
    end = start + d * (1 - stop_distance / dist)
    tau = np.linspace(0.0, 1.0, n)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    pos = start + s[:, None] * (end - start)
    fwd = aim - pos
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    seg = np.where(tau < 0.6, "A", "E")
    return StraightReach(slot, tau * (n - 1) / fps, pos, fwd, np.zeros(n), seg)


def make_reach(kind: str, slot: int, rng: np.random.Generator) -> Reach:
    """A reach towards ``slot``: "synthetic" uses ``sim.trajectories`` when available."""
    if kind == "synthetic":
        try:
            from sim.trajectories import synthetic_trial
        except ImportError:
            log.warning("sim.trajectories is not available; playing straight reaches")
        else:
            traj: Reach = synthetic_trial(slot, rng, allow_f=False)
            return traj
    return straight_approach(slot, seat=int(rng.integers(len(S.SEATS))))


# --------------------------------------------------------------------------- viser


def check_viser_offline(alternative: str = "") -> Path:
    """Path of viser's prebuilt client; UserError if viser would have to build it (the
    message ends with ``alternative``, e.g. "or pass --no-viser", when given)."""
    import viser
    from viser import _client_autobuild

    index = Path(viser.__file__).parent / "client" / "build" / "index.html"
    if _client_autobuild._is_editable_install() or not index.exists():
        raise UserError(
            "the installed viser has no prebuilt web client (it would try to build it with "
            "Node and download packages); reinstall the pinned viser wheel"
            + (f", {alternative}" if alternative else "")
        )
    return index


@dataclass(frozen=True)
class ViewerOptions:
    host: str = "127.0.0.1"
    port: int = 8080
    background: str = "bg0"
    permutation: tuple[int, int, int, int] = (0, 1, 2, 3)
    undefined: bool = False
    trajectory: str = "synthetic"
    loops: int = 0
    speed: float = 1.0
    image_size: int = 160
    seed: int = 0


def _camera_frustum_quat(rot: np.ndarray) -> np.ndarray:
    """Viser frustums use OpenCV axes (+z forward, +x right, +y down)."""
    f, left, up = rot[:, 0], rot[:, 1], rot[:, 2]
    return mat_to_quat(np.stack([-left, -up, f], axis=1))


def add_scene(server: Any, opts: ViewerOptions) -> None:
    """Add the static scene (from the scene description) to a viser server."""
    server.scene.set_up_direction("+z")
    # Start where the MuJoCo overview camera is: behind the user, looking at the slots.
    from sim.mjcf import OVERVIEW_POS, OVERVIEW_TARGET

    server.initial_camera.position = OVERVIEW_POS
    server.initial_camera.look_at = OVERVIEW_TARGET
    for m in scene_meshes(opts.background, opts.permutation, undefined=opts.undefined):
        server.scene.add_mesh_simple(m.name, m.vertices, m.faces, color=m.color)


def _add_arm(server: Any) -> tuple[Any, Any, Any, list[Any]]:
    from sim import mjcf

    fa = mjcf.FOREARM_LENGTH / 2
    arm = server.scene.add_frame("/arm", show_axes=False)
    v, f = part_mesh(S.Part("capsule", (0.035, fa), quat=(0.70710678, 0.0, 0.70710678, 0.0)))
    server.scene.add_mesh_simple("/arm/forearm", v, f, color=(80, 80, 85))
    hand = server.scene.add_frame("/arm/hand", show_axes=False, position=(mjcf.WRIST_OFFSET, 0, 0))
    v, f = part_mesh(S.Part("box", (0.02, 0.045, 0.03), (0.02, 0.0, 0.0)))
    server.scene.add_mesh_simple("/arm/hand/palm", v, f, color=(70, 70, 75))
    fingers = []
    for side in ("left", "right"):
        fr = server.scene.add_frame(f"/arm/hand/{side}", show_axes=False)
        v, f = part_mesh(S.Part("box", (0.03, 0.006, 0.022), (0.07, 0.0, 0.0)))
        server.scene.add_mesh_simple(f"/arm/hand/{side}/finger", v, f, color=(60, 60, 60))
        fingers.append(fr)
    frustum = server.scene.add_camera_frustum(
        "/arm/camera", fov=math.radians(mjcf.CAMERA_FOVY_DEG), aspect=1.0, scale=0.08,
        color=(255, 140, 0), wxyz=_camera_frustum_quat(np.eye(3)),
    )  # fmt: skip
    return arm, hand, frustum, fingers


def run_viewer(
    opts: ViewerOptions,
    *,
    stop: threading.Event | None = None,
    on_ready: Callable[[int], None] | None = None,
) -> int:
    """Serve the viewer and play reaches until ``opts.loops`` are done, ``stop`` is set or
    Ctrl-C. Returns the number of reaches played. ``on_ready(port)`` is called once the
    scene is served."""
    check_viser_offline()
    import viser

    from sim.world import World

    stop = stop or threading.Event()
    rng = np.random.default_rng(opts.seed)
    server = viser.ViserServer(host=opts.host, port=opts.port, verbose=False)
    played = 0
    try:
        add_scene(server, opts)
        arm, hand, frustum, fingers = _add_arm(server)
        status = server.gui.add_markdown("starting")
        size = opts.image_size
        image = server.gui.add_image(np.zeros((size, size, 3), np.uint8), label="forearm camera")
        print(f"viewer at http://{opts.host}:{server.get_port()} (Ctrl-C to stop)")
        if on_ready is not None:
            on_ready(int(server.get_port()))
        with World(
            opts.background, opts.permutation, undefined=opts.undefined, width=size, height=size
        ) as world:
            objects = world.objects
            while not stop.is_set() and (opts.loops == 0 or played < opts.loops):
                slot = played % S.N_SLOTS
                reach = make_reach(opts.trajectory, slot, rng)
                angle = objects[slot].grasp_angle_deg
                world.set_wrist(0.0)
                world.set_gripper(False)
                world.step(0.5)
                times = np.asarray(reach.t)
                for i in range(len(times)):
                    if stop.is_set():
                        break
                    dt = float(times[i] - times[i - 1]) if i else 0.0
                    seg = str(reach.segment[i])
                    if seg == "E":
                        world.set_wrist(angle)
                    if i == len(times) - 1:
                        world.set_gripper(True)
                    world.set_forearm_pose(
                        reach.position[i], reach.forward[i], float(reach.roll_deg[i])
                    )
                    world.step(max(dt, 1e-3))
                    _update_arm(world, arm, hand, frustum, fingers, reach, i)
                    image.image = world.render()
                    status.content = (
                        f"**target** slot {slot} ({objects[slot].name}, grasp {angle:+.0f}°)  \n"
                        f"**segment** {seg}  **wrist** {world.wrist_deg():+.0f}°  "
                        f"**gripper** {'closed' if world.gripper_closed() else 'open'}"
                    )
                    stop.wait(dt / opts.speed)
                played += 1
                # Hold the closed gripper at the end of the reach for a moment.
                for _ in range(15):
                    if stop.is_set():
                        break
                    world.step(1 / 30)
                    _update_arm(world, arm, hand, frustum, fingers, reach, len(times) - 1)
                    stop.wait(1 / 30 / opts.speed)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return played


def _update_arm(
    world: Any, arm: Any, hand: Any, frustum: Any, fingers: list[Any], reach: Reach, i: int
) -> None:
    from sim.world import frame_from_forward

    rot = frame_from_forward(reach.forward[i], float(reach.roll_deg[i]))
    arm.position = np.asarray(reach.position[i], dtype=np.float64)
    arm.wxyz = mat_to_quat(rot)
    w = math.radians(world.wrist_deg())
    hand.wxyz = np.array([math.cos(w / 2), math.sin(w / 2), 0.0, 0.0])
    opening = world.gripper_opening()
    fingers[0].position = (0.0, opening + 0.006, 0.0)
    fingers[1].position = (0.0, -opening - 0.006, 0.0)
