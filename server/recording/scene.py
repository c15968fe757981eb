"""The simulated table and its objects as a ``foxglove.SceneUpdate`` (the recording's
``/scene`` channel), built from the same parts as the MuJoCo world and the Viser view."""

from __future__ import annotations

from collections.abc import Sequence

from foxglove.messages import (
    Color,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TriangleListPrimitive,
    Vector3,
)

from sim import scene as S
from sim.meshes import part_mesh

_IDENTITY = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(w=1.0))


def _triangles(
    part: S.Part, offset: Sequence[float], rgba: Sequence[float]
) -> TriangleListPrimitive:
    v, f = part_mesh(part)
    pts = [
        Point3(x=float(x) + offset[0], y=float(y) + offset[1], z=float(z) + offset[2])
        for x, y, z in v
    ]
    r, g, b, a = (float(c) for c in rgba)
    return TriangleListPrimitive(
        pose=_IDENTITY,
        points=pts,
        color=Color(r=r, g=g, b=b, a=a),
        indices=[int(i) for i in f.reshape(-1)],
    )


def scene_update(permutation: Sequence[int], *, undefined: bool = False) -> SceneUpdate:
    """Table (top and legs) and the object in each slot, in the ``world`` frame."""
    tx, ty = S.TABLE_SIZE[0] / 2, S.TABLE_SIZE[1] / 2
    wood = (0.59, 0.45, 0.31, 1.0)
    table = [
        _triangles(
            S.Part(
                "box",
                (tx, ty, S.TABLE_THICKNESS / 2),
                (0, 0, S.TABLE_TOP_Z - S.TABLE_THICKNESS / 2),
            ),
            (0.0, 0.0, 0.0),
            wood,
        )
    ]
    leg_h = (S.TABLE_TOP_Z - S.TABLE_THICKNESS) / 2
    for sx, sy in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
        leg = S.Part("box", (0.025, 0.025, leg_h), (sx * (tx - 0.05), sy * (ty - 0.05), leg_h))
        table.append(_triangles(leg, (0.0, 0.0, 0.0), wood))
    entities = [SceneEntity(frame_id="world", id="table", triangles=table)]
    slots = S.slot_positions()
    for slot, obj in enumerate(S.scene_objects(list(permutation), undefined=undefined)):
        off = [float(c) for c in slots[slot]]
        tris = [_triangles(p, off, p.rgba or obj.rgba) for p in obj.parts()]
        entities.append(SceneEntity(frame_id="world", id=f"slot{slot}:{obj.name}", triangles=tris))
    return SceneUpdate(entities=entities)
