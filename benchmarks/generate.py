"""A whole textured chair, timed phase by phase, at the paper's sizes and at the tiny size; writes JSON.

    python benchmarks/generate.py [--sizes paper tiny] [--repeats 1] [--dtype float32] [--json FILE]

The real TM-NET networks of a size (`paper`: the chair config, `paper_config("chair")`, l = 256: the
TextureVAE, top maps 96 x 16 and bottom maps 192 x 32, priors of channel 256 with 4 x 4 residual blocks;
`tiny`: the tiny config, l = 64), with random weights, no narrowing: a TextureModel built in memory as
`TextureModel.load` builds it from a run, and one shape drawn by `TextureModel.sample_shape`, as `tmnet
generate` draws it: an 8-part chair whose mirrored legs and armrests take their partner's texture (the
default sharing), so the seed part (the back) is drawn at batch 1 and the 4 others (seat, one leg of each
pair, one armrest) as one batch per level. Then the parts are made textured meshes and written as
`tmnet generate` writes a result (GLB, OBJ + PNG atlases, 12 renders at 256 x 256).

--shapes N draws N chairs together, as `tmnet generate --batch-shapes N` does (the seeds at batch N, the others at
4 N); the phases and total_s are then for all N, per_shape_s = total_s / N.

One record per size: size, shapes, per_shape_s, total_s (drawn as `tmnet generate` draws: one compiled
program per phase, every level and the decode), write_s, compile_s (the first draw's extra time over the
timed one), first_total_s, tokens (index-map positions sampled), floor_s (the sampled tokens at the
machine's floor, per prior and batch, as benchmarks/sampling.py defines it; decode and writing not
included), fraction_of_floor (floor_s / (total_s - write_s)), device, dtype; and, from draws of their own
with each level a program of its own (not with --no-split), the split seed_top_s, seed_bottom_s,
others_top_s, others_bottom_s, decode_s, features_s (the seed texture's features for the others'
condition) and their split_total_s. The first draw of each kind compiles; the timed ones are the median
of --repeats more (other keys). Not a test: it reports.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
from flax import nnx

sys.path.insert(0, str(Path(__file__).resolve().parent))

from sampling import forward_flops, machine_floor, weight_bytes  # noqa: E402

from tmnet_jax.fileio import atomic_write_json, dumps_json  # noqa: E402
from tmnet_jax.geometry.box import template_box  # noqa: E402
from tmnet_jax.geometry.categories import get_category  # noqa: E402
from tmnet_jax.inference.shapes import TexturedShape  # noqa: E402
from tmnet_jax.models.texture_vaes import TextureVAEs  # noqa: E402
from tmnet_jax.pipeline.results import write_textured  # noqa: E402
from tmnet_jax.runs.config import load_config  # noqa: E402
from tmnet_jax.runs.priors import SEED, PriorPlan  # noqa: E402
from tmnet_jax.runs.restore import build_prior, build_texture_vae, resolve_prior  # noqa: E402
from tmnet_jax.sampling.textures import TextureModel, textured_parts  # noqa: E402

CONFIGS = {"paper": "chair", "tiny": "tiny"}
# chair parts: back, seat, leg_ver_1..4, hand_1, hand_2; the second of each mirror pair takes the first's texture
MIRROR_SHARED = {3: 2, 5: 4, 7: 6}
PHASES = ("seed_top_s", "seed_bottom_s", "others_top_s", "others_bottom_s", "decode_s", "features_s", "write_s")


def texture_model(size: str, dtype: str) -> TextureModel:
    """The size's TextureVAE and priors with random weights, fitted to its map sizes as a run's are."""
    config = load_config(CONFIGS[size])
    config = dataclasses.replace(
        config,
        prior_top=dataclasses.replace(config.prior_top, dtype=dtype),
        prior_bottom=dataclasses.replace(config.prior_bottom, dtype=dtype),
    )
    rngs = nnx.Rngs(0)
    vae = build_texture_vae(config, rngs)
    parts = get_category(config.category).parts
    texture_vaes = TextureVAEs.shared(vae, parts)
    shapes = vae.config.map_shapes(config.l)
    index = {f"{level}_shape": list(shape) for level, shape in shapes.items()}
    index |= {"n_codes": vae.config.n_codes, "levels": list(vae.config.levels)}
    geometry_dim = config.part_vae.latent + len(parts)  # "part_latent": [latent, one-hot part]
    feature_dim = texture_vaes.features(np.zeros((1, 6, config.l, config.l, vae.config.channels)), [0]).shape[-1]
    plan = PriorPlan.of(config)
    priors = {}
    for level, key in plan.order():
        cond_dim = 0 if level != "top" else geometry_dim + (feature_dim if key != SEED and plan.seed_texture else 0)
        resolved = resolve_prior(config, index, level, cond_dim)
        priors[level, key] = build_prior(resolved, level, rngs)
    return TextureModel(texture_vaes, priors, config, "texture_vae")


def chair_geometry(model: TextureModel, key) -> dict[int, np.ndarray]:
    """Random part_latent geometry vectors of all 8 chair parts."""
    config = model.config
    n = len(get_category(config.category).parts)
    latents = np.asarray(jax.random.normal(key, (n, config.part_vae.latent)), np.float32)
    return {p: np.concatenate([latents[p], np.eye(n, dtype=np.float32)[p]]) for p in range(n)}


def some_shapes(model: TextureModel, seed: int, shapes: int, out: Path, split: bool) -> dict[str, float]:
    """Draw `shapes` chairs together (`TextureModel.sample_shapes`, as `tmnet generate --batch-shapes`) and write
    them; total_s and write_s for all of them, and with `split` the phases' wall seconds (each level then runs
    as a program of its own, the rest as one program per phase as `tmnet generate` runs it)."""
    timings: dict[str, float] = {}
    start = time.perf_counter()
    keys = [jax.random.fold_in(jax.random.key(seed), k) for k in range(shapes)]
    geometries = [chair_geometry(model, key) for key in keys]
    drawn = model.sample_shapes(geometries, keys, shared=[MIRROR_SHARED] * shapes, timings=timings if split else None)
    write_start = time.perf_counter()
    config = model.config
    box = template_box(config.category, config.l)
    for k, textures in enumerate(drawn):
        offsets = np.arange(len(textures))[:, None, None] * np.array([1.5, 0.0, 0.0])
        vertices = np.broadcast_to(box.vertices, (len(textures),) + box.vertices.shape) + offsets
        parts = textured_parts(vertices, textures, config.category, config.l)
        name = f"shape_{seed}_{k}"
        write_textured(out / name, TexturedShape(name, parts, {"seed": seed}, textures, None))
    timings["write_s"] = time.perf_counter() - write_start
    timings["total_s"] = time.perf_counter() - start
    return timings


def sampled_tokens(model: TextureModel, shapes: int) -> list[tuple[object, int]]:
    """(prior, batch) of every prior call for `shapes` chairs: the seeds' levels at batch `shapes`, the others'
    at 4 x `shapes`."""
    others = 8 - 1 - len(MIRROR_SHARED)
    plan = model.plan
    return [
        (model.priors[level, key], shapes * (1 if key == SEED else others))
        for level, key in plan.order()
        if key == SEED or key == plan.key_of(1)
    ]


def floor_seconds(model: TextureModel, floor: dict, shapes: int) -> tuple[float, int]:
    """(seconds at the floor, tokens) of the shapes' sampling (benchmarks/sampling.py's floor per call)."""
    seconds, tokens = 0.0, 0
    for prior, batch in sampled_tokens(model, shapes):
        prior = getattr(prior, "prior", prior)  # an ImagePrior's PixelSNAIL
        c = prior.config
        n = c.height * c.width
        step_bytes, row_bytes = weight_bytes(prior)
        per_token = max(
            forward_flops(prior) / n / floor["peak_flops"],
            (step_bytes + row_bytes / c.width) / batch / floor["bandwidth"],
        )
        seconds += per_token * n * batch
        tokens += n * batch
    return seconds, tokens


def timed_draws(model: TextureModel, repeats: int, shapes: int, out: Path, split: bool) -> tuple[dict, dict]:
    """(the first draw's timings, the median timings of `repeats` more with other keys; 0: the first's)."""
    first = some_shapes(model, 0, shapes, out, split)
    runs = [some_shapes(model, 1 + r, shapes, out, split) for r in range(repeats)] or [first]
    return first, {name: statistics.median(r.get(name, 0.0) for r in runs) for name in PHASES + ("total_s",)}


def measure(size: str, repeats: int, dtype: str, floor: dict, out: Path, shapes: int, split: bool) -> dict:
    model = texture_model(size, dtype)
    first, fused = timed_draws(model, repeats, shapes, out, split=False)
    record = {"total_s": fused["total_s"], "write_s": fused["write_s"]}
    floor_s, tokens = floor_seconds(model, floor, shapes)
    if split:
        parts = timed_draws(model, repeats, shapes, out, split=True)[1]
        record |= {name: parts[name] for name in PHASES if name != "write_s"} | {"split_total_s": parts["total_s"]}
    record |= {
        "size": size,
        "shapes": shapes,
        "per_shape_s": record["total_s"] / shapes,
        "compile_s": max(first["total_s"] - record["total_s"], 0.0) if repeats else None,
        "first_total_s": first["total_s"],
        "tokens": tokens,
        "floor_s": floor_s,
        "fraction_of_floor": floor_s / (record["total_s"] - record["write_s"]),
        "device": f"{jax.default_backend()}: {jax.devices()[0].device_kind} ({os.cpu_count()} CPUs)",
        "dtype": dtype,
    }
    print(
        f"{size}: {record['per_shape_s']:.1f} s per shape ({record['fraction_of_floor']:.2f} of floor)", file=sys.stderr
    )
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", nargs="+", choices=list(CONFIGS), default=["paper", "tiny"])
    parser.add_argument(
        "--repeats", type=int, default=1, help="timed draws after the first (compiling) one; 0: time the first"
    )
    parser.add_argument("--shapes", type=int, default=1, help="chairs drawn together (tmnet generate --batch-shapes)")
    parser.add_argument("--dtype", default="float32", help="the priors' compute dtype (bfloat16 for accelerators)")
    parser.add_argument(
        "--no-split", dest="split", action="store_false", help="time the whole draws only, not phase by phase"
    )
    parser.add_argument("--json", type=Path, help="write the JSON here (it is printed either way)")
    args = parser.parse_args()
    floor = machine_floor(args.dtype)
    with tempfile.TemporaryDirectory() as tmp:
        records = [
            measure(size, args.repeats, args.dtype, floor, Path(tmp), args.shapes, args.split) for size in args.sizes
        ]
    result = {"benchmark": "generate", "machine": platform.node(), "jax": jax.__version__, "floor": floor}
    result["records"] = records
    if args.json:
        atomic_write_json(args.json, result)
    print(dumps_json(result))


if __name__ == "__main__":
    main()
