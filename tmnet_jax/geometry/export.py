"""Export of textured shapes: GLB (one material per part, alphaMode MASK) and
OBJ + MTL + RGBA PNG (`map_Kd` and `map_d`). Both load back in trimesh with
their textures; the GLB follows glTF 2.0 for standard viewers."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Mapping

import numpy as np

from tmnet_jax.fileio import atomic_write_bytes, atomic_write_text
from tmnet_jax.geometry.box import TemplateBox
from tmnet_jax.geometry.png import encode_png
from tmnet_jax.geometry.textured import Material, TexturedMesh


def box_part_mesh(box_vertices: np.ndarray, atlas: np.ndarray, box: TemplateBox, name: str) -> TexturedMesh:
    """A registered box (N, 3) with its atlas (3l, 4l, C) uint8 (RGBA, or RGB) as a TexturedMesh (vertices split
    along the atlas cuts)."""
    vertex_index, uv, faces = box.uv_split()
    material = Material(name, np.ones(4), np.ascontiguousarray(atlas, dtype=np.uint8))
    return TexturedMesh(
        np.asarray(box_vertices, dtype=np.float64)[vertex_index],
        faces,
        (material,),
        np.zeros(len(faces), np.int64),
        uv=uv,
        source=name,
    )


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "part"


def _single_material(part: TexturedMesh) -> Material:
    return (
        part.materials[0] if len(part.materials) == 1 else part.materials[int(np.bincount(part.face_material).argmax())]
    )


def export_glb(parts: Mapping[str, TexturedMesh], path: str | os.PathLike) -> None:
    """Write parts as one GLB scene (a node and a PBR material per part, double-sided; a part textured with
    an RGBA image uses alphaMode MASK with cutoff 0.5, one with an RGB image (cars) alphaMode OPAQUE)."""
    import trimesh
    from PIL import Image

    scene = trimesh.Scene()
    for name, part in parts.items():
        material = _single_material(part)
        factor = np.round(np.asarray(material.color) * 255).astype(np.uint8)
        kwargs = dict(
            name=_safe_name(name), baseColorFactor=factor, metallicFactor=0.0, roughnessFactor=1.0, doubleSided=True
        )
        if material.image is not None and part.uv is not None:
            if material.image.shape[-1] == 4:
                texture = dict(baseColorTexture=Image.fromarray(material.image, "RGBA"), alphaMode="MASK")
                texture["alphaCutoff"] = 0.5
            else:
                texture = dict(baseColorTexture=Image.fromarray(material.image, "RGB"), alphaMode="OPAQUE")
            pbr = trimesh.visual.material.PBRMaterial(**texture, **kwargs)
            visual = trimesh.visual.TextureVisuals(uv=part.uv, material=pbr)
        else:
            visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(**kwargs))
        mesh = trimesh.Trimesh(part.vertices, part.faces, visual=visual, process=False)
        scene.add_geometry(mesh, node_name=_safe_name(name), geom_name=_safe_name(name))
    atomic_write_bytes(path, scene.export(file_type="glb"))


def export_obj(parts: Mapping[str, TexturedMesh], folder: str | os.PathLike, stem: str = "shape") -> Path:
    """Write parts as FOLDER/STEM.obj + STEM.mtl + one PNG per textured material (RGBA, or RGB for an RGB
    texture); returns the OBJ path. Each part is an object and group of its name; a part with faces of several
    materials keeps them all (a `usemtl` per material, named PART_K)."""
    folder = Path(folder)
    obj_lines = [f"# tmnet-jax textured shape: {len(parts)} parts", f"mtllib {stem}.mtl"]
    mtl_lines = [f"# tmnet-jax materials of {stem}.obj"]
    v_offset = vt_offset = 1
    for name, part in parts.items():
        safe = _safe_name(name)
        used = np.unique(part.face_material)
        has_uv = part.uv is not None and any(part.materials[k].image is not None for k in used)
        obj_lines += [f"o {safe}", f"g {safe}"]
        obj_lines.extend(f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in part.vertices)
        if has_uv:
            obj_lines.extend(f"vt {u:.6f} {v:.6f}" for u, v in part.uv)
        for k in used:
            material = part.materials[k]
            material_name = safe if len(used) == 1 else f"{safe}_{k}"
            textured = has_uv and material.image is not None
            obj_lines.append(f"usemtl {material_name}")
            f = part.faces[part.face_material == k]
            if textured:
                obj_lines.extend(
                    f"f {a + v_offset}/{a + vt_offset} {b + v_offset}/{b + vt_offset} {c + v_offset}/{c + vt_offset}"
                    for a, b, c in f
                )
            else:
                obj_lines.extend(f"f {a + v_offset} {b + v_offset} {c + v_offset}" for a, b, c in f)
            r, g, b, a = np.asarray(material.color, dtype=np.float64)
            mtl_lines += [f"newmtl {material_name}", f"Kd {r:.6f} {g:.6f} {b:.6f}", f"d {a:.6f}", "illum 1"]
            if textured:
                png = f"{stem}_{material_name}.png"
                atomic_write_bytes(folder / png, encode_png(material.image))
                mtl_lines += [f"map_Kd {png}"] + ([f"map_d {png}"] if material.image.shape[-1] == 4 else [])
            mtl_lines.append("")
        v_offset += len(part.vertices)
        if has_uv:
            vt_offset += len(part.uv)
    atomic_write_text(folder / f"{stem}.mtl", "\n".join(mtl_lines) + "\n")
    obj_path = folder / f"{stem}.obj"
    atomic_write_text(obj_path, "\n".join(obj_lines) + "\n")
    return obj_path
