"""``World``: the MuJoCo scene with the forearm camera, the wrist and the gripper.

One compiled model holds every background and target (see ``sim.mjcf``), so
:meth:`World.configure` (background, permutation, UdTg) only rewrites a few model
fields: switching scenes costs well under a millisecond and never recompiles.

Threads: the offscreen GL context is created by the thread that constructs the
``World`` and belongs to it; call :meth:`World.render` / :meth:`World.render_segmentation`
from that thread only (others get a ``RuntimeError``). Make one ``World`` per worker
thread or process. Physics calls (:meth:`World.step`, poses) have no such restriction
but are not locked: use one thread per ``World``.
"""

from __future__ import annotations

import copy
import logging
import math
import os
import threading
from collections.abc import Sequence
from functools import lru_cache

# PyOpenGL (imported by MuJoCo's EGL backend) logs an INFO line about an optional
# accelerator module at import time; it is noise for every command.
logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim import mjcf  # noqa: E402
from sim import scene as S  # noqa: E402

log = logging.getLogger(__name__)

#: Servo slew rate of the wrist (a hobby servo turns 60° in about 0.15 s).
WRIST_SPEED_DEG_S = 400.0


@lru_cache(maxsize=4)
def _template(size: int, offsamples: int, plane_floor: bool) -> mujoco.MjModel:
    model = mjcf.compile_model(
        width=size, height=size, offsamples=offsamples, plane_floor=plane_floor
    )
    assert isinstance(model, mujoco.MjModel)
    return model


def frame_from_forward(forward: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    """3×3 rotation whose columns are forward, left, up for a forearm looking along
    ``forward`` and rolled by ``roll_deg`` about it (positive: clockwise as seen from
    behind). For zero roll "up" is the world +z made perpendicular to ``forward``."""
    f = np.asarray(forward, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(f))
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"forward must be a non-zero 3-vector, got {forward!r}")
    f = f / n
    ref = np.array([0.0, 0.0, 1.0])
    up = ref - f * float(f @ ref)
    if np.linalg.norm(up) < 1e-6:  # looking straight up or down: use +y as "up"
        ref = np.array([0.0, 1.0, 0.0])
        up = ref - f * float(f @ ref)
    up /= np.linalg.norm(up)
    r = math.radians(roll_deg)
    # Rotating "up" by +r about f (right-hand rule) turns it towards -left: clockwise
    # from behind the forearm.
    up = up * math.cos(r) + np.cross(f, up) * math.sin(r)
    left = np.cross(up, f)
    return np.stack([f, left, up], axis=1)


def _gl_context_class() -> type:
    """MuJoCo's GL context class for the backend ``MUJOCO_GL`` asks for.

    MuJoCo chooses its backend when it is first imported; if that happened before
    ``sim`` set ``MUJOCO_GL=egl`` (e.g. ``import mujoco`` first in a script) it picked
    GLFW, which needs a display. Use the requested headless backend directly then."""
    import importlib
    import sys

    from mujoco import gl_context

    cls: type = gl_context.GLContext
    want = os.environ.get("MUJOCO_GL", "").lower().strip()
    if sys.platform.startswith("linux") and want in ("egl", "osmesa"):
        if not cls.__module__.startswith(f"mujoco.{want}"):
            cls = importlib.import_module(f"mujoco.{want}").GLContext
    return cls


class Offscreen:
    """An offscreen GL context + MuJoCo render context, owned by one thread."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        GLContext = _gl_context_class()

        self.thread = threading.get_ident()
        self.width, self.height = width, height
        try:
            self.gl = GLContext(width, height)
            self.gl.make_current()
            self.ctx: mujoco.MjrContext | None = mujoco.MjrContext(
                model, mujoco.mjtFontScale.mjFONTSCALE_100.value
            )
        except Exception as e:  # mujoco.FatalError or a GL platform error
            backend = os.environ.get("MUJOCO_GL", "(unset)")
            raise RuntimeError(
                f"cannot create an offscreen OpenGL context (MUJOCO_GL={backend}): {e}. "
                "Set MUJOCO_GL=egl before anything imports mujoco (importing sim first does "
                "this) and install the EGL/Mesa libraries (make setup)"
            ) from e
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.ctx)
        self.scene = mujoco.MjvScene(model, maxgeom=2000)
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self.rgb = np.empty((height, width, 3), dtype=np.uint8)

    def check_thread(self) -> None:
        if threading.get_ident() != self.thread:
            raise RuntimeError(
                "World.render called from a thread that did not create the World; its GL "
                "context belongs to the creating thread (make one World per thread)"
            )

    def draw(self) -> np.ndarray:
        """Render the current scene and return the (H, W, 3) pixels, top row first."""
        if self.ctx is None:
            raise RuntimeError("World is closed")
        self.check_thread()
        self.gl.make_current()
        mujoco.mjr_render(self.rect, self.scene, self.ctx)
        mujoco.mjr_readPixels(self.rgb, None, self.rect, self.ctx)
        return self.rgb[::-1].copy()

    def draw_labels(self, geom_label: np.ndarray) -> np.ndarray:
        """Render the current scene with MuJoCo's segmentation colours and return int32
        (H, W): ``geom_label[g]`` for the model geom ``g`` seen at each pixel, −1 where
        there is none (or it is not a model geom)."""
        flags = self.scene.flags
        old_seg = flags[mujoco.mjtRndFlag.mjRND_SEGMENT]
        old_id = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR]
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            px = self.draw().astype(np.int64)
        finally:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = old_seg
            flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = old_id
        segid = px[..., 0] + (px[..., 1] << 8) + (px[..., 2] << 16)
        # segid 0 is "nothing"; segid k is scene geom k-1.
        n = self.scene.ngeom
        lut = np.full(n + 2, -1, dtype=np.int32)
        for k in range(n):
            g = self.scene.geoms[k]
            if g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lut[g.segid + 1] = geom_label[g.objid]
        segid = np.where((segid >= 0) & (segid < n + 2), segid, 0)
        return lut[segid]

    def close(self) -> None:
        if self.ctx is not None:
            self.gl.make_current()
            self.ctx.free()
            self.ctx = None
            self.gl.free()


class World:
    """The simulated room, table, objects and arm, rendered from the forearm camera."""

    def __init__(
        self,
        background: str = "bg0",
        permutation: Sequence[int] = (0, 1, 2, 3),
        *,
        undefined: bool = False,
        width: int = 224,
        height: int = 224,
        shadows: bool = False,
        reflections: bool = False,
        antialias: bool = False,
    ) -> None:
        if width < 8 or height < 8 or width > 4096 or height > 4096:
            raise ValueError(f"image size must be 8..4096 pixels, got {width}x{height}")
        # Reflections need a plane floor (slower to draw), so they get their own model.
        self._model = copy.copy(
            _template(max(width, height), 4 if antialias else 0, bool(reflections))
        )
        self._data = mujoco.MjData(self._model)
        m = self._model
        self._width, self._height = width, height
        self._shadows, self._reflections = shadows, reflections

        def gid(name: str) -> int:
            i = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name))
            if i < 0:
                raise KeyError(name)
            return i

        def body_geoms(body: str) -> np.ndarray:
            b = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body))
            return np.flatnonzero(m.geom_bodyid == b)

        self._floor = gid("floor")
        self._walls = np.array([gid(n) for n in ("wall_n", "wall_s", "wall_e", "wall_w")])
        self._table = body_geoms("table")
        self._mat = {
            (role, b): int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, f"mat_{role}_{b}"))
            for role in ("floor", "wall", "table")
            for b in S.BACKGROUNDS
        }
        all_objs = S.DEFINED_TARGETS + S.UNDEFINED_TARGETS
        self._obj_body = {
            o.name: int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, mjcf.object_body_name(o)))
            for o in all_objs
        }
        self._obj_geoms = {o.name: body_geoms(mjcf.object_body_name(o)) for o in all_objs}
        self._clutter_geoms = {
            b: np.concatenate(
                [body_geoms(mjcf.clutter_body_name(b, it)) for it in S.background(b).clutter]
            )
            for b in S.BACKGROUNDS
        }
        self._lights = {
            b: np.array(
                [
                    int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_LIGHT, f"light_{b}_{i}"))
                    for i in range(len(S.background(b).lights))
                ]
            )
            for b in S.BACKGROUNDS
        }
        self._base_diffuse = m.light_diffuse.copy()
        self._base_specular = m.light_specular.copy()
        self._cam = {
            "forearm": int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "forearm_cam")),
            "overview": int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "overview")),
        }
        self._wrist_q = int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wrist")])
        self._finger_q = [
            int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"finger_{s}")])
            for s in ("left", "right")
        ]
        self._wrist_act = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "wrist_servo"))
        self._finger_act = [
            int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"finger_{s}_servo"))
            for s in ("left", "right")
        ]
        self._geom_slot = np.full(m.ngeom + 1, -1, dtype=np.int32)
        self._wrist_target = 0.0
        self._gripper_cmd = False
        self._light_scale = 1.0
        self._cfg: mjcf.Configuration | None = None

        self._opt_forearm = mujoco.MjvOption()
        self._opt_forearm.geomgroup[:] = 0
        self._opt_forearm.geomgroup[mjcf.SCENE_GROUP] = 1
        self._opt_forearm.sitegroup[:] = 0
        self._opt_overview = mujoco.MjvOption()
        self._opt_overview.geomgroup[:] = 0
        self._opt_overview.geomgroup[mjcf.SCENE_GROUP] = 1
        self._opt_overview.geomgroup[mjcf.ARM_GROUP] = 1
        self._opt_overview.sitegroup[:] = 0
        self._mjv_cam = mujoco.MjvCamera()
        self._mjv_cam.type = mujoco.mjtCamera.mjCAMERA_FIXED

        self._gfx = Offscreen(m, width, height)
        self._gfx.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        self._gfx.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(reflections)
        self._gfx.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        self._gfx.scene.flags[mujoco.mjtRndFlag.mjRND_HAZE] = False

        self.configure(background, permutation, undefined)
        self.set_forearm_pose(np.array(S.SEATS[1]), np.array([0.0, 1.0, -0.4]))
        self._data.qpos[self._finger_q] = mjcf.FINGER_OPEN
        self._data.ctrl[self._finger_act] = mjcf.FINGER_OPEN
        self._dirty = True

    # ------------------------------------------------------------------ configuration

    @property
    def model(self) -> mujoco.MjModel:
        return self._model

    @property
    def data(self) -> mujoco.MjData:
        return self._data

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of rendered images."""
        return self._width, self._height

    @property
    def background(self) -> str:
        assert self._cfg is not None
        return self._cfg.background

    @property
    def permutation(self) -> tuple[int, int, int, int]:
        assert self._cfg is not None
        return self._cfg.permutation

    @property
    def undefined(self) -> bool:
        assert self._cfg is not None
        return self._cfg.undefined

    def configure(
        self, background: str, permutation: Sequence[int], undefined: bool = False
    ) -> None:
        """Switch background / placement / UdTg in place (no recompilation).

        A change of configuration resets the lighting scale to 1 (asking for the current
        one changes nothing). Raises ValueError for an unknown background or a
        permutation that is not an ordering of 0..3.
        """
        cfg = mjcf.Configuration.make(background, permutation, undefined)
        if cfg == self._cfg:
            return
        m = self._model
        b = cfg.background
        m.geom_matid[self._floor] = self._mat[("floor", b)]
        m.geom_matid[self._walls] = self._mat[("wall", b)]
        m.geom_matid[self._table] = self._mat[("table", b)]
        for bb, geoms in self._clutter_geoms.items():
            m.geom_group[geoms] = mjcf.SCENE_GROUP if bb == b else mjcf.HIDDEN_GROUP
        for bb, lights in self._lights.items():
            m.light_active[lights] = bb == b
        self._objects = S.scene_objects(cfg.permutation, undefined=cfg.undefined)
        slots = S.slot_positions()
        self._geom_slot[:] = -1
        live = {o.name: i for i, o in enumerate(self._objects)}
        for name, body in self._obj_body.items():
            geoms = self._obj_geoms[name]
            if name in live:
                m.body_pos[body] = slots[live[name]]
                m.geom_group[geoms] = mjcf.SCENE_GROUP
                self._geom_slot[geoms] = live[name]
            else:
                m.body_pos[body] = (0.0, 0.0, mjcf.PARK_Z)
                m.geom_group[geoms] = mjcf.HIDDEN_GROUP
        self._cfg = cfg
        self.set_lighting(1.0)
        self._dirty = True

    @property
    def objects(self) -> list[S.ObjectSpec]:
        """The object in each slot."""
        return list(self._objects)

    def object_positions(self) -> np.ndarray:
        """(4, 3) world xyz of each slot's object centre (half its height above the top)."""
        pos = S.slot_positions().copy()
        pos[:, 2] += np.array([o.height / 2 for o in self._objects])
        return pos

    def set_lighting(self, scale: float) -> None:
        """Multiply the current background's light intensities (and ambient) by ``scale``."""
        if not np.isfinite(scale) or scale < 0:
            raise ValueError(f"lighting scale must be a non-negative number, got {scale}")
        assert self._cfg is not None
        m = self._model
        lights = self._lights[self._cfg.background]
        m.light_diffuse[lights] = self._base_diffuse[lights] * scale
        m.light_specular[lights] = self._base_specular[lights] * scale
        amb = np.asarray(S.background(self._cfg.background).ambient) * scale
        m.vis.headlight.ambient[:] = np.clip(amb, 0.0, 1.0)
        self._light_scale = float(scale)

    # ------------------------------------------------------------------ the arm

    def set_forearm_pose(
        self, position: np.ndarray, forward: np.ndarray, roll_deg: float = 0.0
    ) -> None:
        """Put the camera (forearm centre) at ``position`` looking along ``forward``."""
        p = np.asarray(position, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(p)):
            raise ValueError(f"position must be finite, got {position!r}")
        rot = frame_from_forward(forward, roll_deg)
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, rot.ravel())
        self._data.mocap_pos[0] = p
        self._data.mocap_quat[0] = q
        self._dirty = True

    def look_at(self, position: np.ndarray, target: np.ndarray, roll_deg: float = 0.0) -> None:
        """Convenience: forearm at ``position`` looking at the point ``target``."""
        p = np.asarray(position, dtype=np.float64)
        self.set_forearm_pose(p, np.asarray(target, dtype=np.float64) - p, roll_deg)

    def set_wrist(self, deg: float) -> None:
        """Command the wrist servo (clamped to ``WRIST_RANGE_DEG``); :meth:`step` moves it."""
        lo, hi = S.WRIST_RANGE_DEG
        self._wrist_target = float(np.clip(deg, lo, hi))

    def set_gripper(self, closed: bool) -> None:
        """Command the gripper open or closed; :meth:`step` moves the fingers."""
        self._gripper_cmd = bool(closed)
        target = mjcf.FINGER_CLOSED if closed else mjcf.FINGER_OPEN
        self._data.ctrl[self._finger_act] = target

    def step(self, dt: float) -> None:
        """Advance physics by ``dt`` seconds: the wrist servo slews towards its command
        at ``WRIST_SPEED_DEG_S`` and the position actuators track it."""
        if dt < 0 or not np.isfinite(dt):
            raise ValueError(f"dt must be a non-negative number of seconds, got {dt}")
        ts = float(self._model.opt.timestep)
        n = max(1, round(dt / ts)) if dt > 0 else 0
        max_step = math.radians(WRIST_SPEED_DEG_S) * ts
        target = math.radians(self._wrist_target)
        for _ in range(n):
            c = float(self._data.ctrl[self._wrist_act])
            self._data.ctrl[self._wrist_act] = c + float(np.clip(target - c, -max_step, max_step))
            mujoco.mj_step(self._model, self._data)
        self._dirty = True

    def wrist_deg(self) -> float:
        """Measured wrist joint angle in degrees."""
        return math.degrees(float(self._data.qpos[self._wrist_q]))

    def gripper_closed(self) -> bool:
        """True when the fingers are (mostly) closed, from the joint positions."""
        opening = float(np.mean(self._data.qpos[self._finger_q]))
        return opening < (mjcf.FINGER_OPEN + mjcf.FINGER_CLOSED) / 2

    def gripper_opening(self) -> float:
        """Mean finger opening in metres (distance of each finger from the centre)."""
        return float(np.mean(self._data.qpos[self._finger_q]))

    # ------------------------------------------------------------------ rendering

    def _sync(self) -> None:
        if self._dirty:
            mujoco.mj_kinematics(self._model, self._data)
            mujoco.mj_camlight(self._model, self._data)
            self._dirty = False

    def _update_scene(self, camera: str) -> None:
        if camera not in self._cam:
            raise ValueError(f"unknown camera {camera!r}; choose one of {', '.join(self._cam)}")
        self._sync()
        self._mjv_cam.fixedcamid = self._cam[camera]
        opt = self._opt_forearm if camera == "forearm" else self._opt_overview
        mujoco.mjv_updateScene(
            self._model,
            self._data,
            opt,
            None,
            self._mjv_cam,
            mujoco.mjtCatBit.mjCAT_ALL.value,
            self._gfx.scene,
        )

    def render(self, camera: str = "forearm") -> np.ndarray:
        """uint8 (H, W, 3) image from ``camera`` ("forearm" or "overview")."""
        self._gfx.check_thread()
        self._update_scene(camera)
        return self._gfx.draw()

    def render_segmentation(self, camera: str = "forearm") -> np.ndarray:
        """int32 (H, W): the slot index (0..3) of the object seen at each pixel, −1 else.

        Exact without ``antialias``; with it, multisampling blends the id colours at object
        edges, so edge pixels may carry a wrong label."""
        self._gfx.check_thread()
        self._update_scene(camera)
        return self._gfx.draw_labels(self._geom_slot)

    def target_pixel_fraction(self, slot: int) -> float:
        """Fraction of the forearm image covered by the object in ``slot``."""
        if not 0 <= slot < S.N_SLOTS:
            raise ValueError(f"slot must be 0..{S.N_SLOTS - 1}, got {slot}")
        return float(np.mean(self.render_segmentation() == slot))

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position of the forearm camera and its unit viewing direction."""
        self._sync()
        c = self._cam["forearm"]
        pos = self._data.cam_xpos[c].copy()
        forward = -self._data.cam_xmat[c].reshape(3, 3)[:, 2]
        return pos, forward.copy()

    def wrist_reference(self) -> np.ndarray:
        """Unit world vector of the hand's reference axis (gravity at wrist 0°, roll 0)."""
        self._sync()
        m, d = self._model, self._data
        a = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "wrist_ref")]
        o = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "wrist_centre")]
        v = np.asarray(a - o, dtype=np.float64)
        return v / np.linalg.norm(v)

    def close(self) -> None:
        """Free the GL resources. Safe to call twice."""
        self._gfx.close()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
