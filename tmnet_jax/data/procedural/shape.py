"""What a procedural shape builder returns: the geometry, textures and record of one shape.

One builder per category (`synth.py` for chairs and tables, `cars.py`, `planes.py`); each is
deterministic for its seed words. `synth.make_shape` turns a `ProceduralShape` into textured parts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmnet_jax.data.procedural.uv_primitives import MeshUV


@dataclass(frozen=True)
class ProceduralShape:
    """One procedural shape, before it becomes textured meshes.

    geometry: {part name: (vertices (N, 3) float metres, faces (F, 3) int, uv (N, 2) float)}; y up, +z front,
        floor at y = 0, left = -x. Only the parts the shape has.
    images: {part name: (S, S, 4) uint8 RGBA texture, alpha 255}, sampled at the part's uv with wrapping.
    materials: {part name: material kind}, a short word recorded in shape.json ("paint", "tyre", ...).
    style: the shape's style ("sedan", "airliner", "wooden", ...).
    params: JSON-serialisable proportions and choices that made the shape.
    """

    geometry: dict[str, MeshUV]
    images: dict[str, np.ndarray]
    materials: dict[str, str]
    style: str
    params: dict
