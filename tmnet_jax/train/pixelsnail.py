"""The PixelSNAIL prior stages: pixelsnail_{top,bottom}_{seed,others} under RUN/.

Each trains one conditional PixelSNAIL with cross-entropy on the index maps of
`tmnet encode` (RUN/encoded/): the top prior of the seed part conditioned on
its geometry, the top prior of the other parts conditioned on geometry and the
seed part's texture features, and the bottom priors conditioned on the part's
top map (`tmnet_jax.data.loaders.PriorSource`). The step is data-parallel
(`jax.shard_map`, mean gradient, per-device dropout keys); the grid, codebook
size and condition size of the config are resolved from the encoded maps and
written to RUN/<stage>/config.json. Evaluation: held-out negative log-likelihood
in bits per token, against a unigram (code-frequency) baseline from the training maps.
"""

from __future__ import annotations

import dataclasses
import json
import math
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx
from jax.sharding import PartitionSpec as P

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.loaders import PRIOR_LEVELS, PRIOR_PARTS, PriorSource
from tmnet_jax.errors import TmnetError
from tmnet_jax.models.pixelsnail import PixelSNAIL, PixelSNAILConfig
from tmnet_jax.train.config import RunConfig
from tmnet_jax.train.loop import Stage, load_stage_model, run_stage
from tmnet_jax.train.mesh import DATA_AXIS
from tmnet_jax.train.state import TrainState, model_of
from tmnet_jax.train.steps import device_mean_gradient, optimizer_update

ENCODED = "encoded"


def stage_name(level: str, part: str) -> str:
    """pixelsnail_<level>_<part>, e.g. pixelsnail_top_seed."""
    if level not in PRIOR_LEVELS or part not in PRIOR_PARTS:
        raise TmnetError(f"prior level must be one of {', '.join(PRIOR_LEVELS)} and part one of {', '.join(PRIOR_PARTS)}")
    return f"pixelsnail_{level}_{part}"


def read_index(encoded: str | Path) -> dict[str, Any]:
    """RUN/encoded/index.json (written by `tmnet encode`)."""
    path = Path(encoded) / "index.json"
    if not path.exists():
        raise TmnetError(f"{path}: missing; run `tmnet encode --workdir RUN --data DATASET` first")
    return json.loads(path.read_text())


def resolve_prior(config: RunConfig, index: dict, level: str, cond_dim: int) -> RunConfig:
    """The run config with the level's PixelSNAILConfig fitted to the encoded maps."""
    (th, tw), (bh, bw) = index["top_shape"], index["bottom_shape"]
    if level == "top":
        prior = dataclasses.replace(config.prior_top, height=th, width=tw, n_codes=index["n_codes"],
                                    cond_kind="vector", cond_dim=cond_dim)
        return dataclasses.replace(config, prior_top=prior)
    prior = dataclasses.replace(config.prior_bottom, height=bh, width=bw, n_codes=index["n_codes"],
                                cond_kind="top_map", top_height=th, top_width=tw)
    return dataclasses.replace(config, prior_bottom=prior)


def _token_nll(model: PixelSNAIL, codes, cond, deterministic: bool, rngs=None):
    logits = model(codes, cond, deterministic=deterministic, rngs=rngs)
    return optax.softmax_cross_entropy_with_integer_labels(logits, codes)


def make_prior_step(graphdef: nnx.GraphDef, tx: optax.GradientTransformation, mesh) -> Any:
    """The compiled data-parallel step: (TrainState, {"codes", "cond"}) -> (TrainState, metrics)."""

    def per_device(state: TrainState, codes, cond):
        key, rng = state.next_key()
        dropout_key = jax.random.fold_in(key, jax.lax.axis_index(DATA_AXIS))  # other masks on every device

        def loss_fn(params):
            model = model_of(graphdef, params, state.extra)
            return _token_nll(model, codes, cond, deterministic=False, rngs=nnx.Rngs(dropout=dropout_key)).mean()

        loss, grads = jax.value_and_grad(loss_fn)(state.params)
        grads = device_mean_gradient(grads)
        loss = jax.lax.pmean(loss, DATA_AXIS)
        params, opt_state = optimizer_update(tx, state.params, state.opt_state, grads)
        metrics = {"loss": loss, "bits_per_token": loss / math.log(2.0), "grad_norm": optax.tree.norm(grads)}
        return TrainState(state.step + 1, params, state.extra, opt_state, rng), metrics

    sharded = jax.shard_map(per_device, mesh=mesh, in_specs=(P(), P(DATA_AXIS), P(DATA_AXIS)), out_specs=(P(), P()))
    return jax.jit(lambda state, batch: sharded(state, batch["codes"], batch["cond"]), donate_argnums=0)


def _prior_config(config: RunConfig, level: str) -> PixelSNAILConfig:
    return config.prior_top if level == "top" else config.prior_bottom


def prior_stage(config: RunConfig, level: str, part: str) -> Stage:
    """The shared loop's description of one prior stage (config already resolved)."""
    prior = _prior_config(config, level)
    return Stage(
        name=stage_name(level, part),
        train=config.prior_top_train if level == "top" else config.prior_bottom_train,
        optimizer=config.prior_optimizer,
        init_model=lambda rngs: PixelSNAIL(prior, rngs),
        make_step=make_prior_step,
        examples_per_item=prior.height * prior.width,
        unit="tokens",
    )


def prior_sources(workdir: str | Path, dataset: Dataset, level: str, part: str, encoded: str | Path | None = None,
                  geometry: str = "part_latent"):
    """(index, train source, test source or None) of one prior from RUN/encoded (and, for
    "part_latent" conditions, RUN/part_vae/latents.npz)."""
    from tmnet_jax.train.part_vae import LATENTS
    from tmnet_jax.train.part_vae import STAGE as PART_STAGE

    encoded = Path(encoded) if encoded is not None else Path(workdir) / ENCODED
    index = read_index(encoded)
    latents = Path(workdir) / PART_STAGE / LATENTS
    train = PriorSource(encoded, dataset, index["splits"]["train"], level, part, geometry, latents)
    test_shapes = index["splits"].get("test", [])
    try:
        test = PriorSource(encoded, dataset, test_shapes, level, part, geometry, latents) if test_shapes else None
    except TmnetError:
        test = None  # no such parts among the held-out shapes
    return index, train, test


def train_prior(config: RunConfig, dataset: Dataset, workdir: str | Path, level: str, part: str, *, encoded=None,
                mesh=None, progress: bool = True) -> dict:
    """Train (or resume) one prior on the encoded training maps; see `run_stage` for what it returns."""
    index, train, _ = prior_sources(workdir, dataset, level, part, encoded, config.prior_geometry)
    cond_dim = int(train[0]["cond"].shape[-1]) if level == "top" else 0
    config = resolve_prior(config, index, level, cond_dim)
    return run_stage(prior_stage(config, level, part), config, train, workdir, mesh=mesh, progress=progress)


def load_prior(workdir: str | Path, level: str, part: str, step: int | None = None) -> tuple[PixelSNAIL, RunConfig, int]:
    """(model, resolved run config, checkpoint step) of a trained prior, without optimizer state."""
    return load_stage_model(workdir, stage_name(level, part), lambda c: PixelSNAIL(_prior_config(c, level), nnx.Rngs(0)),
                            step, hint=f"train it first (tmnet train pixelsnail --level {level} --part {part})")


@partial(jax.jit, static_argnums=0)
def _batch_nll(graphdef, state, codes, cond):
    return _token_nll(nnx.merge(graphdef, state), codes, cond, deterministic=True).sum()


def unigram_bits(train, test, n_codes: int) -> float:
    """Bits per test token under the training maps' code frequencies (add-one smoothed)."""
    counts = np.ones(n_codes)
    for i in range(len(train)):
        counts += np.bincount(train[i]["codes"].ravel(), minlength=n_codes)
    logp = np.log2(counts / counts.sum())
    total, tokens = 0.0, 0
    for i in range(len(test)):
        codes = test[i]["codes"].ravel()
        total -= float(logp[codes].sum())
        tokens += codes.size
    return total / max(tokens, 1)


def evaluate_prior(model: PixelSNAIL, train, test, batch_size: int = 8) -> dict[str, Any]:
    """Held-out NLL in bits per token, the unigram baseline and the relative reduction."""
    graphdef, state = nnx.split(model)
    total, tokens = 0.0, 0
    for start in range(0, len(test), batch_size):
        items = [test[i] for i in range(start, min(start + batch_size, len(test)))]
        codes = jnp.asarray(np.stack([x["codes"] for x in items]))
        cond = jnp.asarray(np.stack([x["cond"] for x in items]))
        total += float(_batch_nll(graphdef, state, codes, cond))
        tokens += int(codes.size)
    nll = total / max(tokens, 1) / math.log(2.0)
    baseline = unigram_bits(train, test, model.config.n_codes)
    return {"examples": len(test), "tokens": tokens, "nll_bits_per_token": nll,
            "unigram_bits_per_token": baseline, "reduction_vs_unigram": 1.0 - nll / baseline}
