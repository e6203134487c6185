"""Geometry front end (NumPy / SciPy / libigl / trimesh; no JAX).

Public API:
    template_box(category, l=256)           -> TemplateBox (vertices, faces, uv, atlas_shape, patch_origins)
    atlas_to_patches / patches_to_atlas     atlas (3l, 4l, C) <-> patches (6, l, l, C)
    seam_table(), seam_texel_indices(l)     the 12 box edges as pairs of patch-border texel runs
    fit_box(vertices, oriented=False)       -> BoxFrame
    register_box(part_vertices, part_faces, category) -> (N, 3) registered box vertices
    acap_features(box_vertices, category)   -> (N, 9)
    reconstruct_vertices(features, category, center=None) -> (N, 3)
    FeatureNormalizer                       dataset normalisation to [-0.95, 0.95]
    structure_codes(parts, category)        -> (n, 2n + 9)
    build_box_shape(parts, category)        -> BoxShape (every part registered + structure)
    load_mesh(path), validate_mesh(v, f)    -> Mesh (raises InvalidMeshError naming the source)
"""

from tmnet_jax.geometry.acap import FeatureNormalizer, acap_features, reconstruct_vertices
from tmnet_jax.geometry.box import (
    PATCH_NAMES,
    Seam,
    TemplateBox,
    atlas_to_patches,
    patches_to_atlas,
    seam_borders,
    seam_consistency,
    seam_table,
    seam_texel_indices,
    template_box,
)
from tmnet_jax.geometry.categories import CATEGORIES, Category, get_category
from tmnet_jax.geometry.fitting import BoxFrame, fit_box
from tmnet_jax.geometry.mesh_io import Mesh, load_mesh, save_mesh, validate_mesh
from tmnet_jax.geometry.metrics import Chamfer, chamfer_distance
from tmnet_jax.geometry.registration import RegistrationConfig, register_box, register_to_mesh
from tmnet_jax.geometry.shape import BoxPart, BoxShape, build_box_shape
from tmnet_jax.geometry.structure import StructureConfig, StructureLayout, structure_codes

__all__ = [
    "CATEGORIES",
    "PATCH_NAMES",
    "BoxFrame",
    "BoxPart",
    "BoxShape",
    "Category",
    "Chamfer",
    "FeatureNormalizer",
    "Mesh",
    "RegistrationConfig",
    "Seam",
    "StructureConfig",
    "StructureLayout",
    "TemplateBox",
    "acap_features",
    "atlas_to_patches",
    "build_box_shape",
    "chamfer_distance",
    "fit_box",
    "get_category",
    "load_mesh",
    "patches_to_atlas",
    "reconstruct_vertices",
    "register_box",
    "register_to_mesh",
    "save_mesh",
    "seam_borders",
    "seam_consistency",
    "seam_table",
    "seam_texel_indices",
    "structure_codes",
    "template_box",
    "validate_mesh",
]
