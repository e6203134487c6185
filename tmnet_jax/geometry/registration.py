"""Non-rigid registration of the template box to a part mesh (docs/representation.md#registration-energy).

A port of the energy of the authors' `NonRigidAlignment3Dnew`. Per iteration,
over box vertices z (N, 3) and linearised per-vertex rotations w (N, 3):

    E = w1 sum_i (n_p . (z_i - p_i))^2                 point-to-plane
      + w2 sum_i |z_i - p_i|^2                          point-to-point
      + w4 sum_{directed face edges ij} |(z_i - z_j) - (e_ij + w_j x e_ij)|^2
      + w_rot sum_i |w_i|^2

with p_i the closest target point (libigl AABB), n_p its face normal and e_ij
the rest edges, which are rotated by R(w_j) after each solve (ARAP-like
accumulation). The normal equations (6N unknowns) are assembled on a fixed
sparsity pattern and solved with Jacobi-preconditioned CG, warm-started.
Registration runs on the part normalised to a unit bounding-box diagonal, so
the weights mean the same for parts of every size.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse.linalg as spla

from tmnet_jax.geometry.box import TemplateBox, template_box
from tmnet_jax.geometry.fitting import BoxFrame, fit_box
from tmnet_jax.geometry.mesh_io import Mesh, validate_mesh
from tmnet_jax.geometry.metrics import SurfaceDistance, sample_surface
from tmnet_jax.geometry.topology import BlockPattern, directed_edges, rodrigues, skew


@dataclass(frozen=True)
class RegistrationConfig:
    """Weights and schedule of the registration (defaults: the authors' values).

    iterations: outer iterations (closest points + one linear solve each).
    w_plane: point-to-plane weight w1.
    w_point: point-to-point weight w2 before `point_switch` ...
    w_point_late: ... and from iteration `point_switch` on (1-based).
    w_rigid: initial edge-rigidity weight w4; multiplied after each iteration by
        `rigid_decay` for the first `rigid_decay_iterations` iterations and by
        `rigid_decay_late` after them, and by `stall_decay` more when the mean
        vertex step falls below `stall_step` (in units of the part's diagonal).
    w_rotation: weight of |w|^2.
    w_coverage: weight of a target-to-box term, our addition to the authors'
        energy (0 gives exactly theirs): `coverage_samples` points sampled on the
        target pull their nearest box vertex, so that hole walls and cavities,
        which no box vertex is closest to, get covered too. 0.25 halves the
        target-to-box distance on a thick ring at no cost elsewhere.
    oriented: fit an oriented instead of an axis-aligned box first.
    min_extent_fraction: thinnest initial box side, relative to its longest.
    cg_rtol, cg_maxiter: conjugate-gradient tolerance and iteration cap per solve.
    """

    iterations: int = 40
    w_plane: float = 7.0
    w_point: float = 100.0
    w_point_late: float = 20.0
    point_switch: int = 20
    w_rigid: float = 40.0
    rigid_decay: float = 0.8
    rigid_decay_iterations: int = 20
    rigid_decay_late: float = 0.97
    stall_step: float = 1e-4
    stall_decay: float = 0.9
    w_rotation: float = 1.0
    w_coverage: float = 0.25
    coverage_samples: int = 8000
    oriented: bool = False
    min_extent_fraction: float = 0.02
    cg_rtol: float = 1e-7
    cg_maxiter: int = 300


@dataclass
class RegistrationResult:
    """Registered box vertices (N, 3) in world units and per-iteration diagnostics."""

    vertices: np.ndarray
    frame: BoxFrame
    mean_distance: list[float] = field(default_factory=list)  # box vertex -> target, world units
    cg_iterations: list[int] = field(default_factory=list)


class _Problem:
    """The fixed structure of the registration system for one template box."""

    def __init__(self, box: TemplateBox):
        n = box.num_vertices
        self.n = n
        src, dst, count = directed_edges(box.faces, n)
        self.src, self.dst, self.count = src, dst, count.astype(np.float64)
        z = np.arange(n)
        w = n + z
        # Block layout: [zz vertex | ww vertex | zw vertex | wz vertex | zz edge | zw edge | wz edge]
        rows = np.concatenate([z, w, z, w, src, src, n + dst])
        cols = np.concatenate([z, w, w, z, dst, n + dst, src])
        self.pattern = BlockPattern(rows, cols, 2 * n)
        # Sum over all directed edges touching a vertex (as source or target).
        self.edge_degree = 2.0 * np.bincount(src, weights=self.count, minlength=n)

    def system(self, rest_edges, targets, normals, w_plane, w_point, w_rigid, w_rotation, coverage=None):
        """Normal matrix (6N x 6N, CSR) and right-hand side (6N,) of one iteration.

        coverage: optional (weight per vertex (N,), weighted target sum (N, 3)).
        """
        n, eye = self.n, np.eye(3)
        m = w_rigid * self.count
        e_skew = skew(rest_edges)  # (E, 3, 3) = [e]_x
        zz_v = (
            w_plane * normals[:, :, None] * normals[:, None, :]
            + (w_point + w_rigid * self.edge_degree)[:, None, None] * eye
        )
        if coverage is not None:
            zz_v = zz_v + coverage[0][:, None, None] * eye
        ete = (rest_edges**2).sum(1)[:, None, None] * eye - rest_edges[:, :, None] * rest_edges[:, None, :]
        ww_v = w_rotation * np.broadcast_to(eye, (n, 3, 3)) + _sum_blocks(m[:, None, None] * ete, self.dst, n)
        zw_v = -_sum_blocks(m[:, None, None] * e_skew, self.dst, n)
        zz_e = (-2.0 * m)[:, None, None] * eye
        zw_e = m[:, None, None] * e_skew
        blocks = np.concatenate([zz_v, ww_v, zw_v, zw_v.transpose(0, 2, 1), zz_e, zw_e, zw_e.transpose(0, 2, 1)])
        rhs_z = w_plane * normals * (normals * targets).sum(1, keepdims=True) + w_point * targets
        me = m[:, None] * rest_edges
        rhs_z += _sum_rows(me, self.src, n) - _sum_rows(me, self.dst, n)
        if coverage is not None:
            rhs_z += coverage[1]
        rhs = np.concatenate([rhs_z.ravel(), np.zeros(3 * n)])
        return self.pattern.matrix(blocks), rhs


def _sum_blocks(values: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """Sum (E, 3, 3) blocks into (n, 3, 3) by index."""
    flat = np.stack([np.bincount(index, weights=values[:, r, c], minlength=n) for r in range(3) for c in range(3)], 1)
    return flat.reshape(n, 3, 3)


def _sum_rows(values: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """Sum (E, 3) rows into (n, 3) by index."""
    return np.stack([np.bincount(index, weights=values[:, c], minlength=n) for c in range(3)], 1)


_PROBLEMS: dict[int, _Problem] = {}


def _problem(box: TemplateBox) -> _Problem:
    key = id(box)
    if key not in _PROBLEMS:
        _PROBLEMS[key] = _Problem(box)
    return _PROBLEMS[key]


def _face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    n = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def register_to_mesh(
    target: Mesh, box: TemplateBox, config: RegistrationConfig = RegistrationConfig()
) -> RegistrationResult:
    """Register a template box to a validated target mesh; see `register_box`."""
    from threadpoolctl import threadpool_limits

    # The solves are many small vector operations: BLAS threads only contend
    # (4x slower on a busy 2-core machine), so registration runs on one.
    with threadpool_limits(limits=1, user_api="blas"):
        return _register(target, box, config)


def _register(target: Mesh, box: TemplateBox, config: RegistrationConfig) -> RegistrationResult:
    v_world = target.vertices
    center = 0.5 * (v_world.min(0) + v_world.max(0))
    scale = 1.0 / target.diagonal
    tv = np.ascontiguousarray((v_world - center) * scale)
    tf = np.ascontiguousarray(target.faces)
    surface = SurfaceDistance(tv, tf)
    face_normals = _face_normals(tv, tf)
    samples = None
    if config.w_coverage > 0:
        from scipy.spatial import cKDTree

        samples = sample_surface(tv, tf, config.coverage_samples)
        per_sample = config.w_coverage * box.num_vertices / len(samples)

    frame = fit_box(tv, oriented=config.oriented, min_extent_fraction=config.min_extent_fraction)
    z = frame.place(box.vertices)
    problem = _problem(box)
    rest = z[problem.src] - z[problem.dst]  # rest edges e_ij, matching (z_i - z_j) in the energy
    w_rigid = config.w_rigid
    result = RegistrationResult(vertices=z, frame=frame)
    x = np.zeros(6 * problem.n)
    for it in range(1, config.iterations + 1):
        distance, face_idx, closest = surface.closest(z)
        result.mean_distance.append(float(distance.mean()) / scale)
        w_point = config.w_point if it < config.point_switch else config.w_point_late
        coverage = None
        if samples is not None:
            _, nearest = cKDTree(z).query(samples)
            weight = per_sample * np.bincount(nearest, minlength=problem.n).astype(np.float64)
            coverage = (weight, per_sample * _sum_rows(samples, nearest, problem.n))
        a, b = problem.system(
            rest, closest, face_normals[face_idx], config.w_plane, w_point, w_rigid, config.w_rotation, coverage
        )
        diag = a.diagonal()
        precond = spla.LinearOperator(a.shape, matvec=lambda r, d=1.0 / diag: d * r, dtype=np.float64)
        x[: 3 * problem.n] = z.ravel()
        x[3 * problem.n :] = 0.0
        counter = _Counter()
        x, _ = spla.cg(a, b, x0=x, rtol=config.cg_rtol, maxiter=config.cg_maxiter, M=precond, callback=counter)
        result.cg_iterations.append(counter.n)
        z_new = x[: 3 * problem.n].reshape(-1, 3)
        w = x[3 * problem.n :].reshape(-1, 3)
        step = float(np.linalg.norm(z_new - z, axis=1).mean())
        z = z_new
        rest = np.einsum("kab,kb->ka", rodrigues(w)[problem.dst], rest)  # one rotation per vertex, gathered per edge
        w_rigid *= config.rigid_decay if it <= config.rigid_decay_iterations else config.rigid_decay_late
        if step < config.stall_step:
            w_rigid *= config.stall_decay
    result.vertices = z / scale + center
    result.frame = BoxFrame(frame.origin / scale + center, frame.axes, frame.extents / scale)
    return result


class _Counter:
    def __init__(self):
        self.n = 0

    def __call__(self, _):
        self.n += 1


def register_box(
    part_vertices,
    part_faces,
    category: str = "chair",
    config: RegistrationConfig = RegistrationConfig(),
    source: str = "<part>",
    box: TemplateBox | None = None,
) -> np.ndarray:
    """Register the category's template box to a part mesh.

    part_vertices: (V, 3) world coordinates; part_faces: (F, 3) or polygon faces
    (triangulated). Returns the registered box vertices (N, 3) in the part's
    world coordinates, in the template's vertex order. Raises InvalidMeshError
    (naming `source`) for empty, non-finite or degenerate input and
    UnknownCategoryError for an unknown category.
    """
    box = box if box is not None else template_box(category)
    mesh = validate_mesh(part_vertices, part_faces, source)
    return register_to_mesh(mesh, box, config).vertices
