"""ACAP deformation features (9 per vertex), their normalisation, and the way back
from features to vertices (docs/representation.md#acap-features).

Reference = the category's template box in [0, 1]^3; target = a registered box
in world coordinates (same connectivity). Per vertex:

    T_i = (sum_j w_ij e'_ij e_ij^T + n'_i n_i^T)(sum_j w_ij e_ij e_ij^T + n_i n_i^T)^-1

over the 1-ring edges e (rest) and e' (deformed), w_ij = sqrt(sexp(cot weight)),
and n = unit vertex normal x 0.3 x mean 1-ring edge length. Polar decomposition
T = R S by SVD; features = (log R)[0,1], [0,2], [1,2] and S[0,0], [0,1], [0,2],
[1,1], [1,2], [2,2] (principal logarithm, |angle| <= pi).

Reconstruction solves the Poisson system L p' = b with the template's
cotangent Laplacian, b_i = sum_j (w_ij / 2)(T_i + T_j)(p_i - p_j), anchored at
vertex 0 and factorised once per template.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.box import TemplateBox, template_box
from tmnet_jax.geometry.topology import cotangent_weights, directed_edges, rodrigues, skew, vertex_normals

NUM_FEATURES = 9
ROTATION_CHANNELS = slice(0, 3)
SCALE_CHANNELS = slice(3, 9)
_NORMAL_SCALE = 0.3
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _sexp(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.0, np.exp(np.minimum(x, 0.0)), 1.0 + x)


def _per_vertex_sum(values: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """Sum per-edge values (E, k) into per-vertex sums (n, k)."""
    return np.stack([np.bincount(index, weights=values[:, c], minlength=n) for c in range(values.shape[1])], 1)


@dataclass(frozen=True, eq=False)
class _Operators:
    """Everything about a template that features and reconstruction reuse."""

    src: np.ndarray  # (E,) directed 1-ring edges i -> j, each once
    dst: np.ndarray
    acap_weight: np.ndarray  # (E,) sqrt(sexp(cot)) for the deformation gradient
    cot_weight: np.ndarray  # (E,) template cotangent weights for the Poisson system
    rest_edges: np.ndarray  # (E, 3) p_j - p_i of the template
    rest_normals: np.ndarray  # (N, 3) scaled template vertex normals
    rest_inverse: np.ndarray  # (N, 3, 3) (sum w e e^T + n n^T)^-1
    poisson_rhs: sp.csr_matrix  # (3N, 9E): maps per-edge (T_i + T_j) to b (see _poisson_rhs)
    solve: object  # factorised L[1:, 1:]
    num_vertices: int


def _scaled_normals(vertices, faces, src, dst, n) -> np.ndarray:
    lengths = np.linalg.norm(vertices[dst] - vertices[src], axis=1)
    mean_len = np.bincount(src, weights=lengths, minlength=n) / np.maximum(np.bincount(src, minlength=n), 1)
    return vertex_normals(vertices, faces) * (_NORMAL_SCALE * mean_len)[:, None]


def _outer_sum(a: np.ndarray, b: np.ndarray, weight: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """sum_k weight_k a_k b_k^T grouped by index -> (n, 3, 3)."""
    outer = (weight[:, None, None] * a[:, :, None] * b[:, None, :]).reshape(-1, 9)
    return _per_vertex_sum(outer, index, n).reshape(n, 3, 3)


@lru_cache(maxsize=None)
def _operators(box: TemplateBox) -> _Operators:
    v, f, n = box.vertices, box.faces, box.num_vertices
    src, dst, _ = directed_edges(f, n)
    cot = cotangent_weights(v, f, src, dst)
    acap_w = np.sqrt(_sexp(cot))
    e = v[dst] - v[src]
    normals = _scaled_normals(v, f, src, dst, n)
    rest = _outer_sum(e, e, acap_w, src, n) + normals[:, :, None] * normals[:, None, :]
    rest_inverse = np.linalg.inv(rest)

    # Laplacian L = D - W with the cotangent weights (symmetric: each directed edge once).
    w = sp.csr_matrix((cot, (src, dst)), shape=(n, n))
    lap = sp.diags(np.asarray(w.sum(1)).ravel()) - w
    solve = spla.factorized(sp.csc_matrix(lap[1:, 1:]))

    # b_i = sum_j (w_ij / 2)(T_i + T_j)(p_i - p_j): linear in the per-edge sums
    # M_k = T_i + T_j (E, 3, 3): b[i, r] += (w_k / 2) sum_c M_k[r, c] * (p_i - p_j)[c].
    d = -e  # p_i - p_j
    k = np.arange(len(src))
    rows = (3 * src[:, None, None] + np.arange(3)[None, :, None]).repeat(3, axis=2)
    cols = 9 * k[:, None, None] + 3 * np.arange(3)[None, :, None] + np.arange(3)[None, None, :]
    vals = (0.5 * cot)[:, None, None] * np.broadcast_to(d[:, None, :], (len(k), 3, 3))
    rhs = sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * n, 9 * len(k)))
    return _Operators(src, dst, acap_w, cot, e, normals, rest_inverse, rhs, solve, n)


def _check_vertices(box_vertices: np.ndarray, box: TemplateBox) -> np.ndarray:
    v = np.asarray(box_vertices, dtype=np.float64)
    if v.shape != (box.num_vertices, 3):
        raise ShapeError(f"box vertices must have shape ({box.num_vertices}, 3) for this template, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ShapeError("box vertices contain NaN or infinite values")
    return v


def deformation_gradients(box_vertices: np.ndarray, box: TemplateBox) -> np.ndarray:
    """Per-vertex deformation gradients T (N, 3, 3) from the template to `box_vertices`."""
    ops = _operators(box)
    v = _check_vertices(box_vertices, box)
    n = ops.num_vertices
    e_def = v[ops.dst] - v[ops.src]
    normals_def = _scaled_normals(v, box.faces, ops.src, ops.dst, n)
    lhs = _outer_sum(e_def, ops.rest_edges, ops.acap_weight, ops.src, n)
    lhs += normals_def[:, :, None] * ops.rest_normals[:, None, :]
    return lhs @ ops.rest_inverse


def _reject(x: np.ndarray, unit: np.ndarray) -> np.ndarray:
    """x minus its component along the unit vectors `unit` (..., 3)."""
    return x - (x * unit).sum(-1, keepdims=True) * unit


def _unit_or(x: np.ndarray, fallback: np.ndarray, eps) -> np.ndarray:
    """x normalised, or `fallback` normalised where |x| <= eps (rank-deficient T)."""
    length = np.linalg.norm(x, axis=-1, keepdims=True)
    chosen = np.where(length > eps, x, fallback)
    return chosen / np.maximum(np.linalg.norm(chosen, axis=-1, keepdims=True), 1e-300)


def _any_orthogonal(u: np.ndarray) -> np.ndarray:
    """A unit vector orthogonal to each unit vector u (..., 3)."""
    axis = np.eye(3)[np.argmin(np.abs(u), axis=-1)]
    return _unit_or(np.cross(u, axis), axis, 0.0)


def polar_decomposition(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """T (..., 3, 3) = R S with R a proper rotation and S symmetric.

    From the eigen-decomposition T^T T = V diag(sigma^2) V^T (the SVD's V and
    singular values): u_k = T v_k / sigma_k for the two largest, u_3 = u_1 x u_2,
    so det R = +1; when det T < 0 this negates the smallest singular value, as
    the SVD recipe of docs/representation.md#acap-features does. Robust to a rank-deficient T.
    """
    t = np.asarray(t, dtype=np.float64)
    # R does not depend on T's scale: find it from T scaled to a largest entry of 1, so that T^T T neither
    # underflows (a T of 1e-161 gives subnormal products, and R loses its orthogonality) nor overflows
    peak = np.abs(t).max(axis=(-2, -1), keepdims=True)
    unit = t / np.where(peak > 0, peak, 1.0)
    _, v = np.linalg.eigh(np.swapaxes(unit, -1, -2) @ unit)  # ascending eigenvalues
    v = v[..., ::-1]  # descending: v_1 largest
    v[..., :, 2] *= np.where(np.linalg.det(v) < 0, -1.0, 1.0)[..., None]
    tv = unit @ v
    eps = 1e-12 * np.maximum(np.linalg.norm(unit, axis=(-2, -1)), 1e-300)[..., None]
    u1 = _unit_or(tv[..., :, 0], v[..., :, 0], eps)
    u2 = _unit_or(_reject(tv[..., :, 1], u1), _reject(v[..., :, 1], u1), eps)
    u2 = _unit_or(u2, _any_orthogonal(u1), 1e-6)
    u = np.stack([u1, u2, np.cross(u1, u2)], axis=-1)
    r = u @ np.swapaxes(v, -1, -2)
    s = np.swapaxes(r, -1, -2) @ t
    return r, 0.5 * (s + np.swapaxes(s, -1, -2))


def rotation_log(r: np.ndarray) -> np.ndarray:
    """Principal logarithm of rotations (..., 3, 3) as skew matrices (..., 3, 3)."""
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0)
    theta = np.arccos(cos)
    asym = 0.5 * (r - np.swapaxes(r, -1, -2))
    sin = np.sin(theta)
    small = sin < 1e-6
    factor = np.where(small, 1.0 + theta**2 / 6.0, theta / np.where(small, 1.0, sin))
    log = factor[..., None, None] * asym
    near_pi = small & (theta > 1.0)
    if np.any(near_pi):
        # sin(theta) ~ 0 with theta ~ pi: the axis is the eigenvector of (R + I) / 2.
        b = 0.5 * (r[near_pi] + np.eye(3))
        col = np.argmax(np.diagonal(b, axis1=-2, axis2=-1), axis=-1)
        axis = b[np.arange(len(b)), :, col]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        # Keep the sign that agrees with the (tiny) antisymmetric part.
        hint = np.stack([asym[near_pi][:, 2, 1], asym[near_pi][:, 0, 2], asym[near_pi][:, 1, 0]], -1)
        axis *= np.where((axis * hint).sum(-1, keepdims=True) < 0, -1.0, 1.0)
        log[near_pi] = theta[near_pi][:, None, None] * skew(axis)
    return log


def acap_features(box_vertices: np.ndarray, category: str = "chair", box: TemplateBox | None = None) -> np.ndarray:
    """Deformation features (N, 9) of a registered box (N, 3) in world coordinates.

    Columns: log R (0,1), (0,2), (1,2), then S (0,0), (0,1), (0,2), (1,1), (1,2), (2,2).
    """
    box = box if box is not None else template_box(category)
    r, s = polar_decomposition(deformation_gradients(box_vertices, box))
    log = rotation_log(r)
    feats = np.empty((len(r), NUM_FEATURES))
    feats[:, 0], feats[:, 1], feats[:, 2] = log[:, 0, 1], log[:, 0, 2], log[:, 1, 2]
    for c, (i, j) in enumerate(_UPPER):
        feats[:, 3 + c] = s[:, i, j]
    return feats


def features_to_gradients(features: np.ndarray) -> np.ndarray:
    """Rebuild T = R S (N, 3, 3) from features (N, 9) (Rodrigues for R)."""
    f = np.asarray(features, dtype=np.float64)
    # log R = [[0, a, b], [-a, 0, c], [-b, -c, 0]] = skew(axis * theta) with axis*theta = (-c, b, -a).
    rotvec = np.stack([-f[:, 2], f[:, 1], -f[:, 0]], axis=1)
    r = rodrigues(rotvec)
    s = np.empty((len(f), 3, 3))
    for c, (i, j) in enumerate(_UPPER):
        s[:, i, j] = f[:, 3 + c]
        s[:, j, i] = f[:, 3 + c]
    return r @ s


def _poisson_solve(features: np.ndarray, ops: _Operators) -> np.ndarray:
    """Vertices (N, 3), vertex mean at the origin, whose edges best match T = R S of `features`."""
    t = features_to_gradients(features)
    m = t[ops.src] + t[ops.dst]
    b = (ops.poisson_rhs @ m.reshape(-1)).reshape(-1, 3)
    p = np.zeros((ops.num_vertices, 3))
    for c in range(3):
        p[1:, c] = ops.solve(b[1:, c])
    return p - p.mean(0)


def reconstruct_vertices(
    features: np.ndarray, category: str = "chair", center=None, box: TemplateBox | None = None, refine: int = 1
) -> np.ndarray:
    """Vertices (N, 3) from features (N, 9) (un-normalised).

    The shape is placed so that its vertex mean is `center` (3,), or the origin
    when `center` is None. The template's Laplacian is factorised once and
    reused. `refine` fixed-point steps p <- p + P(f) - P(acap(p)) (P = the
    Poisson solve) remove part of the bias of the per-vertex gradient fit
    (about a third of the error per step; ~10 ms each); 0 gives the plain solve.
    """
    box = box if box is not None else template_box(category)
    ops = _operators(box)
    f = np.asarray(features, dtype=np.float64)
    if f.shape != (ops.num_vertices, NUM_FEATURES):
        raise ShapeError(f"features must have shape ({ops.num_vertices}, 9) for this template, got {f.shape}")
    if not np.all(np.isfinite(f)):
        raise ShapeError("features contain NaN or infinite values")
    target = _poisson_solve(f, ops)
    p = target
    for _ in range(max(int(refine), 0)):
        p = p + target - _poisson_solve(acap_features(p, box=box), ops)
    if center is not None:
        p = p + np.asarray(center, dtype=np.float64).reshape(3)
    return p


# ---------------------------------------------------------------------------
# Normalisation to [-0.95, 0.95]


@dataclass(frozen=True)
class FeatureNormalizer:
    """x' = 1.9 (x - min) / (max - min) - 0.95, one range for the 3 rotation
    channels and one for the 6 scale/shear channels (computed on a training set)."""

    rot_min: float
    rot_max: float
    scale_min: float
    scale_max: float

    @classmethod
    def fit(cls, features) -> "FeatureNormalizer":
        """Ranges of a feature array (..., N, 9) or a list of (N, 9) arrays."""
        if isinstance(features, (list, tuple)):
            features = np.concatenate([np.asarray(x).reshape(-1, NUM_FEATURES) for x in features])
        f = np.asarray(features, dtype=np.float64).reshape(-1, NUM_FEATURES)
        if f.size == 0:
            raise ShapeError("cannot fit a feature normaliser on no data")
        rot, sc = f[:, ROTATION_CHANNELS], f[:, SCALE_CHANNELS]
        return cls(float(rot.min()), float(rot.max()), float(sc.min()), float(sc.max()))

    @classmethod
    def authors_chair(cls) -> "FeatureNormalizer":
        """The constants of the authors' chair data set."""
        return cls(-3.14214, 3.14224, -6.70715, 14.3377)

    def _ranges(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array([self.rot_min] * 3 + [self.scale_min] * 6)
        hi = np.array([self.rot_max] * 3 + [self.scale_max] * 6)
        span = np.where(hi - lo > 0, hi - lo, 1.0)
        return lo, span

    def normalize(self, features: np.ndarray) -> np.ndarray:
        """Raw features (..., 9) -> normalised (..., 9)."""
        lo, span = self._ranges()
        return 1.9 * (np.asarray(features) - lo) / span - 0.95

    def denormalize(self, normalized: np.ndarray) -> np.ndarray:
        """Normalised features (..., 9) -> raw (..., 9)."""
        lo, span = self._ranges()
        return (np.asarray(normalized) + 0.95) / 1.9 * span + lo

    def to_dict(self) -> dict[str, float]:
        return {
            "rot_min": self.rot_min,
            "rot_max": self.rot_max,
            "scale_min": self.scale_min,
            "scale_max": self.scale_max,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "FeatureNormalizer":
        return cls(float(d["rot_min"]), float(d["rot_max"]), float(d["scale_min"]), float(d["scale_max"]))
