"""The README's picture: textured chairs generated from scratch by the shipped run, in one strip.

    .venv/bin/python scripts/render_readme_strip.py [--run demo-chair] [--num 6] [--seed 0] \
        [--out docs/images/demo_chair_strip.png]

Each chair is `tmnet generate`'s shape k (k = 0 .. num - 1, the same as `tmnet generate --workdir demo-chair
--num NUM --seed SEED`), rendered from the front left under its own unit cube, on white.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tmnet_jax.geometry.cameras import orbit_camera
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.render import Scene, contact_sheet, unit_cube_normalization
from tmnet_jax.inference import load_run

ROOT = Path(__file__).resolve().parents[1]
CAMERA = (35.0, 18.0, 2.0)  # azimuth, elevation (degrees), distance: front left, back and seat in view


def strip(run: str, num: int, seed: int, size: int) -> np.ndarray:
    """(size, num * size + padding, 3) uint8: generated shapes 0 .. num - 1 of `seed`, side by side."""
    model = load_run(run)
    images = []
    for shape in model.generate_batch(list(range(num)), seed):
        meshes = list(shape.parts.values())
        norm = unit_cube_normalization(np.concatenate([m.vertices for m in meshes]))
        images.append(Scene(meshes, norm).render(orbit_camera(*CAMERA), size))
    return contact_sheet(images, columns=num)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", default="demo-chair")
    p.add_argument("--num", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "images" / "demo_chair_strip.png")
    args = p.parse_args()
    save_png(args.out, strip(args.run, args.num, args.seed, args.size))
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
