"""Geometric evaluation of the learned geometry (PartVAEs + SP-VAE).

- `evaluate_reconstruction`: held-out shapes through the SP-VAE posterior mean
  and the PartVAE decoders, compared with their registered boxes: surface
  Chamfer distance as a fraction of the true shape's bounding-box diagonal,
  part existence accuracy.
- `sample_checks`: what every generated shape must satisfy: finite vertices,
  inside the unit cube after normalisation, chair legs reaching the floor
  (gap as a fraction of the height), mirror pairs exact.
- `novelty`: nearest-training-shape Chamfer distance of each sample on 1,024
  surface points of unit-cube-normalised shapes (the paper's protocol), with the
  training shapes' own nearest-other-training distances for reference and the
  distance an exact copy would have (a training shape against itself resampled:
  the sampling-noise floor).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from scipy.spatial import cKDTree

from tmnet_jax.data.augment import different_shapes
from tmnet_jax.data.dataset import Dataset
from tmnet_jax.geometry.assembly import floor_gaps, merge_parts, mirror_error
from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.metrics import chamfer_distance, sample_surface
from tmnet_jax.geometry.render import unit_cube_normalization
from tmnet_jax.progress import Progress
from tmnet_jax.runs.layout import RunLayout
from tmnet_jax.sampling.geometry import GeneratedGeometry, GeometryModel

NOVELTY_POINTS = 1024


def describe(values: Sequence[float]) -> dict[str, float]:
    """{"count", "mean", "min", "p10", "median", "p90", "max"} of a list of numbers ({"count": 0} when empty)."""
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return {"count": 0}
    q = np.percentile(a, [0, 10, 50, 90, 100])
    return {
        "count": int(a.size),
        "mean": float(a.mean()),
        "min": float(q[0]),
        "p10": float(q[1]),
        "median": float(q[2]),
        "p90": float(q[3]),
        "max": float(q[4]),
    }


def true_shape(dataset: Dataset, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(merged vertices, faces, exists (n,), structure (n, 2n+9)) of a data set shape's registered boxes."""
    g = dataset.geometry(name)
    exists = g["exists"].astype(bool)
    v, f = merge_parts(g["vertices"], exists, template_box(dataset.category))
    return v, f, exists, g["structure"]


def evaluate_reconstruction(
    model: GeometryModel, dataset: Dataset, workdir, split: str = "test", progress: bool = True
) -> dict[str, Any]:
    """SP-VAE + PartVAE reconstruction of `split` (see the module docstring); chamfer is symmetric and relative."""
    latents = RunLayout(workdir).read_part_latents()
    names = dataset.split(split)
    bar = Progress(len(names), label="reconstruct", enabled=progress)
    chamfers, exists_ok, parts, rows = [], 0, 0, []
    for name in names:
        v_true, f_true, exists, structure = true_shape(dataset, name)
        z = model.encode(latents[name][None], structure[None].astype(np.float32))
        decoded = model.decode(z)[0]
        v, f = decoded.shape.merged()
        diag = float(np.linalg.norm(v_true.max(0) - v_true.min(0)))
        chamfer = chamfer_distance(v, f, v_true, f_true, samples=5000).relative(diag).symmetric
        chamfers.append(chamfer)
        exists_ok += int((decoded.exists == exists).sum())
        parts += len(exists)
        rows.append({"shape": name, "chamfer": chamfer, "exists_errors": int((decoded.exists != exists).sum())})
        bar.update(1)
    bar.close()
    return {
        "split": split,
        "shapes": len(names),
        "chamfer": float(np.mean(chamfers)),
        "chamfer_stats": describe(chamfers),
        "exists_accuracy": exists_ok / max(parts, 1),
        "per_shape": rows,
    }


def _leg_gaps(vertices: np.ndarray, exists: np.ndarray, leg_parts: list[int]) -> list[float]:
    present = vertices[exists]
    lo, hi = present[..., 1].min(), present[..., 1].max()
    height = max(hi - lo, 1e-12)
    return [float((vertices[p][:, 1].min() - lo) / height) for p in leg_parts if exists[p]]


def sample_checks(samples: list[GeneratedGeometry], part_names: Sequence[str]) -> dict[str, Any]:
    """The per-sample requirements over a list of generated shapes (before and after assembly where it matters).

    finite: every vertex finite; in_unit_cube: normalised vertices within [-0.5, 0.5]^3;
    leg_gap: per chair leg (parts named leg*), its lowest point above the shape's lowest point
    as a fraction of the height (assembled and raw); floor_part_gap: the same for the parts the
    structure says rest on the floor (what assembly aligns); mirror_error: per mirror pair, mean vertex
    distance to the mirrored partner as a fraction of the shape diagonal (assembled and raw);
    pairs: how many samples have each pair.
    """
    legs = [i for i, name in enumerate(part_names) if "leg" in name]
    finite = cube = 0
    gaps, raw_gaps, floor_part_gaps, mirror, raw_mirror, pair_counts, floor_ok = [], [], [], [], [], {}, 0
    for s in samples:
        v = s.shape.vertices
        ok = bool(np.all(np.isfinite(v[s.exists])) and np.all(np.isfinite(s.raw_vertices[s.exists])))
        finite += ok
        if not ok:
            continue
        merged, _ = s.shape.merged()
        center, scale = unit_cube_normalization(merged)
        cube += bool(np.all(np.abs((merged - center) * scale) <= 0.5 + 1e-9))
        g = _leg_gaps(v, s.exists, legs)
        gaps += g
        raw_gaps += _leg_gaps(s.raw_vertices, s.exists, legs)
        floor_ok += bool(g) and max(g) <= 0.02
        diag = float(np.linalg.norm(merged.max(0) - merged.min(0)))
        for pair in s.shape.pairs:
            key = f"{part_names[pair.source]}/{part_names[pair.target]}"
            pair_counts[key] = pair_counts.get(key, 0) + 1
            mirror.append(mirror_error(v[pair.source], v[pair.target], pair.plane, s.shape.box, pair.axis) / diag)
            raw_mirror.append(
                mirror_error(
                    s.raw_vertices[pair.source], s.raw_vertices[pair.target], pair.plane, s.shape.box, pair.axis
                )
                / diag
            )
        floor_part_gaps += list(floor_gaps(v, s.exists, s.structure).values())
    n = len(samples)
    return {
        "samples": n,
        "finite": finite,
        "in_unit_cube": cube,
        "legs_on_floor": floor_ok,
        "leg_gap": describe(gaps),
        "leg_gap_raw": describe(raw_gaps),
        "floor_part_gap": describe(floor_part_gaps),
        "mirror_error": describe(mirror),
        "mirror_error_raw": describe(raw_mirror),
        "pairs": pair_counts,
        "parts_per_sample": describe([int(s.exists.sum()) for s in samples]),
    }


def normalised_points(
    vertices: np.ndarray, faces: np.ndarray, count: int = NOVELTY_POINTS, seed: int = 0
) -> np.ndarray:
    """`count` surface points (count, 3) of a mesh normalised into the unit cube (centred, longest side 1)."""
    center, scale = unit_cube_normalization(vertices)
    return (sample_surface(vertices, faces, count, seed) - center) * scale


def point_chamfer(a_tree: cKDTree, a: np.ndarray, b_tree: cKDTree, b: np.ndarray) -> float:
    """Symmetric Chamfer distance (mean nearest-neighbour distance both ways, averaged) of two point sets."""
    return 0.5 * (float(b_tree.query(a)[0].mean()) + float(a_tree.query(b)[0].mean()))


def novelty(
    samples: list[GeneratedGeometry],
    dataset: Dataset,
    split: str = "train",
    progress: bool = True,
    points: int = NOVELTY_POINTS,
) -> dict[str, Any]:
    """Nearest-training-shape Chamfer distance per sample and, for reference, of every training
    shape to its nearest other training shape, not one of its augmented copies (unit-cube units, `points`
    surface points, the paper's 1,024)."""
    train = [normalised_points(*true_shape(dataset, name)[:2], count=points) for name in dataset.split(split)]
    train_trees = [cKDTree(p) for p in train]
    bar = Progress(len(samples) + len(train), label="novelty", enabled=progress)
    nearest, nearest_name = [], []
    for s in samples:
        p = normalised_points(*s.shape.merged(), count=points, seed=1)
        tree = cKDTree(p)
        d = [point_chamfer(tree, p, t, q) for t, q in zip(train_trees, train)]
        k = int(np.argmin(d))
        nearest.append(d[k])
        nearest_name.append(dataset.split(split)[k])
        bar.update(1)
    reference, copy, names = [], [], dataset.split(split)
    for i, (t, q) in enumerate(zip(train_trees, train)):
        others = [j for j in range(len(train)) if different_shapes(names[i], names[j])]  # not its augmented copies
        reference.append(min((point_chamfer(t, q, train_trees[j], train[j]) for j in others), default=float("nan")))
        resampled = normalised_points(*true_shape(dataset, dataset.split(split)[i])[:2], count=points, seed=1)
        copy.append(point_chamfer(cKDTree(resampled), resampled, t, q))
        bar.update(1)
    bar.close()
    return {
        "points": points,
        "nearest_training": describe(nearest),
        "training_to_training": describe(reference),
        "copy_floor": describe(copy),
        "per_sample": [{"nearest": n, "distance": d} for n, d in zip(nearest_name, nearest)],
    }
