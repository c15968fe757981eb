"""The scene description: one pure-data source for the MuJoCo model and the 3-D viewer.

Nothing here imports MuJoCo. ``sim.mjcf`` turns it into MJCF; ``sim.viewer`` into a
Viser scene. Units are metres, degrees and RGBA in [0, 1]. World frame: z up, the table
centre at the origin (x, y), the user sits on the −y side and reaches towards +y; the
four slots run along x.

Shapes are built from *parts* (MuJoCo primitive geoms or small triangle meshes), so both
renderers draw exactly the same geometry.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

# Re-exported: the background names live where the command line can read them cheaply.
from sim.names import BACKGROUNDS as BACKGROUNDS
from sim.names import HELDOUT_BACKGROUND as HELDOUT_BACKGROUND
from sim.names import TRAIN_BACKGROUNDS as TRAIN_BACKGROUNDS

Vec3 = tuple[float, float, float]
RGBA = tuple[float, float, float, float]

# --------------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class Part:
    """One primitive of an object, in the object's frame (origin: centre of its base).

    ``geom`` is a MuJoCo geom type ("box", "sphere", "cylinder", "capsule",
    "ellipsoid" or "mesh"); ``size`` follows MuJoCo's conventions (half sizes for boxes,
    radius and half-length for cylinders/capsules). ``mesh`` names an entry of
    :func:`meshes` for ``geom == "mesh"``. ``rgba`` None means "the owner's colour".
    """

    geom: str
    size: tuple[float, ...]
    pos: Vec3 = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    rgba: RGBA | None = None
    mesh: str | None = None


def _quat_axis_angle(axis: Vec3, deg: float) -> tuple[float, float, float, float]:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    h = math.radians(deg) / 2.0
    s = math.sin(h)
    return (math.cos(h), float(a[0] * s), float(a[1] * s), float(a[2] * s))


def _cone_mesh(n: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Unit cone: base radius 1 at z=0, apex at z=1."""
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], axis=1)
    verts = np.vstack([ring, [[0.0, 0.0, 1.0]], [[0.0, 0.0, 0.0]]])
    apex, centre = n, n + 1
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces.append((i, j, apex))
        faces.append((j, i, centre))
    return verts.astype(np.float64), np.asarray(faces, dtype=np.int32)


def _torus_mesh(
    r_ratio: float = 0.32, n_major: int = 32, n_minor: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    """Torus of major radius 1 and minor radius ``r_ratio`` in the x-z plane (standing up)."""
    u = np.linspace(0.0, 2 * np.pi, n_major, endpoint=False)
    v = np.linspace(0.0, 2 * np.pi, n_minor, endpoint=False)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    x = (1.0 + r_ratio * np.cos(vv)) * np.cos(uu)
    z = (1.0 + r_ratio * np.cos(vv)) * np.sin(uu)
    y = r_ratio * np.sin(vv)
    verts = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    faces = []
    for i in range(n_major):
        for j in range(n_minor):
            a = i * n_minor + j
            b = ((i + 1) % n_major) * n_minor + j
            c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
            d = i * n_minor + (j + 1) % n_minor
            faces.append((a, d, c))
            faces.append((a, c, b))
    return verts.astype(np.float64), np.asarray(faces, dtype=np.int32)


TORUS_TUBE_RATIO = 0.32


@lru_cache(maxsize=1)
def meshes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Named unit meshes (vertices (N, 3), faces (M, 3)) used by parts with geom="mesh"."""
    return {"cone": _cone_mesh(), "torus": _torus_mesh(TORUS_TUBE_RATIO)}


# --------------------------------------------------------------------------- objects


@dataclass(frozen=True)
class ObjectSpec:
    """A graspable object.

    ``size`` depends on ``shape``: bottle (radius, height); box (x, y, z full lengths);
    mug (radius, height); ball (radius,); cone (base radius, height);
    torus (ring radius, tube radius). ``grasp_angle_deg`` is the wrist angle the
    control unit turns to for this object (0 = gravity direction, see ``sim.mjcf``).
    """

    name: str
    shape: str
    size: tuple[float, ...]
    rgba: RGBA
    grasp_angle_deg: float
    defined: bool
    description: str = ""

    @property
    def height(self) -> float:
        """Height of the object above the table top."""
        s = self.size
        if self.shape in ("bottle", "mug", "cone"):
            return s[1]
        if self.shape == "box":
            return s[2]
        if self.shape == "ball":
            return 2 * s[0]
        if self.shape == "torus":
            return 2 * (s[0] + s[1])
        raise ValueError(f"unknown shape {self.shape!r}")

    def parts(self) -> tuple[Part, ...]:
        """The primitives that make up this object, base centre at the origin."""
        return _object_parts(self.shape, self.size)


def _object_parts(shape: str, size: tuple[float, ...]) -> tuple[Part, ...]:
    if shape == "bottle":
        r, h = size
        body_h = 0.68 * h
        neck_r = 0.38 * r
        neck_h = h - body_h - 0.12 * r
        return (
            Part("cylinder", (r, body_h / 2), (0, 0, body_h / 2)),
            Part("ellipsoid", (r, r, 0.5 * r), (0, 0, body_h)),
            Part("cylinder", (neck_r, neck_h / 2), (0, 0, body_h + neck_h / 2)),
            Part(
                "cylinder",
                (neck_r * 1.15, 0.06 * r),
                (0, 0, h - 0.06 * r),
                rgba=(0.95,) * 3 + (1.0,),
            ),
        )
    if shape == "box":
        x, y, z = size
        return (Part("box", (x / 2, y / 2, z / 2), (0, 0, z / 2)),)
    if shape == "mug":
        r, h = size
        t = 0.22 * r
        hr = 0.5 * h * 0.55  # handle radius
        # The handle: a half ring of short capsules on the +x side, in the x-z plane.
        handle = tuple(
            Part(
                "capsule",
                (0.18 * r, hr * math.pi / 12),
                (r + hr * math.cos(a), 0.0, h / 2 + hr * math.sin(a)),
                _quat_axis_angle((0, 1, 0), -math.degrees(a)),
            )
            for a in np.linspace(-math.pi / 2, math.pi / 2, 7)
        )
        return (
            Part("cylinder", (r, h / 2), (0, 0, h / 2)),
            Part("cylinder", (r - t, 0.005), (0, 0, h - 0.004), rgba=(0.15, 0.1, 0.05, 1.0)),
            *handle,
        )
    if shape == "ball":
        (r,) = size
        return (
            Part("sphere", (r,), (0, 0, r)),
            Part("cylinder", (0.45 * r, 0.06 * r), (0, 0, 0.06 * r), rgba=(0.3, 0.3, 0.3, 1.0)),
        )
    if shape == "cone":
        r, h = size
        # Mesh parts scale the unit mesh by ``size`` (sx, sy, sz).
        return (Part("mesh", (r, r, h), (0, 0, 0), mesh="cone"),)
    if shape == "torus":
        # The unit torus mesh has a tube radius of TORUS_TUBE_RATIO; size[1] is implied.
        big, small = size
        return (
            Part("mesh", (big, big, big), (0, 0, big + small), mesh="torus"),
            Part(
                "box",
                (0.5 * big, 0.6 * small, 0.5 * small),
                (0, 0, 0.5 * small),
                rgba=(0.25, 0.25, 0.25, 1.0),
            ),
        )
    raise ValueError(f"unknown shape {shape!r}")


#: The four defined targets; the class index of a target is its position here.
DEFINED_TARGETS: tuple[ObjectSpec, ...] = (
    ObjectSpec(
        "bottle",
        "bottle",
        (0.033, 0.22),
        (0.85, 0.12, 0.10, 1.0),
        0.0,
        True,
        "tall red bottle; grasped from the side with the jaws closing horizontally",
    ),
    ObjectSpec(
        "box",
        "box",
        (0.06, 0.12, 0.08),
        (0.12, 0.32, 0.85, 1.0),
        90.0,
        True,
        "blue box, 6 x 12 x 8 cm, long side pointing away from the user; jaws close vertically",
    ),
    ObjectSpec(
        "mug",
        "mug",
        (0.042, 0.095),
        (0.95, 0.80, 0.15, 1.0),
        45.0,
        True,
        "yellow mug, handle to the right; jaws at 45 degrees",
    ),
    ObjectSpec(
        "ball",
        "ball",
        (0.045,),
        (0.15, 0.70, 0.25, 1.0),
        -45.0,
        True,
        "green ball on a small stand; jaws at -45 degrees",
    ),
)

#: The two undefined targets (UdTg): shapes and colours never used for training.
UNDEFINED_TARGETS: tuple[ObjectSpec, ...] = (
    ObjectSpec(
        "cone",
        "cone",
        (0.045, 0.15),
        (0.60, 0.20, 0.80, 1.0),
        0.0,
        False,
        "purple cone",
    ),
    ObjectSpec(
        "ring",
        "torus",
        (0.05, 0.05 * TORUS_TUBE_RATIO),
        (0.10, 0.75, 0.75, 1.0),
        0.0,
        False,
        "teal ring standing on a small block",
    ),
)

#: In a UdTg scene undefined target j takes the slot of defined target
#: ``UNDEFINED_REPLACES[j]`` (the mug and the ball); the bottle and the box stay.
UNDEFINED_REPLACES: tuple[int, int] = (2, 3)

N_SLOTS = 4
#: Minimum RGB distance between a clutter colour and any target colour.
CLUTTER_COLOUR_MARGIN = 0.3
TABLE_TOP_Z: float = 0.75
TABLE_SIZE: tuple[float, float] = (1.4, 0.8)  # x, y (full lengths)
TABLE_THICKNESS: float = 0.04
SLOT_SPACING: float = 0.17
SLOT_Y: float = -0.05
WRIST_RANGE_DEG: tuple[float, float] = (-90.0, 90.0)
#: Vertical field of view of the forearm camera.
CAMERA_FOVY_DEG: float = 58.0
#: Direction from the table towards the user (the user sits on the −y side).
TOWARD_USER: Vec3 = (0.0, -1.0, 0.0)
ROOM_SIZE: tuple[float, float, float] = (5.0, 5.0, 2.6)  # x, y, height
#: Where the user sits (the three seats of the human-like trajectories), facing +y.
SEATS: tuple[Vec3, ...] = tuple(
    (x, -0.78, TABLE_TOP_Z + 0.35) for x in (-SLOT_SPACING, 0.0, SLOT_SPACING)
)


def permutations() -> list[tuple[int, int, int, int]]:
    """The 24 placements, in a fixed order; ``p[slot]`` is the defined-target index."""
    return [tuple(p) for p in itertools.permutations(range(N_SLOTS))]  # type: ignore[misc]


def slot_positions() -> np.ndarray:
    """(4, 3) world xyz of the slot centres on the table top, left (−x) to right."""
    xs = (np.arange(N_SLOTS) - (N_SLOTS - 1) / 2) * SLOT_SPACING
    return np.stack([xs, np.full(N_SLOTS, SLOT_Y), np.full(N_SLOTS, TABLE_TOP_Z)], axis=1)


def check_permutation(permutation: tuple[int, ...] | list[int]) -> tuple[int, int, int, int]:
    """Return ``permutation`` as a tuple; ValueError unless it is one of :func:`permutations`."""
    p = tuple(int(i) for i in permutation)
    if len(p) != N_SLOTS or sorted(p) != list(range(N_SLOTS)):
        raise ValueError(f"permutation must order 0..{N_SLOTS - 1}, got {permutation}")
    return p  # type: ignore[return-value]


def slot_classes(permutation: tuple[int, ...] | list[int], *, undefined: bool) -> list[int]:
    """Class index per slot; −1 − j for undefined target j (UdTg scenes)."""
    p = check_permutation(permutation)
    if not undefined:
        return list(p)
    out = []
    for c in p:
        out.append(-1 - UNDEFINED_REPLACES.index(c) if c in UNDEFINED_REPLACES else c)
    return out


def scene_objects(permutation: tuple[int, ...] | list[int], *, undefined: bool) -> list[ObjectSpec]:
    """The object standing in each slot."""
    return [
        DEFINED_TARGETS[c] if c >= 0 else UNDEFINED_TARGETS[-1 - c]
        for c in slot_classes(permutation, undefined=undefined)
    ]


# --------------------------------------------------------------------------- backgrounds


@dataclass(frozen=True)
class TextureSpec:
    """A procedurally painted texture (see ``sim.mjcf.paint_texture``).

    ``pattern``: planks, tiles, carpet, concrete, checker, plaster, stripes, bricks,
    panels or wood. ``repeat`` is how often it tiles per metre (floors/walls).
    """

    pattern: str
    rgb1: Vec3
    rgb2: Vec3
    seed: int = 0
    repeat: float = 1.0
    reflectance: float = 0.0


@dataclass(frozen=True)
class LightSpec:
    pos: Vec3
    dir: Vec3
    diffuse: Vec3
    directional: bool = False
    specular: Vec3 = (0.1, 0.1, 0.1)


@dataclass(frozen=True)
class ClutterItem:
    """A background object (not a target): parts in its own frame, placed at ``pos``
    (base centre) turned by ``yaw_deg`` about z."""

    name: str
    parts: tuple[Part, ...]
    rgba: RGBA
    pos: Vec3
    yaw_deg: float = 0.0


@dataclass(frozen=True)
class Background:
    name: str
    description: str
    floor: TextureSpec
    wall: TextureSpec
    table: TextureSpec
    ambient: Vec3
    lights: tuple[LightSpec, ...]
    clutter: tuple[ClutterItem, ...] = field(default_factory=tuple)


def _rng_color(rng: np.random.Generator, base: Vec3, jitter: float) -> RGBA:
    """A colour near ``base``, kept away from every target's colour so that clutter never
    looks like a (defined or undefined) target."""
    targets = np.array([o.rgba[:3] for o in DEFINED_TARGETS + UNDEFINED_TARGETS])
    c = np.clip(np.asarray(base) + rng.uniform(-jitter, jitter, 3), 0.02, 0.98)
    for _ in range(50):
        if np.min(np.linalg.norm(targets - c, axis=1)) >= CLUTTER_COLOUR_MARGIN:
            break
        c = np.clip(np.asarray(base) + rng.uniform(-jitter, jitter, 3), 0.02, 0.98)
    else:  # a muted grey is always far from the saturated target colours
        c = np.full(3, 0.5)
    return (float(c[0]), float(c[1]), float(c[2]), 1.0)


def _book_stack(rng: np.random.Generator) -> tuple[Part, ...]:
    parts = []
    z = 0.0
    for _ in range(int(rng.integers(2, 5))):
        t = float(rng.uniform(0.02, 0.05))
        sx, sy = float(rng.uniform(0.10, 0.16)), float(rng.uniform(0.14, 0.22))
        col = _rng_color(rng, (0.5, 0.4, 0.35), 0.35)
        parts.append(
            Part(
                "box",
                (sx / 2, sy / 2, t / 2),
                (float(rng.uniform(-0.01, 0.01)), 0, z + t / 2),
                _quat_axis_angle((0, 0, 1), float(rng.uniform(-15, 15))),
                col,
            )
        )
        z += t
    return tuple(parts)


def _plant(rng: np.random.Generator) -> tuple[Part, ...]:
    pot_r, pot_h = float(rng.uniform(0.05, 0.08)), float(rng.uniform(0.08, 0.14))
    parts = [Part("cylinder", (pot_r, pot_h / 2), (0, 0, pot_h / 2), rgba=(0.55, 0.3, 0.2, 1.0))]
    for _ in range(int(rng.integers(5, 9))):
        a = float(rng.uniform(0, 360))
        tilt = float(rng.uniform(10, 40))
        ln = float(rng.uniform(0.07, 0.16))
        q = _quat_axis_angle((math.cos(math.radians(a)), math.sin(math.radians(a)), 0), tilt)
        parts.append(
            Part(
                "ellipsoid",
                (0.018, 0.006, ln / 2),
                (0, 0, pot_h + ln / 2 * 0.9),
                q,
                _rng_color(rng, (0.1, 0.35, 0.08), 0.06),
            )
        )
    return tuple(parts)


def _lamp(rng: np.random.Generator) -> tuple[Part, ...]:
    h = float(rng.uniform(0.28, 0.4))
    return (
        Part("cylinder", (0.07, 0.01), (0, 0, 0.01)),
        Part("cylinder", (0.008, h / 2), (0, 0, h / 2)),
        Part("cylinder", (0.09, 0.06), (0, 0, h + 0.04), rgba=(0.95, 0.92, 0.8, 1.0)),
    )


def _laptop(rng: np.random.Generator) -> tuple[Part, ...]:
    w, d = float(rng.uniform(0.28, 0.34)), float(rng.uniform(0.2, 0.24))
    q = _quat_axis_angle((1, 0, 0), -float(rng.uniform(15, 30)))
    return (
        Part("box", (w / 2, d / 2, 0.01), (0, 0, 0.01)),
        Part("box", (w / 2, 0.006, d / 2), (0, d / 2, d / 2), q),
        Part(
            "box",
            (w / 2 * 0.9, 0.001, d / 2 * 0.85),
            (0, d / 2 - 0.0065, d / 2),
            q,
            (0.1, 0.15, 0.25, 1.0),
        ),
    )


def _shelf(rng: np.random.Generator) -> tuple[Part, ...]:
    w, d, h = float(rng.uniform(0.8, 1.2)), 0.3, float(rng.uniform(1.2, 1.8))
    parts = [
        Part("box", (0.015, d / 2, h / 2), (-w / 2, 0, h / 2)),
        Part("box", (0.015, d / 2, h / 2), (w / 2, 0, h / 2)),
        Part("box", (w / 2, 0.005, h / 2), (0, d / 2, h / 2)),
    ]
    n = int(rng.integers(3, 5))
    for i in range(n + 1):
        z = i * h / n
        parts.append(Part("box", (w / 2, d / 2, 0.012), (0, 0, z + 0.012)))
        if i < n:
            x = -w / 2 + 0.05
            while x < w / 2 - 0.08:
                bw = float(rng.uniform(0.02, 0.06))
                bh = float(rng.uniform(0.15, 0.8 * h / n))
                parts.append(
                    Part(
                        "box",
                        (bw / 2, 0.1, bh / 2),
                        (x + bw / 2, 0, z + 0.024 + bh / 2),
                        rgba=_rng_color(rng, (0.5, 0.45, 0.4), 0.4),
                    )
                )
                x += bw + float(rng.uniform(0.0, 0.08))
    return tuple(parts)


def _chair(rng: np.random.Generator) -> tuple[Part, ...]:
    s = 0.45
    parts = [Part("box", (s / 2, s / 2, 0.025), (0, 0, 0.45))]
    for dx in (-1, 1):
        for dy in (-1, 1):
            parts.append(
                Part("box", (0.02, 0.02, 0.22), (dx * (s / 2 - 0.03), dy * (s / 2 - 0.03), 0.22))
            )
    parts.append(Part("box", (s / 2, 0.02, 0.22), (0, s / 2 - 0.02, 0.7)))
    return tuple(parts)


def _cabinet(rng: np.random.Generator) -> tuple[Part, ...]:
    w, d, h = float(rng.uniform(0.5, 0.9)), 0.45, float(rng.uniform(0.6, 1.0))
    return (
        Part("box", (w / 2, d / 2, h / 2), (0, 0, h / 2)),
        Part(
            "box", (0.01, 0.005, 0.05), (w / 4, -d / 2 - 0.005, h * 0.7), rgba=(0.8, 0.8, 0.8, 1.0)
        ),
        Part(
            "box", (0.01, 0.005, 0.05), (-w / 4, -d / 2 - 0.005, h * 0.7), rgba=(0.8, 0.8, 0.8, 1.0)
        ),
    )


def _picture(rng: np.random.Generator) -> tuple[Part, ...]:
    w, h = float(rng.uniform(0.4, 0.9)), float(rng.uniform(0.3, 0.7))
    parts = [Part("box", (w / 2, 0.015, h / 2), (0, 0, 0))]
    for _ in range(3):
        parts.append(
            Part(
                "box",
                (float(rng.uniform(0.05, w / 3)), 0.002, float(rng.uniform(0.04, h / 3))),
                (float(rng.uniform(-w / 4, w / 4)), -0.016, float(rng.uniform(-h / 4, h / 4))),
                rgba=_rng_color(rng, (0.5, 0.5, 0.5), 0.45),
            )
        )
    return tuple(parts)


def _vase(rng: np.random.Generator) -> tuple[Part, ...]:
    r, h = float(rng.uniform(0.04, 0.07)), float(rng.uniform(0.18, 0.3))
    return (
        Part("ellipsoid", (r, r, h / 2), (0, 0, h / 2)),
        Part("cylinder", (r * 0.5, 0.03), (0, 0, h)),
    )


_CLUTTER_KINDS = {
    "books": _book_stack,
    "plant": _plant,
    "lamp": _lamp,
    "laptop": _laptop,
    "shelf": _shelf,
    "chair": _chair,
    "cabinet": _cabinet,
    "picture": _picture,
    "vase": _vase,
}


def _make_clutter(
    seed: int,
    table_kinds: tuple[str, ...],
    room: tuple[tuple[str, Vec3, float], ...],
    palette: Vec3,
) -> tuple[ClutterItem, ...]:
    """Table-top clutter behind the slot row (never in front of the targets) plus room
    furniture at given places. Deterministic for ``seed``."""
    rng = np.random.default_rng(seed)
    items: list[ClutterItem] = []
    # Table clutter lives in a band behind the targets, spread along x.
    xs = np.linspace(-0.55, 0.55, len(table_kinds))
    for i, (kind, x0) in enumerate(zip(table_kinds, xs, strict=True)):
        x = float(x0 + rng.uniform(-0.04, 0.04))
        y = float(rng.uniform(0.18, 0.3))
        items.append(
            ClutterItem(
                f"table_{kind}_{i}",
                _CLUTTER_KINDS[kind](rng),
                _rng_color(rng, palette, 0.25),
                (x, y, TABLE_TOP_Z),
                float(rng.uniform(-40, 40)),
            )
        )
    for i, (kind, pos, yaw) in enumerate(room):
        items.append(
            ClutterItem(
                f"room_{kind}_{i}",
                _CLUTTER_KINDS[kind](rng),
                _rng_color(rng, palette, 0.2),
                pos,
                yaw,
            )
        )
    return tuple(items)


_HX, _HY = ROOM_SIZE[0] / 2, ROOM_SIZE[1] / 2


@functools.cache
def _background_specs() -> dict[str, Background]:
    """Every background, built on first use (the clutter is drawn from seeded generators:
    work that importing this module should not do)."""
    specs = {
        "bg0": Background(
            "bg0",
            "wooden floor, cream walls, warm ceiling light",
            floor=TextureSpec("planks", (0.55, 0.36, 0.2), (0.42, 0.26, 0.14), seed=1, repeat=1.0),
            wall=TextureSpec("plaster", (0.92, 0.88, 0.76), (0.85, 0.8, 0.68), seed=2, repeat=0.5),
            table=TextureSpec("wood", (0.75, 0.62, 0.45), (0.62, 0.48, 0.32), seed=3),
            ambient=(0.35, 0.33, 0.3),
            lights=(
                LightSpec((0.3, -0.6, 2.4), (0, 0.3, -1), (0.75, 0.7, 0.6)),
                LightSpec((-1.5, 1.5, 2.2), (0.5, -0.5, -1), (0.25, 0.24, 0.2), directional=True),
            ),
            clutter=_make_clutter(
                10,
                ("books", "plant", "laptop", "lamp"),
                (
                    ("shelf", (0.0, _HY - 0.2, 0.0), 0.0),
                    ("chair", (-1.1, -0.9, 0.0), 20.0),
                    ("picture", (-1.2, _HY - 0.02, 1.6), 0.0),
                ),
                (0.5, 0.4, 0.3),
            ),
        ),
        "bg1": Background(
            "bg1",
            "grey tiled floor, light-blue walls, cool daylight from the side",
            floor=TextureSpec(
                "tiles",
                (0.72, 0.72, 0.74),
                (0.45, 0.45, 0.48),
                seed=11,
                repeat=1.5,
                reflectance=0.15,
            ),
            wall=TextureSpec("plaster", (0.62, 0.75, 0.88), (0.55, 0.68, 0.8), seed=12, repeat=0.5),
            table=TextureSpec("plaster", (0.9, 0.9, 0.9), (0.82, 0.82, 0.84), seed=13),
            ambient=(0.3, 0.33, 0.38),
            lights=(
                LightSpec((2.0, 0.5, 2.0), (-1, -0.1, -0.6), (0.7, 0.75, 0.85), directional=True),
                LightSpec((0.0, 0.0, 2.4), (0, 0, -1), (0.3, 0.3, 0.32)),
            ),
            clutter=_make_clutter(
                20,
                ("vase", "books", "lamp", "books", "plant"),
                (
                    ("cabinet", (1.0, _HY - 0.25, 0.0), 0.0),
                    ("chair", (0.9, -0.9, 0.0), -30.0),
                    ("plant", (-1.8, 1.8, 0.0), 0.0),
                    ("picture", (0.3, _HY - 0.02, 1.5), 0.0),
                ),
                (0.4, 0.45, 0.55),
            ),
        ),
        "bg2": Background(
            "bg2",
            "green carpet, striped wallpaper, two dim lamps",
            floor=TextureSpec("carpet", (0.2, 0.38, 0.22), (0.13, 0.28, 0.15), seed=21, repeat=2.0),
            wall=TextureSpec("stripes", (0.85, 0.8, 0.65), (0.7, 0.55, 0.45), seed=22, repeat=2.0),
            table=TextureSpec("wood", (0.45, 0.3, 0.2), (0.35, 0.22, 0.14), seed=23),
            ambient=(0.25, 0.24, 0.22),
            lights=(
                LightSpec((-0.8, -0.4, 2.0), (0.4, 0.3, -1), (0.55, 0.5, 0.4)),
                LightSpec((0.9, 0.6, 1.9), (-0.4, -0.4, -1), (0.45, 0.42, 0.35)),
            ),
            clutter=_make_clutter(
                30,
                ("plant", "books", "vase", "laptop"),
                (
                    ("shelf", (-1.3, _HY - 0.2, 0.0), 0.0),
                    ("shelf", (1.1, _HY - 0.2, 0.0), 0.0),
                    ("chair", (-0.3, -1.1, 0.0), 0.0),
                ),
                (0.55, 0.35, 0.3),
            ),
        ),
        "bg3": Background(
            "bg3",
            "concrete floor, brick walls, bright overhead light",
            floor=TextureSpec(
                "concrete", (0.6, 0.6, 0.58), (0.48, 0.48, 0.46), seed=31, repeat=0.7
            ),
            wall=TextureSpec("bricks", (0.65, 0.3, 0.22), (0.78, 0.75, 0.7), seed=32, repeat=1.5),
            table=TextureSpec("concrete", (0.35, 0.35, 0.37), (0.28, 0.28, 0.3), seed=33),
            ambient=(0.38, 0.38, 0.38),
            lights=(LightSpec((0.0, -0.3, 2.5), (0, 0.1, -1), (0.8, 0.8, 0.8)),),
            clutter=_make_clutter(
                40,
                ("laptop", "books", "lamp"),
                (
                    ("cabinet", (-1.2, _HY - 0.25, 0.0), 0.0),
                    ("cabinet", (0.2, _HY - 0.25, 0.0), 0.0),
                    ("chair", (1.2, 0.2, 0.0), 90.0),
                    ("picture", (1.0, _HY - 0.02, 1.7), 0.0),
                ),
                (0.35, 0.4, 0.45),
            ),
        ),
        "bg4": Background(
            "bg4",
            "black-and-white checker floor, dark red panelled walls, warm orange side light",
            floor=TextureSpec(
                "checker", (0.9, 0.9, 0.88), (0.08, 0.08, 0.1), seed=41, repeat=2.0, reflectance=0.2
            ),
            wall=TextureSpec("panels", (0.5, 0.1, 0.12), (0.35, 0.06, 0.08), seed=42, repeat=1.0),
            table=TextureSpec("checker", (0.2, 0.2, 0.22), (0.3, 0.3, 0.32), seed=43),
            ambient=(0.28, 0.22, 0.18),
            lights=(
                LightSpec((-2.0, -0.5, 1.6), (1, 0.2, -0.5), (0.9, 0.6, 0.35), directional=True),
                LightSpec((0.5, 1.0, 2.3), (0, -0.3, -1), (0.3, 0.25, 0.2)),
            ),
            clutter=_make_clutter(
                50,
                ("vase", "plant", "books", "vase", "lamp"),
                (
                    ("shelf", (0.6, _HY - 0.2, 0.0), 0.0),
                    ("plant", (1.9, 1.9, 0.0), 0.0),
                    ("chair", (-1.0, 0.9, 0.0), 160.0),
                    ("cabinet", (-1.6, _HY - 0.25, 0.0), 0.0),
                ),
                (0.35, 0.3, 0.5),
            ),
        ),
    }
    if tuple(specs) != BACKGROUNDS:
        raise RuntimeError(f"sim.names.BACKGROUNDS {BACKGROUNDS} != the scene's {tuple(specs)}")
    return specs


def background(name: str) -> Background:
    """The background called ``name``; ValueError naming the valid choices otherwise."""
    try:
        return _background_specs()[name]
    except KeyError:
        raise ValueError(
            f"unknown background {name!r}; choose one of {', '.join(BACKGROUNDS)}"
        ) from None
