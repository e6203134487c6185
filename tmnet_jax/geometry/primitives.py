"""Analytic test meshes: the registration targets of the acceptance tests and
the building blocks of the built-in shapes. All return validated `Mesh`es."""

from __future__ import annotations

import numpy as np
import trimesh

from tmnet_jax.geometry.mesh_io import Mesh, validate_mesh


def _mesh(m: trimesh.Trimesh, name: str) -> Mesh:
    return validate_mesh(m.vertices, m.faces, name)


def _subdivided_box(extents, subdivisions: int = 3) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    for _ in range(subdivisions):
        m = m.subdivide()
    return m


def box(extents=(1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0)) -> Mesh:
    """An axis-aligned box with the given edge lengths around `center`."""
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return _mesh(m, "box")


def tapered_bent_box(extents=(0.3, 1.0, 0.3), taper: float = 0.5, bend: float = 0.35, center=(0, 0, 0)) -> Mesh:
    """A box along y whose cross-section shrinks by `taper` towards the top and whose
    axis bends sideways in x by `bend` x its height (a parabola)."""
    m = _subdivided_box(extents, 4)
    v = m.vertices.copy()
    h = extents[1]
    t = (v[:, 1] + 0.5 * h) / h  # 0 at the bottom, 1 at the top
    s = 1.0 - taper * t
    v[:, 0] *= s
    v[:, 2] *= s
    v[:, 0] += bend * h * t**2
    m = trimesh.Trimesh(v + np.asarray(center), m.faces, process=False)
    return _mesh(m, "tapered_bent_box")


def cylinder(radius: float = 0.2, height: float = 1.0, center=(0, 0, 0), sections: int = 48, axis: int = 1) -> Mesh:
    """A closed cylinder whose axis is world axis `axis` (default y, like a chair leg)."""
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    if axis != 2:
        rot = trimesh.geometry.align_vectors([0, 0, 1], np.eye(3)[axis])
        m.apply_transform(rot)
    m.apply_translation(center)
    return _mesh(m, "cylinder")


def curved_slab(
    width: float = 1.0, height: float = 1.0, thickness: float = 0.08, sag: float = 0.15, center=(0, 0, 0)
) -> Mesh:
    """A thin slab in the xy plane bent backwards in z along x (like a curved chair back)."""
    m = _subdivided_box((width, height, thickness), 4)
    v = m.vertices.copy()
    u = v[:, 0] / (0.5 * width)
    v[:, 2] -= sag * width * (u**2)
    m = trimesh.Trimesh(v + np.asarray(center), m.faces, process=False)
    return _mesh(m, "curved_slab")


def thick_ring(
    outer: float = 0.5, inner: float = 0.25, height: float = 0.4, center=(0, 0, 0), sections: int = 48
) -> Mesh:
    """An annulus (a thick ring with a through-hole along y)."""
    m = trimesh.creation.annulus(r_min=inner, r_max=outer, height=height, sections=sections)
    rot = trimesh.geometry.align_vectors([0, 0, 1], [0, 1, 0])
    m.apply_transform(rot)
    m.apply_translation(center)
    return _mesh(m, "thick_ring")


def combine(meshes: list[Mesh], name: str) -> Mesh:
    """One mesh made of several (e.g. the slats of a chair back as one part)."""
    vertices, faces, offset = [], [], 0
    for m in meshes:
        vertices.append(m.vertices)
        faces.append(m.faces + offset)
        offset += len(m.vertices)
    return validate_mesh(np.concatenate(vertices), np.concatenate(faces), name)


def translated(mesh: Mesh, offset, name: str | None = None) -> Mesh:
    """A copy of `mesh` moved by `offset` (3,)."""
    return Mesh(mesh.vertices + np.asarray(offset, dtype=np.float64), mesh.faces, name or mesh.source)
