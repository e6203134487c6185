"""Representation fidelity on real furniture: the chairs, stools, benches and tables
of Debian's sweethome3d-furniture libraries (fetch them with scripts/fetch_sweethome3d.sh).

    python benchmarks/representation_sh3d.py [--furniture DIR] [--out runs/sh3d] [--limit N]

Extracts the selected models (parts = connected components), runs
`evaluate_representation` (12 views at 256 x 256) and prints a JSON summary;
the full report is OUT/report.json, renders and boxes under OUT/boxes/.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from tmnet_jax.data.importers.sh3f import extract_models
from tmnet_jax.eval.fidelity import RepresentationConfig, evaluate_representation

DEFAULT_DIRS = [
    Path("third_party/sweethome3d/usr/share/sweethome3d/furniture"),
    Path("/usr/share/sweethome3d/furniture"),
]
SEATS_AND_TABLES = re.compile(r"\b(chair|armchair|stool|bench|table)\b", re.IGNORECASE)
NOT_FURNITURE = re.compile(
    r"fan|tennis|tablet|football|pool|changing|dressing|wheel|workbench|abdominal|piano|trestle", re.IGNORECASE
)


def is_seat_or_table(entry) -> bool:
    return bool(SEATS_AND_TABLES.search(entry.name)) and not NOT_FURNITURE.search(entry.name)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--furniture", type=Path, help="folder with the *.sh3f libraries")
    parser.add_argument("--out", type=Path, default=Path("runs/sh3d_representation"))
    parser.add_argument("--limit", type=int, default=0, help="at most this many models (0: all)")
    args = parser.parse_args()
    folder = args.furniture or next((d for d in DEFAULT_DIRS if d.exists()), None)
    if folder is None or not list(folder.glob("*.sh3f")):
        raise SystemExit("no *.sh3f libraries found: run scripts/fetch_sweethome3d.sh or pass --furniture DIR")
    models = args.out / "models"
    chosen = []
    for library in sorted(folder.glob("*.sh3f")):
        chosen += extract_models(library, models, is_seat_or_table)
    if args.limit:
        keep = {p for _, p in chosen[: args.limit]}
        chosen = [(e, p) for e, p in chosen if p in keep]
    shapes_dir = args.out / "selected"
    shapes_dir.mkdir(parents=True, exist_ok=True)
    for _, path in chosen:  # the selection as links, so one folder holds exactly the shapes measured
        link = shapes_dir / path.name
        if not link.exists():
            link.symlink_to(path.resolve(), target_is_directory=True)
    report = evaluate_representation(
        shapes_dir, RepresentationConfig(), json_out=args.out / "report.json", out_dir=args.out / "boxes"
    )
    summary = {
        "benchmark": "representation_sh3d",
        "num_shapes": report["num_shapes"],
        "mean_ssim": report["mean_ssim"],
        "min_ssim": min((s["ssim"] for s in report["shapes"]), default=float("nan")),
        "mean_seam": report["mean_seam"],
        "mean_chamfer": report["mean_chamfer"],
        "shapes": [{k: s[k] for k in ("name", "ssim", "seam", "chamfer", "num_parts")} for s in report["shapes"]],
        "failed": report["failed"],
    }
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
