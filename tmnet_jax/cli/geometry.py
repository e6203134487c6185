"""`tmnet represent`, `register`, `render`, `categories`: the geometry front end on single shapes."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tmnet_jax.cli.common import (
    JSON_FILE,
    MESH_FILE,
    QUIET,
    REGISTRATION,
    SIZE,
    SPLIT,
    VIEWS,
    registration_config,
    split_config,
)


def _represent(args: argparse.Namespace) -> int:
    from tmnet_jax.geometry.categories import get_category
    from tmnet_jax.pipeline.represent import represent_folders

    get_category(args.category)
    report = represent_folders(
        [Path(f) for f in args.shapes],
        args.category,
        Path(args.out),
        registration_config(args),
        progress=not args.quiet,
    )
    for item in report.done:
        print(f"{item['name']}: {item['num_parts']} parts, mean Chamfer {item['mean_chamfer']:.4%}")
    for item in report.failed:
        print(f"tmnet: skipped {item['path']}: {item['reason']}", file=sys.stderr)
    print(
        f"{len(report.done)} shapes written to {args.out}/, {len(report.failed)} skipped; report in "
        f"{Path(args.out) / 'report.json'}"
    )
    return 0 if report.done or not report.failed else 2  # nothing could be read: bad input


def _register(args: argparse.Namespace) -> int:
    import numpy as np

    from tmnet_jax.fileio import atomic_write_json, dumps_json
    from tmnet_jax.geometry.box import template_box
    from tmnet_jax.geometry.mesh_io import load_mesh, save_mesh
    from tmnet_jax.geometry.shape import register_part

    box = template_box(args.category)
    mesh = load_mesh(args.mesh)
    part = register_part(Path(args.mesh).stem, mesh, box, registration_config(args))
    out = Path(args.out)
    save_mesh(out, part.vertices, np.asarray(box.faces))
    stats = {
        "mesh": str(args.mesh),
        "box": str(out),
        "chamfer": part.chamfer.symmetric,
        "chamfer_box_to_part": part.chamfer.a_to_b,
        "chamfer_part_to_box": part.chamfer.b_to_a,
        "roundtrip_error": part.roundtrip_error,
        "seconds": part.seconds,
    }
    if args.json:
        atomic_write_json(args.json, stats)
    print(dumps_json(stats))
    return 0


def _render(args: argparse.Namespace) -> int:
    from tmnet_jax.data.shapes import load_textured_shape
    from tmnet_jax.geometry.png import save_png
    from tmnet_jax.geometry.render import contact_sheet, render_views

    parts = load_textured_shape(Path(args.path), split_config(args))
    meshes = list(parts.values())
    if args.color_parts:
        from tmnet_jax.pipeline.labels import label_meshes

        meshes = label_meshes(parts)
    images = render_views(meshes, views=args.views, size=args.size)
    out = Path(args.out)
    for k, image in enumerate(images):
        save_png(out / f"view_{k:02d}.png", image)
    save_png(out / "contact_sheet.png", contact_sheet(images, columns=min(6, len(images))))
    print(f"{len(images)} views of {args.path} ({len(parts)} parts) written to {out}/ (contact_sheet.png)")
    return 0


def _categories(args: argparse.Namespace) -> int:
    from tmnet_jax.geometry.box import template_box
    from tmnet_jax.geometry.categories import CATEGORIES

    for cat in CATEGORIES.values():
        box = template_box(cat.name)
        print(
            f"{cat.name}: grid {'x'.join(map(str, cat.grid))}, {len(box.vertices)} vertices, {len(box.faces)} "
            "triangles, "
            f"{cat.channels} channels, structure code {cat.structure_size}; parts (seed first): {', '.join(cat.parts)}"
        )
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "represent",
        parents=[QUIET, REGISTRATION],
        help="box representation of raw shape folders",
        description=(
            "Register every part of each raw shape folder (one mesh file per part, named by the category's part list), "
            "compute ACAP features and structure codes, and write them under OUT/<shape>/. A shape that fails is "
            "skipped and listed in OUT/report.json."
        ),
    )
    p.add_argument("shapes", nargs="+", help="raw shape folders")
    p.add_argument("--category", required=True, help="chair, table, car or plane")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_represent)

    p = sub.add_parser(
        "register",
        parents=[REGISTRATION],
        help="register the template box to one part mesh",
        description=(
            "Fit and non-rigidly register the category's template box to MESH; write the registered box mesh and print "
            "its fit (Chamfer relative to the part's diagonal), feature round-trip error and timings."
        ),
    )
    p.add_argument("mesh", help="part mesh file (OBJ, PLY, GLB, OFF, STL ...)")
    p.add_argument("--category", default="chair", help="chair, table, car or plane (default chair)")
    p.add_argument(
        "--out", required=True, type=MESH_FILE, help="registered box mesh to write (.obj, .ply, .glb, .stl or .off)"
    )
    p.add_argument("--json", type=JSON_FILE, help="also write the numbers to this JSON file")
    p.set_defaults(func=_register)

    p = sub.add_parser(
        "render",
        parents=[SPLIT],
        help="render a mesh or shape from the evaluation viewpoints",
        description=(
            "Ray-trace a mesh file or shape folder (one mesh per part, or one mesh whose components are the parts) "
            "from VIEWS viewpoints around it, normalised to the unit cube, with alpha transparency; writes "
            "view_NN.png and contact_sheet.png."
        ),
    )
    p.add_argument("path", help="mesh file or shape folder")
    p.add_argument(
        "--views", type=VIEWS, default=12, help="number of viewpoints (12: evaluation protocol; 6: generation figure)"
    )
    p.add_argument("--size", type=SIZE, default=256, help="image width and height in pixels (default 256)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--color-parts", action="store_true", help="flat colors by part name instead of textures (label check)"
    )
    p.set_defaults(func=_render)

    p = sub.add_parser("categories", help="list categories, their part lists and box grids")
    p.set_defaults(func=_categories)
