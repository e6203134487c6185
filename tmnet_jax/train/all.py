"""`tmnet train all`: every stage of a run in the paper's order, each resumable and skipped when done.

    part_vae/<group>  ->  sp_vae  ->  texture_vae  ->  encoded/  ->  pixelsnail_top_seed, pixelsnail_bottom_seed
                                                                 ->  pixelsnail_top_others, pixelsnail_bottom_others

The other parts' top prior is conditioned on the seed part's texture features
(RUN/encoded), and every top prior on the PartVAE latents (RUN/part_vae) unless
the config says `prior_geometry = "descriptor"`. A killed run continues where
it stopped when the same command is run again: finished stages are skipped by
the shared loop, encoding skips shapes already encoded with the same TextureVAE
checkpoint.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.train.config import RunConfig
from tmnet_jax.train.encode import encode_dataset
from tmnet_jax.train.part_vae import train_part_vaes
from tmnet_jax.train.pixelsnail import stage_name, train_prior
from tmnet_jax.train.sp_vae import train_sp_vae
from tmnet_jax.train.texture_vae import train_texture_vae

PRIOR_ORDER = (("top", "seed"), ("bottom", "seed"), ("top", "others"), ("bottom", "others"))


def train_all(config: RunConfig, dataset: Dataset, workdir: str | Path, *, mesh=None, progress: bool = True,
              vgg16: str | Path | None = None, report: Callable[[str, dict], None] | None = None) -> dict[str, Any]:
    """Run every stage (see the module docstring). report(stage, summary) is called after each.

    Returns {stage: summary} with each stage's `seconds` (0 for skipped ones) and the total.
    """
    results: dict[str, Any] = {}

    def done(stage: str, summary: dict, t0: float) -> None:
        summary = dict(summary, wall_seconds=time.perf_counter() - t0)
        results[stage] = summary
        if report is not None:
            report(stage, summary)

    start = time.perf_counter()
    t0 = time.perf_counter()
    done("part_vae", train_part_vaes(config, dataset, workdir, mesh=mesh, progress=progress), t0)
    t0 = time.perf_counter()
    done("sp_vae", train_sp_vae(config, dataset, workdir, mesh=mesh, progress=progress), t0)
    t0 = time.perf_counter()
    done("texture_vae", train_texture_vae(config, dataset, workdir, mesh=mesh, progress=progress), t0)
    t0 = time.perf_counter()
    done("encode", encode_dataset(workdir, dataset, vgg16=vgg16, progress=progress), t0)
    for level, part in PRIOR_ORDER:
        t0 = time.perf_counter()
        done(stage_name(level, part), train_prior(config, dataset, workdir, level, part, mesh=mesh, progress=progress), t0)
    results["seconds"] = time.perf_counter() - start
    return results
