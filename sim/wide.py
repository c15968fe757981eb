"""The wider image distribution for backbone pretraining.

Random scenes of primitive objects (:data:`WIDE_CLASSES`: twelve shape classes built
from MuJoCo primitives, random sizes, colours and textures) standing on a random support
(table top) in front of random floors and walls, under random lights, seen by a camera
from random distances, heights and directions. There are no pretrained weights here,
so this is what teaches the backbone shapes, colours and textures before the target
recognition is trained on the task scenes.

Labels: the camera aims (with jitter) at one random "focus" object; the label is the
shape class of the object that covers most pixels of the central third of the image
(from the segmentation render), so occlusion and jitter decide, not the aim alone.
Images where no object covers at least :data:`MIN_CENTRE_FRACTION` of the centre are
re-drawn. The classes mix shape (sphere vs
ellipsoid vs capsule), proportions (cube vs slab vs pillar) and composition (mug,
bottle, dumbbell, L-shape), while colour and texture are random and independent of the
class, so the features must capture shape and not just colour.

Exclusions (what never appears, so the UfBg and UdTg tests stay unseen):

* the undefined targets' shapes (cone, torus) — no class or part is a mesh, and no
  object colour lies within :data:`UNDEFINED_COLOUR_MARGIN` (RGB distance) of an
  undefined target's colour;
* the held-out background's look — its floor/wall/table texture patterns
  (:data:`EXCLUDED_PATTERNS`) are never used, and no floor, wall or support colour lies
  within :data:`HELDOUT_COLOUR_MARGIN` of its floor, wall or table colours.

The scene parameters are drawn first (:func:`wide_scene`, pure numpy, testable without
rendering), then rendered. Everything is deterministic for a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sim import scene as S

#: Shape classes of the wide distribution; a label is an index into this tuple.
WIDE_CLASSES: tuple[str, ...] = (
    "sphere",
    "cube",
    "slab",
    "pillar",
    "cylinder",
    "disk",
    "capsule",
    "ellipsoid",
    "mug",
    "bottle",
    "dumbbell",
    "lshape",
)
MAX_OBJECTS = 5
MAX_PARTS = 9
UNDEFINED_COLOUR_MARGIN = 0.3
HELDOUT_COLOUR_MARGIN = 0.3
_HELDOUT = S.background(S.HELDOUT_BACKGROUND)
EXCLUDED_PATTERNS: frozenset[str] = frozenset(
    {_HELDOUT.floor.pattern, _HELDOUT.wall.pattern, _HELDOUT.table.pattern}
)
EXCLUDED_SHAPES: frozenset[str] = frozenset(o.shape for o in S.UNDEFINED_TARGETS)
_ALL_PATTERNS = (
    "planks", "wood", "tiles", "carpet", "concrete", "plaster", "stripes", "bricks",
    "noise", "gradient", "dots", "flat", "checker", "panels",
)  # fmt: skip
SURFACE_PATTERNS: tuple[str, ...] = tuple(p for p in _ALL_PATTERNS if p not in EXCLUDED_PATTERNS)
OBJECT_PATTERNS: tuple[str, ...] = tuple(
    p
    for p in ("noise", "stripes", "dots", "gradient", "carpet", "wood")
    if p not in EXCLUDED_PATTERNS
)
_UNDEF_RGB = np.array([o.rgba[:3] for o in S.UNDEFINED_TARGETS])
_HELDOUT_RGB = np.array(
    [_HELDOUT.floor.rgb1, _HELDOUT.floor.rgb2, _HELDOUT.wall.rgb1, _HELDOUT.wall.rgb2,
     _HELDOUT.table.rgb1, _HELDOUT.table.rgb2]
)  # fmt: skip
N_SURFACE_TEXTURES = 24
N_OBJECT_TEXTURES = 12
_POOL_SEED = 20240


def _t3(a: np.ndarray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


def _far_from(c: np.ndarray, bad: np.ndarray, margin: float) -> bool:
    return bool(np.min(np.linalg.norm(bad - c[None], axis=1)) >= margin)


def _colour(
    rng: np.random.Generator, bad: np.ndarray, margin: float, max_saturation: float = 1.0
) -> np.ndarray:
    """A random colour (HSV-uniform) at least ``margin`` from every row of ``bad``."""
    import colorsys

    while True:
        h, s, v = rng.random(), rng.uniform(0.05, max_saturation), rng.uniform(0.15, 1.0)
        c = np.array(colorsys.hsv_to_rgb(h, s, v))
        if _far_from(c, bad, margin):
            return c


@lru_cache(maxsize=1)
def texture_pools() -> tuple[tuple[S.TextureSpec, ...], tuple[S.TextureSpec, ...]]:
    """The fixed surface (floor/wall/support) and object texture pools.

    Textures are uploaded to the GL context once, so the pools are fixed; per image a
    texture is chosen and tinted with a random colour."""
    rng = np.random.default_rng(_POOL_SEED)
    surf = []
    for k in range(N_SURFACE_TEXTURES):
        pat = SURFACE_PATTERNS[k % len(SURFACE_PATTERNS)]
        # Room surfaces are mostly muted, like real floors and walls.
        c1 = _colour(rng, _HELDOUT_RGB, HELDOUT_COLOUR_MARGIN, max_saturation=0.6)
        c2 = _colour(rng, _HELDOUT_RGB, HELDOUT_COLOUR_MARGIN, max_saturation=0.6)
        surf.append(
            S.TextureSpec(pat, _t3(c1), _t3(c2), seed=1000 + k, repeat=float(rng.uniform(0.5, 3)))
        )
    obj = []
    for k in range(N_OBJECT_TEXTURES):
        pat = OBJECT_PATTERNS[k % len(OBJECT_PATTERNS)]
        # Object textures are grey-level patterns; the per-object tint gives the colour.
        g1, g2 = float(rng.uniform(0.75, 1.0)), float(rng.uniform(0.2, 0.6))
        obj.append(S.TextureSpec(pat, (g1, g1, g1), (g2, g2, g2), seed=2000 + k))
    return tuple(surf), tuple(obj)


# --------------------------------------------------------------------------- shapes


def class_parts(cls: str, rng: np.random.Generator) -> tuple[S.Part, ...]:
    """Random-size parts of one object of shape class ``cls`` (base centre at origin)."""
    u = rng.uniform
    if cls == "sphere":
        r = u(0.025, 0.07)
        return (S.Part("sphere", (r,), (0, 0, r)),)
    if cls == "cube":
        a = u(0.025, 0.06)
        return (S.Part("box", (a, a, a), (0, 0, a)),)
    if cls == "slab":
        x, y, z = u(0.05, 0.1), u(0.04, 0.08), u(0.008, 0.025)
        return (S.Part("box", (x, y, z), (0, 0, z)),)
    if cls == "pillar":
        x, z = u(0.015, 0.035), u(0.07, 0.14)
        return (S.Part("box", (x, x * u(0.8, 1.5), z), (0, 0, z)),)
    if cls == "cylinder":
        r, h = u(0.025, 0.05), u(0.04, 0.1)
        return (S.Part("cylinder", (r, h), (0, 0, h)),)
    if cls == "disk":
        r, h = u(0.05, 0.09), u(0.005, 0.015)
        return (S.Part("cylinder", (r, h), (0, 0, h)),)
    if cls == "capsule":
        r, h = u(0.015, 0.035), u(0.03, 0.07)
        if rng.random() < 0.5:  # lying
            q = (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0)
            return (S.Part("capsule", (r, h), (0, 0, r), q),)
        return (S.Part("capsule", (r, h), (0, 0, r + h)),)
    if cls == "ellipsoid":
        a, b, c = u(0.02, 0.06), u(0.02, 0.06), u(0.03, 0.08)
        return (S.Part("ellipsoid", (a, b, c), (0, 0, c)),)
    if cls == "mug":
        return S.ObjectSpec(
            "m", "mug", (u(0.03, 0.055), u(0.07, 0.12)), (1, 1, 1, 1), 0, True
        ).parts()
    if cls == "bottle":
        return S.ObjectSpec(
            "b", "bottle", (u(0.025, 0.045), u(0.15, 0.28)), (1, 1, 1, 1), 0, True
        ).parts()
    if cls == "dumbbell":
        r, ln = u(0.02, 0.035), u(0.05, 0.09)
        q = (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0)
        return (
            S.Part("sphere", (r,), (-ln, 0, r)),
            S.Part("sphere", (r,), (ln, 0, r)),
            S.Part("cylinder", (0.35 * r, ln), (0, 0, r), q),
        )
    if cls == "lshape":
        a, t = u(0.04, 0.08), u(0.012, 0.025)
        return (
            S.Part("box", (a, t, t), (0, 0, t)),
            S.Part("box", (t, t, a), (a - t, 0, a)),
        )
    raise ValueError(f"unknown wide class {cls!r}")


# --------------------------------------------------------------------------- scenes


@dataclass(frozen=True)
class WideObject:
    cls: int
    parts: tuple[S.Part, ...]
    rgba: tuple[float, float, float, float]
    texture: int  # index into the object texture pool, −1 for plain colour
    pos: tuple[float, float, float]
    yaw_deg: float


@dataclass(frozen=True)
class WideLight:
    pos: tuple[float, float, float]
    dir: tuple[float, float, float]
    diffuse: tuple[float, float, float]
    directional: bool


@dataclass(frozen=True)
class WideScene:
    floor_texture: int
    wall_texture: int
    support_texture: int
    floor_tint: tuple[float, float, float]
    wall_tint: tuple[float, float, float]
    support_tint: tuple[float, float, float]
    support_size: tuple[float, float]  # half x, half y
    support_height: float
    objects: tuple[WideObject, ...]
    lights: tuple[WideLight, ...]
    ambient: float
    focus: int
    camera_pos: tuple[float, float, float]
    camera_forward: tuple[float, float, float]
    camera_roll_deg: float


def _tint(rng: np.random.Generator) -> tuple[float, float, float]:
    """A mild tint for surfaces, kept away from the held-out background's colours
    (the product of a pool colour and a tint is checked again in :func:`wide_scene`)."""
    t = rng.uniform(0.6, 1.0, 3)
    return (float(t[0]), float(t[1]), float(t[2]))


def _surface_ok(tex: S.TextureSpec, tint: tuple[float, float, float]) -> bool:
    t = np.asarray(tint)
    return all(
        _far_from(np.asarray(c) * t, _HELDOUT_RGB, HELDOUT_COLOUR_MARGIN)
        for c in (tex.rgb1, tex.rgb2)
    )


def wide_scene(rng: np.random.Generator) -> WideScene:
    """Draw one scene's parameters."""
    surf, _obj = texture_pools()

    def surface() -> tuple[int, tuple[float, float, float]]:
        while True:
            k = int(rng.integers(len(surf)))
            tint = _tint(rng)
            if _surface_ok(surf[k], tint):
                return k, tint

    fl, ft = surface()
    wl, wt = surface()
    sp, st = surface()
    sx, sy = float(rng.uniform(0.4, 0.9)), float(rng.uniform(0.3, 0.6))
    height = float(rng.uniform(0.5, 0.9))
    n = int(rng.integers(1, MAX_OBJECTS + 1))
    objs = []
    placed: list[np.ndarray] = []
    for _ in range(n):
        for _try in range(20):
            p = np.array([rng.uniform(-sx + 0.08, sx - 0.08), rng.uniform(-sy + 0.08, sy - 0.08)])
            if all(np.linalg.norm(p - q) > 0.13 for q in placed):
                break
        placed.append(p)
        cls = int(rng.integers(len(WIDE_CLASSES)))
        parts = class_parts(WIDE_CLASSES[cls], rng)
        c = _colour(rng, _UNDEF_RGB, UNDEFINED_COLOUR_MARGIN)
        tex = int(rng.integers(len(_obj))) if rng.random() < 0.4 else -1
        objs.append(
            WideObject(
                cls, parts, (float(c[0]), float(c[1]), float(c[2]), 1.0), tex,
                (float(p[0]), float(p[1]), height), float(rng.uniform(0, 360)),
            )
        )  # fmt: skip
    lights = []
    for _ in range(int(rng.integers(1, 4))):
        pos = (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2)), float(rng.uniform(1.5, 2.6)))
        d = np.array([0.0, 0.0, height]) - np.asarray(pos)
        d /= np.linalg.norm(d)
        col = rng.uniform(0.5, 1.0, 3) * rng.uniform(0.3, 0.9)
        lights.append(WideLight(pos, _t3(d), _t3(col), bool(rng.random() < 0.5)))
    focus = int(rng.integers(n))
    target = np.array(objs[focus].pos) + np.array([0.0, 0.0, 0.04])
    dist = float(np.exp(rng.uniform(np.log(0.15), np.log(0.8))))
    elev = math.radians(rng.uniform(5, 60))
    azim = rng.uniform(0, 2 * np.pi)
    cam = target + dist * np.array(
        [math.cos(elev) * math.cos(azim), math.cos(elev) * math.sin(azim), math.sin(elev)]
    )
    aim = target + rng.normal(0.0, 0.02 + 0.03 * dist, 3)
    fwd = aim - cam
    fwd /= np.linalg.norm(fwd)
    return WideScene(
        fl, wl, sp, ft, wt, st, (sx, sy), height, tuple(objs), tuple(lights),
        float(rng.uniform(0.15, 0.45)), focus,
        (float(cam[0]), float(cam[1]), float(cam[2])),
        (float(fwd[0]), float(fwd[1]), float(fwd[2])),
        float(rng.normal(0.0, 12.0)),
    )  # fmt: skip


# --------------------------------------------------------------------------- rendering


def _wide_xml(size: int) -> str:
    surf, obj = texture_pools()
    x = ['<mujoco model="wide">', '  <compiler angle="degree"/>']
    x.append('  <option><flag contact="disable"/></option>')
    x.append(
        f'  <visual><global offwidth="{size}" offheight="{size}"/>'
        '<quality offsamples="0" numslices="16" numstacks="8" numquads="1"/>'
        '<map znear="0.004" zfar="3"/><headlight ambient="0.3 0.3 0.3" diffuse="0 0 0" '
        'specular="0 0 0"/></visual>'
    )
    x.append('  <statistic extent="5" center="0 0 1"/>')
    x.append("  <asset>")
    for k in range(len(surf)):
        x.append(f'    <texture name="surf{k}" type="2d" file="surf{k}.png"/>')
    for k in range(len(obj)):
        x.append(f'    <texture name="obj{k}" type="2d" file="obj{k}.png"/>')
    for role in ("floor", "wall", "support"):
        x.append(
            f'    <material name="mat_{role}" texture="surf0" texuniform="true" texrepeat="2 2"/>'
        )
    for i in range(MAX_OBJECTS):
        x.append(f'    <material name="mat_obj{i}" texture="obj0" specular="0.3" shininess="0.4"/>')
    x.append('    <material name="mat_plain" specular="0.3" shininess="0.4"/>')
    x.append("  </asset>")
    x.append("  <worldbody>")
    for i in range(3):
        x.append(f'    <light name="l{i}" pos="0 0 2" dir="0 0 -1" active="false"/>')
    x.append('    <geom name="floor" type="plane" size="4 4 0.1" material="mat_floor"/>')
    # A box room around the support: walls at random distance are set per image.
    for i, (px, py, yaw) in enumerate(((0, 2, 0), (2, 0, -90), (-2, 0, 90), (0, -2, 180))):
        c, s = math.cos(math.radians(yaw) / 2), math.sin(math.radians(yaw) / 2)
        up = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)
        q = (c * up[0], c * up[1], s * up[1], s * up[0])
        x.append(
            f'    <geom name="wall{i}" type="plane" size="4 1.5 0.1" pos="{px} {py} 1.5" '
            f'quat="{" ".join(f"{v:.6g}" for v in q)}" material="mat_wall"/>'
        )
    x.append(
        '    <geom name="support" type="box" size="0.5 0.4 0.02" pos="0 0 0.7" '
        'material="mat_support"/>'
    )
    for i in range(MAX_OBJECTS):
        x.append(f'    <body name="obj{i}" pos="0 0 -5">')
        for k in range(MAX_PARTS):
            x.append(
                f'      <geom name="obj{i}_g{k}" type="sphere" size="0.01" material="mat_obj{i}"/>'
            )
        x.append("    </body>")
    x.append('    <body name="cam" mocap="true" pos="0 -1 1">')
    x.append('      <camera name="cam" pos="0 0 0" xyaxes="0 -1 0 0 0 1" fovy="58"/>')
    x.append("    </body>")
    x.append("  </worldbody>")
    x.append("</mujoco>")
    return "\n".join(x) + "\n"


_GEOM_TYPES = {"box": 6, "sphere": 2, "capsule": 3, "ellipsoid": 4, "cylinder": 5}


class WideRenderer:
    """Renders :class:`WideScene` s. Owns a GL context (thread rule as ``sim.world``)."""

    def __init__(self, size: int = 224) -> None:
        import cv2
        import mujoco

        from sim.mjcf import paint_texture
        from sim.world import Offscreen

        surf, obj = texture_pools()
        assets: dict[str, bytes] = {}
        for name, pool in (("surf", surf), ("obj", obj)):
            for k, spec in enumerate(pool):
                img = paint_texture(spec, 128)
                ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
                assert ok
                assets[f"{name}{k}.png"] = bytes(buf)
        self.mj = mujoco
        self.model = mujoco.MjModel.from_xml_string(_wide_xml(size), assets)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.size = size

        def nid(kind: int, name: str) -> int:
            return int(mujoco.mj_name2id(m, kind, name))

        G, B, M, T = (mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_BODY,
                      mujoco.mjtObj.mjOBJ_MATERIAL, mujoco.mjtObj.mjOBJ_TEXTURE)  # fmt: skip
        self.surf_tex = [nid(T, f"surf{k}") for k in range(len(surf))]
        self.obj_tex = [nid(T, f"obj{k}") for k in range(len(obj))]
        self.mat = {r: nid(M, f"mat_{r}") for r in ("floor", "wall", "support")}
        self.mat_obj = [nid(M, f"mat_obj{i}") for i in range(MAX_OBJECTS)]
        self.mat_plain = nid(M, "mat_plain")
        self.floor = nid(G, "floor")
        self.walls = [nid(G, f"wall{i}") for i in range(4)]
        self.support = nid(G, "support")
        self.obj_body = [nid(B, f"obj{i}") for i in range(MAX_OBJECTS)]
        self.obj_geoms = [
            [nid(G, f"obj{i}_g{k}") for k in range(MAX_PARTS)] for i in range(MAX_OBJECTS)
        ]
        self.geom_obj = np.full(m.ngeom, -1, dtype=np.int32)
        for i, gs in enumerate(self.obj_geoms):
            self.geom_obj[gs] = i
        self.gfx = Offscreen(m, size, size)
        for f in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                  mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_HAZE):  # fmt: skip
            self.gfx.scene.flags[f] = False
        self.opt = mujoco.MjvOption()
        self.opt.geomgroup[:] = 0
        self.opt.geomgroup[0] = 1
        self.opt.sitegroup[:] = 0
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.cam.fixedcamid = 0

    def _apply(self, sc: WideScene) -> None:
        from sim.world import frame_from_forward

        mj, m, d = self.mj, self.model, self.data
        for role, k, tint in (("floor", sc.floor_texture, sc.floor_tint),
                              ("wall", sc.wall_texture, sc.wall_tint),
                              ("support", sc.support_texture, sc.support_tint)):  # fmt: skip
            m.mat_texid[self.mat[role], 1] = self.surf_tex[k]
            m.mat_rgba[self.mat[role]] = (*tint, 1.0)
        m.geom_size[self.support] = (*sc.support_size, 0.02)
        m.geom_pos[self.support] = (0.0, 0.0, sc.support_height - 0.02)
        for i in range(MAX_OBJECTS):
            geoms = self.obj_geoms[i]
            if i >= len(sc.objects):
                m.body_pos[self.obj_body[i]] = (0.0, 0.0, -5.0)
                m.geom_group[geoms] = 5
                continue
            o = sc.objects[i]
            m.body_pos[self.obj_body[i]] = o.pos
            h = math.radians(o.yaw_deg) / 2
            m.body_quat[self.obj_body[i]] = (math.cos(h), 0.0, 0.0, math.sin(h))
            if o.texture >= 0:
                m.mat_texid[self.mat_obj[i], 1] = self.obj_tex[o.texture]
            for k, g in enumerate(geoms):
                if k >= len(o.parts):
                    m.geom_group[g] = 5
                    continue
                p = o.parts[k]
                m.geom_group[g] = 0
                m.geom_type[g] = _GEOM_TYPES[p.geom]
                size = list(p.size) + [0.0] * (3 - len(p.size))
                m.geom_size[g] = size[:3]
                m.geom_pos[g] = p.pos
                m.geom_quat[g] = p.quat
                m.geom_rgba[g] = p.rgba if p.rgba is not None else o.rgba
                m.geom_matid[g] = self.mat_obj[i] if o.texture >= 0 else self.mat_plain
        for i in range(3):
            if i < len(sc.lights):
                li = sc.lights[i]
                m.light_active[i] = True
                m.light_pos[i] = li.pos
                m.light_dir[i] = li.dir
                m.light_diffuse[i] = li.diffuse
                m.light_type[i] = (
                    mj.mjtLightType.mjLIGHT_DIRECTIONAL
                    if li.directional
                    else mj.mjtLightType.mjLIGHT_SPOT
                )
                m.light_cutoff[i] = 80.0
            else:
                m.light_active[i] = False
        m.vis.headlight.ambient[:] = sc.ambient
        rot = frame_from_forward(np.asarray(sc.camera_forward), sc.camera_roll_deg)
        q = np.empty(4)
        mj.mju_mat2Quat(q, rot.ravel())
        d.mocap_pos[0] = sc.camera_pos
        d.mocap_quat[0] = q
        mj.mj_kinematics(m, d)
        mj.mj_camlight(m, d)

    def render(self, sc: WideScene) -> tuple[np.ndarray, np.ndarray]:
        """RGB image and per-pixel object index (−1: no object) of one scene."""
        mj = self.mj
        self._apply(sc)
        mj.mjv_updateScene(self.model, self.data, self.opt, None, self.cam,
                           mj.mjtCatBit.mjCAT_ALL.value, self.gfx.scene)  # fmt: skip
        rgb = self.gfx.draw()
        return rgb, self.gfx.draw_labels(self.geom_obj)

    def close(self) -> None:
        self.gfx.close()


#: The labelled object must cover at least this fraction of the central third.
MIN_CENTRE_FRACTION = 0.08


def centre_label(
    seg: np.ndarray, objects: tuple[WideObject, ...], min_fraction: float = MIN_CENTRE_FRACTION
) -> int | None:
    """Class of the object covering most of the central third; None if no object covers
    at least ``min_fraction`` of it (the image is then re-drawn)."""
    h, w = seg.shape
    c = seg[h // 3 : h - h // 3, w // 3 : w - w // 3]
    counts = np.bincount(c[c >= 0].ravel(), minlength=len(objects))
    if counts.size == 0 or counts.max() < max(1.0, min_fraction * c.size):
        return None
    return objects[int(np.argmax(counts))].cls


def sample_wide(
    n: int, seed: int, size: int = 224, progress: bool = False
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """``n`` images (uint8 (n, size, size, 3)), their labels (int64 (n,)) and the class
    names. Deterministic for ``seed``."""
    from tqdm import tqdm

    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    rng = np.random.default_rng(seed)
    images = np.empty((n, size, size, 3), dtype=np.uint8)
    labels = np.empty(n, dtype=np.int64)
    if n == 0:
        return images, labels, list(WIDE_CLASSES)
    r = WideRenderer(size)
    try:
        for i in tqdm(range(n), desc="wide images", unit="img", disable=not progress):
            while True:
                sc = wide_scene(rng)
                img, seg = r.render(sc)
                lab = centre_label(seg, sc.objects)
                if lab is not None:
                    break
            images[i] = img
            labels[i] = lab
    finally:
        r.close()
    return images, labels, list(WIDE_CLASSES)
