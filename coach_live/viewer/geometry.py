"""Unit meshes for the mannequin, arrows and floor (numpy only, no GL).

Every mesh is drawn instanced: the vertex shader stretches a *unit* mesh between two points
``a`` and ``b`` with a radius, so one buffer of (a, b, radius, colour) rows draws all the
capsules (or spheres, or arrow heads) of a frame in one call.  The unit meshes therefore live
in a frame where z runs along the segment: the cylinder spans z in [0, 1] with radius 1, the
cone has its base at z = 0 and tip at z = 1, and the sphere is centred at the origin with
radius 1 (drawn with ``b = a + (0, 0, r)`` so the z stretch equals the radius).
"""

from __future__ import annotations

import numpy as np


def sphere_mesh(subdivisions: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere as (vertices (N, 6) position+normal float32, triangle indices uint32): an
    icosahedron with each triangle split in four ``subdivisions`` times, its vertices pushed onto
    the sphere.  Its triangles are all about the same size (a latitude-longitude sphere crowds
    them at its poles), so few of them give a round outline from every side: once split, 80
    triangles keep the outline within 7 % of the radius (under a pixel for a joint sphere of 12 px
    radius, the usual size), and Mesa's software rasteriser (llvmpipe) pays for every triangle of
    every sphere in every frame."""
    g = (1.0 + 5.0 ** 0.5) / 2.0
    pts = [(-1, g, 0), (1, g, 0), (-1, -g, 0), (1, -g, 0), (0, -1, g), (0, 1, g), (0, -1, -g), (0, 1, -g),
           (g, 0, -1), (g, 0, 1), (-g, 0, -1), (-g, 0, 1)]
    verts = [np.asarray(p, dtype=np.float64) / np.linalg.norm(p) for p in pts]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
             (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11),
             (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(subdivisions):
        middle: dict[tuple[int, int], int] = {}

        def mid(a: int, b: int) -> int:
            key = (min(a, b), max(a, b))
            if key not in middle:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                middle[key] = len(verts) - 1
            return middle[key]

        faces = [f for a, b, c in faces
                 for f in ((a, mid(a, b), mid(c, a)), (b, mid(b, c), mid(a, b)), (c, mid(c, a), mid(b, c)),
                           (mid(a, b), mid(b, c), mid(c, a)))]
    pos = np.array(verts)
    return np.hstack([pos, pos]).astype(np.float32), np.asarray(faces, dtype=np.uint32).reshape(-1)


def cylinder_mesh(segments: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Open unit cylinder along z in [0, 1] (the joint spheres cap it into a capsule)."""
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    c, s = np.cos(phi), np.sin(phi)
    bottom = np.stack([c, s, np.zeros_like(c), c, s, np.zeros_like(c)], axis=-1)
    top = np.stack([c, s, np.ones_like(c), c, s, np.zeros_like(c)], axis=-1)
    verts = np.vstack([bottom, top]).astype(np.float32)
    n = segments + 1
    idx = []
    for k in range(segments):
        idx += [k, k + 1, n + k, n + k, k + 1, n + k + 1]
    return verts, np.asarray(idx, dtype=np.uint32)


def cone_mesh(segments: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Unit cone, base disc at z = 0 (radius 1), tip at z = 1, with its base closed."""
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    c, s = np.cos(phi), np.sin(phi)
    k = 1.0 / np.sqrt(2.0)  # side normal of a 45-degree cone in the unit frame
    rim = np.stack([c, s, np.zeros_like(c), c * k, s * k, np.full_like(c, k)], axis=-1)
    tips = np.stack([np.zeros_like(c), np.zeros_like(c), np.ones_like(c), c * k, s * k, np.full_like(c, k)], axis=-1)
    base_rim = np.stack([c, s, np.zeros_like(c), np.zeros_like(c), np.zeros_like(c), -np.ones_like(c)], axis=-1)
    centre = np.array([[0, 0, 0, 0, 0, -1]], dtype=np.float64)
    verts = np.vstack([rim, tips, base_rim, centre]).astype(np.float32)
    n = segments + 1
    idx = []
    for j in range(segments):
        idx += [j, j + 1, n + j]
        idx += [3 * n, 2 * n + j + 1, 2 * n + j]
    return verts, np.asarray(idx, dtype=np.uint32)


def grid_lines(half_size: float = 3.0, step: float = 0.5) -> np.ndarray:
    """Floor grid on the y = 0 plane as line-segment endpoints (N, 3) float32."""
    ticks = np.arange(-half_size, half_size + 1e-9, step)
    lines = []
    for t in ticks:
        lines += [(t, 0.0, -half_size), (t, 0.0, half_size), (-half_size, 0.0, t), (half_size, 0.0, t)]
    return np.asarray(lines, dtype=np.float32)
