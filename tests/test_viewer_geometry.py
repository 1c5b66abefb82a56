"""The viewer's unit meshes: back faces are culled when they are drawn (renderer.MESH_STATE), so
every triangle must face outward, counter-clockwise seen from outside (OpenGL's front face), and
agree with the normals the lighting uses."""

from __future__ import annotations

import numpy as np
import pytest

from coach_live.viewer.geometry import cone_mesh, cylinder_mesh, sphere_mesh


def _convex_outward(tri: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """From the solid's centre to each triangle's centre (a closed convex mesh)."""
    return tri.mean(axis=1) - verts[:, :3].mean(axis=0)


def _radial(tri: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Away from the z axis (the open tube)."""
    return tri.mean(axis=1) * [1.0, 1.0, 0.0]


@pytest.mark.parametrize("mesh, outward", [(sphere_mesh(0), _convex_outward), (sphere_mesh(1), _convex_outward),
                                           (cone_mesh(), _convex_outward), (cylinder_mesh(), _radial)],
                         ids=["icosahedron", "icosphere", "cone", "cylinder"])
def test_every_triangle_is_counter_clockwise_seen_from_outside(mesh, outward):
    verts, idx = mesh
    tri = verts[idx.reshape(-1, 3), :3].astype(np.float64)
    facing = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # counter-clockwise: toward the viewer
    out = outward(tri, verts.astype(np.float64))
    assert (np.einsum("ij,ij->i", facing, out) > 0).all()
    normals = verts[idx.reshape(-1, 3), 3:].astype(np.float64).mean(axis=1)
    assert (np.einsum("ij,ij->i", normals, out) > 0).all()
