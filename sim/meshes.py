"""Triangle meshes of the scene description's parts, for the 3-D views (Viser).

The simulator's viewer (sim/viewer.py) and the console's 3-D view (server/view3d/viser_view.py)
both draw the scene from sim/scene.py through these functions.
"""

from __future__ import annotations

import numpy as np

from sim.geometry import quat_to_mat
from sim.scene import Part, meshes


def uv_sphere(n_lat: int = 10, n_lon: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere as a latitude/longitude triangle mesh."""
    lat = np.linspace(0, np.pi, n_lat + 1)
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    v = np.stack([np.sin(la) * np.cos(lo), np.sin(la) * np.sin(lo), np.cos(la)], -1).reshape(-1, 3)
    f = []
    for i in range(n_lat):
        for j in range(n_lon):
            a = i * n_lon + j
            b = i * n_lon + (j + 1) % n_lon
            c = (i + 1) * n_lon + (j + 1) % n_lon
            d = (i + 1) * n_lon + j
            f.append((a, d, c))
            f.append((a, c, b))
    return v, np.asarray(f, dtype=np.int32)


def cylinder(n: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Unit cylinder: radius 1, z from −1 to 1, closed."""
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], -1)
    bottom = np.column_stack([ring, -np.ones(n)])
    top = np.column_stack([ring, np.ones(n)])
    v = np.vstack([bottom, top, [[0, 0, -1]], [[0, 0, 1]]])
    cb, ct = 2 * n, 2 * n + 1
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [(i, j, n + j), (i, n + j, n + i), (cb, j, i), (ct, n + i, n + j)]
    return v, np.asarray(f, dtype=np.int32)


def box() -> tuple[np.ndarray, np.ndarray]:
    """Cube with corners at ±1."""
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    f = [
        (0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
        (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3),
    ]  # fmt: skip
    return v, np.asarray(f, dtype=np.int32)


def part_mesh(part: Part) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh (vertices in the owner's frame, faces) of one scene part."""
    s = part.size
    if part.geom == "box":
        v, f = box()
        v = v * np.asarray(s[:3])
    elif part.geom == "sphere":
        v, f = uv_sphere()
        v = v * s[0]
    elif part.geom == "ellipsoid":
        v, f = uv_sphere()
        v = v * np.asarray(s[:3])
    elif part.geom == "cylinder":
        v, f = cylinder()
        v = v * np.array([s[0], s[0], s[1]])
    elif part.geom == "capsule":
        v, f = uv_sphere()
        v = v * s[0]
        v[:, 2] += np.sign(v[:, 2]) * s[1]
    elif part.geom == "mesh":
        assert part.mesh is not None
        v, f = meshes()[part.mesh]
        v = v * np.asarray(s[:3])
    else:
        raise ValueError(f"unknown part geom {part.geom!r}")
    v = v @ quat_to_mat(part.quat).T + np.asarray(part.pos)
    return v.astype(np.float32), f.astype(np.int32)


def rgb255(rgba: tuple[float, ...]) -> tuple[int, int, int]:
    """RGBA in [0, 1] → an RGB triple in 0…255 (clamped)."""
    r, g, b = (round(255 * max(0.0, min(1.0, float(c)))) for c in rgba[:3])
    return r, g, b
