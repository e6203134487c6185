"""The box representation of a whole shape: every part registered, its ACAP
features, its fit quality, and the shape's structure codes."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from tmnet_jax.geometry.acap import acap_features, reconstruct_vertices
from tmnet_jax.geometry.box import TemplateBox, template_box
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.mesh_io import Mesh
from tmnet_jax.geometry.metrics import Chamfer, chamfer_distance
from tmnet_jax.geometry.registration import RegistrationConfig, register_to_mesh
from tmnet_jax.geometry.structure import StructureConfig, structure_codes


@dataclass
class BoxPart:
    """One registered part.

    vertices: (N, 3) registered box in world units; features: (N, 9) raw ACAP
    features; chamfer: box vs source surface, relative to the source's diagonal;
    roundtrip_error: mean |reconstruct(features) - vertices| / diagonal;
    seconds: wall time of registration, features and reconstruction.
    """

    name: str
    source: Mesh
    vertices: np.ndarray
    features: np.ndarray
    chamfer: Chamfer
    roundtrip_error: float
    seconds: dict[str, float] = field(default_factory=dict)


@dataclass
class BoxShape:
    """A shape as boxes: parts in category order (absent ones omitted) and structure codes (n, 2n+9)."""

    name: str
    category: str
    box: TemplateBox
    parts: dict[str, BoxPart]
    structure: np.ndarray

    def box_meshes(self) -> dict[str, Mesh]:
        return {name: Mesh(p.vertices, np.asarray(self.box.faces), name) for name, p in self.parts.items()}


def register_part(
    name: str, mesh: Mesh, box: TemplateBox, config: RegistrationConfig = RegistrationConfig(), samples: int = 10000
) -> BoxPart:
    """Register, featurise and round-trip one part; measures fit and timings."""
    t0 = time.perf_counter()
    vertices = register_to_mesh(mesh, box, config).vertices
    t1 = time.perf_counter()
    features = acap_features(vertices, box=box)
    t2 = time.perf_counter()
    rebuilt = reconstruct_vertices(features, box=box, center=vertices.mean(0))
    t3 = time.perf_counter()
    diag = mesh.diagonal
    chamfer = chamfer_distance(vertices, box.faces, mesh.vertices, mesh.faces, samples=samples).relative(diag)
    error = float(np.linalg.norm(rebuilt - vertices, axis=1).mean() / diag)
    seconds = {"registration": t1 - t0, "features": t2 - t1, "reconstruction": t3 - t2}
    return BoxPart(name, mesh, vertices, features, chamfer, error, seconds)


def build_box_shape(
    parts: Mapping[str, Mesh],
    category: str,
    name: str = "shape",
    registration: RegistrationConfig = RegistrationConfig(),
    structure: StructureConfig = StructureConfig(),
    progress=None,
) -> BoxShape:
    """Box representation of a shape given as {part name: Mesh}.

    Part names must come from the category's part list (UnknownPartError
    otherwise). `progress`, if given, is called with each part name when it is done.
    """
    cat = get_category(category)
    for part in parts:
        cat.part_index(part)
    box = template_box(cat.name)
    ordered = sorted(parts, key=cat.part_index)
    done: dict[str, BoxPart] = {}
    for part in ordered:
        done[part] = register_part(part, parts[part], box, registration)
        if progress is not None:
            progress(part)
    boxes = {p: Mesh(done[p].vertices, np.asarray(box.faces), p) for p in ordered}
    return BoxShape(name, cat.name, box, done, structure_codes(boxes, cat, structure))
