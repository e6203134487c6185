"""The procedural textured data sets (the embedded default): chairs and tables here, cars in `cars.py`,
planes in `planes.py`.

`synthesize(category, num, seed, out)` writes one raw shape folder per shape:
OUT/<category>_<k:05d>/<part>.obj + .mtl + texture PNG, and shape.json (seed,
style, materials, proportions). Deterministic per (seed, k).

Chairs: seat, four legs (round or square, straight or tapered), a back that is
solid, slatted or has cut-out holes, straight or curved, upright or tilted,
and optional arms on posts. Tables: a rectangular or round surface on four to
eight legs. Proportions vary continuously. Textures come from
`tmnet_jax.data.procedural.materials`: one style and palette per shape, a material per
part role, so geometry and texture correlate (an upholstered chair has fabric
on seat and back) and the parts of a shape are compatible.

Coordinates: y up, +z front, floor at y = 0, metres. Chair legs: leg_ver_1
front-left, leg_ver_2 front-right, leg_ver_3 back-left, leg_ver_4 back-right
(left = -x); arms hand_1 left, hand_2 right. Table legs: left_leg* at x < 0,
right_leg* at x > 0, numbered front to back.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from tmnet_jax.data.procedural import uv_primitives as U
from tmnet_jax.data.procedural.materials import shape_textures
from tmnet_jax.data.procedural.shape import ProceduralShape
from tmnet_jax.fileio import FolderLock, atomic_folder, atomic_write_json, file_digest
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.export import export_obj
from tmnet_jax.geometry.textured import Material, TexturedMesh
from tmnet_jax.resume import check_same_settings

CHAIR_ROLES = {"back": "back", "seat": "seat", "hand_1": "arm", "hand_2": "arm"} | {
    f"leg_ver_{i}": "leg" for i in range(1, 5)
}


@dataclass(frozen=True)
class ChairParams:
    """Proportions of one chair (metres, degrees)."""

    seat_width: float
    seat_depth: float
    seat_thickness: float
    seat_height: float
    leg_kind: str  # "round" or "square"
    leg_thickness: float
    leg_taper: float  # how much thinner a leg is at the floor than at the top (fraction)
    leg_inset: float
    back_kind: str  # "solid", "slatted" or "holes"
    back_height: float
    back_thickness: float
    back_sag: float  # curvature (0 = straight)
    back_tilt: float  # degrees backwards
    slats: int
    holes: int
    arms: bool


@dataclass(frozen=True)
class TableParams:
    """Proportions of one table (metres)."""

    round_top: bool
    width: float
    depth: float
    top_thickness: float
    height: float
    legs_per_side: int
    leg_kind: str
    leg_thickness: float
    leg_taper: float
    leg_inset: float


def _chair_params(rng: np.random.Generator, style: str) -> ChairParams:
    back_kind = rng.choice(["solid", "slatted", "holes"], p=[0.4, 0.35, 0.25])
    return ChairParams(
        seat_width=float(rng.uniform(0.40, 0.56)),
        seat_depth=float(rng.uniform(0.38, 0.52)),
        seat_thickness=float(rng.uniform(0.03, 0.08) if style != "upholstered" else rng.uniform(0.07, 0.12)),
        seat_height=float(rng.uniform(0.40, 0.50)),
        leg_kind=str(rng.choice(["round", "square"])),
        leg_thickness=float(rng.uniform(0.025, 0.05)),
        leg_taper=float(rng.choice([0.0, rng.uniform(0.15, 0.45)])),
        leg_inset=float(rng.uniform(0.01, 0.04)),
        back_kind=str(back_kind),
        back_height=float(rng.uniform(0.30, 0.55)),
        back_thickness=float(rng.uniform(0.025, 0.05)),
        back_sag=float(rng.choice([0.0, rng.uniform(0.02, 0.07)])),
        back_tilt=float(rng.uniform(0.0, 14.0)),
        slats=int(rng.integers(3, 7)),
        holes=int(rng.integers(1, 4)),
        arms=bool(rng.random() < (0.6 if style == "upholstered" else 0.25)),
    )


def _leg(kind: str, thickness: float, taper: float, height: float, x: float, z: float) -> U.MeshUV:
    """A leg standing on the floor at (x, z): `thickness` at the top, (1 - taper) x thickness at the floor."""
    if kind == "round":
        r = 0.5 * thickness
        return U.tapered_cylinder(r * (1.0 - taper), r, height, center=(x, 0.5 * height, z))
    leg = U.box((thickness, height, thickness), center=(x, 0.5 * height, z))
    return U.taper_xz(leg, 1.0 - taper, height, 0.0, center_xz=(x, z)) if taper else leg


def _back_panel(p: ChairParams) -> U.MeshUV:
    """The back in its own frame: centred at the origin in x, y in [0, height], thickness along z."""
    w, h, t = p.seat_width, p.back_height, p.back_thickness
    if p.back_kind == "solid":
        panel = U.box((w, h, t), center=(0, 0.5 * h, 0))
    elif p.back_kind == "slatted":
        rail = 0.18 * h
        pieces = [U.box((w, rail, t), center=(0, h - 0.5 * rail, 0)), U.box((w, rail, t), center=(0, 0.5 * rail, 0))]
        slat_w = 0.45 * w / p.slats
        for x in np.linspace(-0.5 * w + 0.5 * slat_w, 0.5 * w - 0.5 * slat_w, p.slats):
            pieces.append(U.box((slat_w, h - 2 * rail + 0.01, 0.8 * t), center=(x, 0.5 * h, 0)))
        panel = U.merge(*pieces)
    else:  # a frame with p.holes rectangular holes side by side
        border = 0.16 * min(w, h)
        pieces = [
            U.box((w, border, t), center=(0, h - 0.5 * border, 0)),
            U.box((w, border, t), center=(0, 0.5 * border, 0)),
        ]
        inner = h - 2 * border
        hole_w = (w - (p.holes + 1) * border) / p.holes
        for k in range(p.holes + 1):
            x = -0.5 * w + 0.5 * border + k * (hole_w + border)
            pieces.append(U.box((border, inner + 0.01, t), center=(x, 0.5 * h, 0)))
        panel = U.merge(*pieces)
    if p.back_sag:
        panel = U.bend_z(panel, p.back_sag, 0.5 * w)
    return panel


def chair_parts(rng: np.random.Generator, style: str) -> tuple[dict[str, U.MeshUV], ChairParams]:
    """The parts of one chair {part name: (vertices, faces, uv)} and its proportions."""
    p = _chair_params(rng, style)
    w, d, top = p.seat_width, p.seat_depth, p.seat_height
    parts = {"seat": U.box((w, p.seat_thickness, d), center=(0, top - 0.5 * p.seat_thickness, 0))}
    leg_height = top - p.seat_thickness
    hx = 0.5 * w - p.leg_inset - 0.5 * p.leg_thickness
    hz = 0.5 * d - p.leg_inset - 0.5 * p.leg_thickness
    spots = {"leg_ver_1": (-hx, hz), "leg_ver_2": (hx, hz), "leg_ver_3": (-hx, -hz), "leg_ver_4": (hx, -hz)}
    for name, (x, z) in spots.items():
        parts[name] = _leg(p.leg_kind, p.leg_thickness, p.leg_taper, leg_height, x, z)
    v, f, uv = _back_panel(p)
    back_z = -0.5 * d + 0.5 * p.back_thickness
    parts["back"] = U.tilt_x((v + [0.0, top, back_z], f, uv), p.back_tilt, pivot=(0.0, top, back_z))
    if p.arms:
        arm_h = rng.uniform(0.18, 0.26)
        arm_len = 0.85 * d
        for name, sign in (("hand_1", -1.0), ("hand_2", 1.0)):
            x = sign * (0.5 * w - 0.03)
            rest = U.box((0.05, 0.04, arm_len), center=(x, top + arm_h, 0.5 * d - 0.5 * arm_len))
            post = U.box((0.035, arm_h, 0.035), center=(x, top + 0.5 * arm_h, 0.5 * d - 0.06))
            parts[name] = U.merge(rest, post)
    return parts, p


def _table_params(rng: np.random.Generator) -> TableParams:
    round_top = bool(rng.random() < 0.35)
    width = float(rng.uniform(0.7, 1.6))
    return TableParams(
        round_top=round_top,
        width=width if not round_top else float(rng.uniform(0.6, 1.2)),
        depth=float(rng.uniform(0.55, 0.95)) if not round_top else 0.0,
        top_thickness=float(rng.uniform(0.025, 0.07)),
        height=float(rng.uniform(0.45, 0.80)),
        legs_per_side=int(rng.choice([2, 2, 2, 3, 4])),
        leg_kind=str(rng.choice(["round", "square"])),
        leg_thickness=float(rng.uniform(0.035, 0.08)),
        leg_taper=float(rng.choice([0.0, rng.uniform(0.15, 0.4)])),
        leg_inset=float(rng.uniform(0.03, 0.10)),
    )


def table_parts(rng: np.random.Generator) -> tuple[dict[str, U.MeshUV], TableParams]:
    """The parts of one table {part name: (vertices, faces, uv)} and its proportions."""
    p = _table_params(rng)
    y_top = p.height - 0.5 * p.top_thickness
    if p.round_top:
        r = 0.5 * p.width
        parts = {"surface": U.tapered_cylinder(r, r, p.top_thickness, center=(0, y_top, 0), sections=48, rings=2)}
    else:
        parts = {"surface": U.box((p.width, p.top_thickness, p.depth), center=(0, y_top, 0))}
    leg_height = p.height - p.top_thickness
    n = p.legs_per_side
    if p.round_top:
        ring = 0.5 * p.width - p.leg_inset - 0.5 * p.leg_thickness
        # n legs on each side (x < 0 and x > 0), spread over the half circle, front to back
        angles = np.linspace(0.25, np.pi - 0.25, n) if n > 1 else np.array([0.5 * np.pi])
        left = [(-ring * np.sin(a), ring * np.cos(a)) for a in angles]
    else:
        hx = 0.5 * p.width - p.leg_inset - 0.5 * p.leg_thickness
        hz = 0.5 * p.depth - p.leg_inset - 0.5 * p.leg_thickness
        left = [(-hx, z) for z in np.linspace(hz, -hz, n)]
    for k, (x, z) in enumerate(left, start=1):
        parts[f"left_leg{k}"] = _leg(p.leg_kind, p.leg_thickness, p.leg_taper, leg_height, x, z)
        parts[f"right_leg{k}"] = _leg(p.leg_kind, p.leg_thickness, p.leg_taper, leg_height, -x, z)
    return parts, p


def _roles(category: str, parts: dict) -> dict[str, str]:
    if category == "chair":
        return {name: CHAIR_ROLES[name] for name in parts}
    return {name: ("surface" if name == "surface" else "table_leg") for name in parts}


@dataclass(frozen=True)
class SynthShape:
    """One synthetic shape: its textured parts and what made it."""

    name: str
    category: str
    parts: dict[str, TexturedMesh]
    style: str
    materials: dict[str, str]
    params: dict


def furniture_shape(category: str, seed: int, index: int, texture_size: int = 256) -> ProceduralShape:
    """A procedural chair or table: number `index` of the data set with base `seed` (deterministic)."""
    cat = get_category(category)
    # Textures first, for every part the shape could have: they fix the style, which shapes the geometry.
    all_parts = {name: None for name in cat.parts}
    textures = shape_textures(_roles(cat.name, all_parts), cat.name, (seed, index), size=texture_size)
    rng = np.random.default_rng([seed, index, 0])
    geometry, params = chair_parts(rng, textures.style) if cat.name == "chair" else table_parts(rng)
    return ProceduralShape(
        geometry=geometry,
        images={name: textures.images[name] for name in geometry},
        materials={name: textures.materials[name] for name in geometry},
        style=textures.style,
        params=asdict(params),
    )


def _builder(category: str) -> Callable[[int, int, int], ProceduralShape]:
    """The procedural builder of a category: (seed, index, texture_size) -> ProceduralShape."""
    if category == "car":
        from tmnet_jax.data.procedural.cars import car_shape

        return car_shape
    if category == "plane":
        from tmnet_jax.data.procedural.planes import plane_shape

        return plane_shape
    return lambda seed, index, size: furniture_shape(category, seed, index, size)


def make_shape(category: str, seed: int, index: int, texture_size: int = 256) -> SynthShape:
    """Build shape number `index` of the data set with base `seed` (deterministic)."""
    cat = get_category(category)
    made = _builder(cat.name)(seed, index, texture_size)
    parts = {}
    for name in sorted(made.geometry, key=cat.part_index):
        v, f, uv = made.geometry[name]
        material = Material(made.materials[name], np.ones(4), made.images[name])
        parts[name] = TexturedMesh(v, f, (material,), np.zeros(len(f), np.int64), uv=uv, source=name)
    materials = {name: made.materials[name] for name in parts}
    return SynthShape(f"{cat.name}_{index:05d}", cat.name, parts, made.style, materials, made.params)


def write_shape(shape: SynthShape, out: Path, seed: int, index: int) -> Path:
    """Write a shape folder atomically (built in a temporary folder, then renamed into place); its shape.json
    records what made it and the sha256 of every other file."""
    final = out / shape.name
    with atomic_folder(final) as tmp:
        for name, part in shape.parts.items():
            export_obj({name: part}, tmp, stem=name)
        files = {p.name: file_digest(p) for p in sorted(tmp.iterdir())}
        atomic_write_json(
            tmp / "shape.json",
            {
                "name": shape.name,
                "category": shape.category,
                "seed": seed,
                "index": index,
                "style": shape.style,
                "materials": shape.materials,
                "params": shape.params,
                "parts": list(shape.parts),
                "files": files,
            },
        )
    return final


def _intact(folder: Path, category: str, seed: int, redo: bool) -> bool:
    """Whether a shape folder of an earlier run can be kept: ResumeMismatchError when it was made with another
    category or seed (unless `redo`); False when it is unfinished or a file fails its checksum."""
    try:
        record = json.loads((folder / "shape.json").read_text())
        made = {"category": record["category"], "seed": record["seed"]}
    except (OSError, ValueError, KeyError, TypeError):
        return False
    if made != {"category": category, "seed": seed}:
        if redo:
            return False
        check_same_settings(
            str(folder / "shape.json"),
            made,
            {"category": category, "seed": seed},
            "use the same --category and --seed to resume, --redo to rewrite the shapes, or another --out",
        )
    files = record.get("files")
    if not isinstance(files, dict):  # no checksums: not a shape this version finished
        return False
    return all((folder / name).is_file() and file_digest(folder / name) == digest for name, digest in files.items())


def synthesize(
    category: str,
    num: int,
    seed: int,
    out: str | Path,
    progress=None,
    redo: bool = False,
    indices: Sequence[int] | None = None,
) -> list[Path]:
    """Write `num` procedural shapes of a category under `out` (or, with indices, only the shapes of those
    indices: the same shapes as in a full run of the seed). Resumable: an intact shape of the same category
    and seed is kept, a damaged one rewritten; one made with another seed or category is ResumeMismatchError
    (`redo` rewrites it). progress(name) after each shape."""
    out = Path(out)
    written = []
    with FolderLock(out, "raw data folder"):
        for index in range(num) if indices is None else indices:
            name = f"{get_category(category).name}_{index:05d}"
            kept = (out / name).is_dir() and _intact(out / name, category, seed, redo)
            written.append(out / name if kept else write_shape(make_shape(category, seed, index), out, seed, index))
            if progress is not None:
                progress(name)
    return written
