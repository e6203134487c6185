"""The TextureVAE stage: its data-parallel step, training, held-out evaluation and
restoring a trained model for inference (RUN/texture_vae/).

The step is per-device code under `jax.shard_map` over the `data` axis: each
device runs forward and backward on its share of the batch, gradients and losses
are averaged (summed by shard_map's autodiff for the replicated parameters, then
divided by the device count; losses with `lax.pmean`), and the EMA codebook statistics (code counts and
sums) are summed (`lax.psum`) before the closed-form EMA update, so N devices
compute what one device computes on the whole batch (up to float summation
order). Dead codes are re-seeded from encoder outputs of the whole batch.
"""

from __future__ import annotations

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
from tmnet_jax.data.loaders import TexturePatchSource
from tmnet_jax.geometry.box import seam_consistency
from tmnet_jax.models.texture_vae import (
    LevelStats,
    TextureVAE,
    apply_codebook_updates,
    perplexity,
    texture_losses,
)
from tmnet_jax.train.config import ConfigError, RunConfig
from tmnet_jax.train.loop import Stage, load_stage_model, run_stage
from tmnet_jax.train.mesh import DATA_AXIS
from tmnet_jax.train.state import TrainState, model_of, split_model
from tmnet_jax.train.steps import device_mean_gradient, optimizer_update

STAGE = "texture_vae"


def make_texture_step(graphdef: nnx.GraphDef, tx: optax.GradientTransformation, mesh) -> Any:
    """The compiled data-parallel step: (TrainState, {"patches": (B, 6, l, l, C)}) -> (TrainState, metrics)."""

    def per_device(state: TrainState, patches):
        config = model_of(graphdef, state.params, state.extra).config

        def loss_fn(params):
            recon, commitment, stats = model_of(graphdef, params, state.extra)(patches)
            losses = texture_losses(recon, patches, commitment, config)
            return losses["loss"], (losses, stats)

        grads, (losses, stats) = jax.grad(loss_fn, has_aux=True)(state.params)
        grads = device_mean_gradient(grads)
        losses = jax.lax.pmean(losses, DATA_AXIS)
        stats = tuple(LevelStats(jax.lax.psum(s.counts, DATA_AXIS), jax.lax.psum(s.sums, DATA_AXIS), s.z) for s in stats)
        params, opt_state = optimizer_update(tx, state.params, state.opt_state, grads)
        key, rng = state.next_key()
        model = model_of(graphdef, params, state.extra)
        apply_codebook_updates(model, stats, key, axis_name=DATA_AXIS)
        _, _, extra = split_model(model)
        metrics = dict(losses, grad_norm=optax.tree.norm(grads),
                       perplexity_top=perplexity(stats[0].counts), perplexity_bottom=perplexity(stats[1].counts))
        return TrainState(state.step + 1, params, extra, opt_state, rng), metrics

    sharded = jax.shard_map(per_device, mesh=mesh, in_specs=(P(), P(DATA_AXIS)), out_specs=(P(), P()))
    return jax.jit(lambda state, batch: sharded(state, batch["patches"]), donate_argnums=0)


def texture_stage(config: RunConfig) -> Stage:
    """The shared loop's description of this stage."""
    return Stage(
        name=STAGE,
        train=config.texture_train,
        optimizer=config.texture_optimizer,
        init_model=lambda rngs: TextureVAE(config.texture_vae, rngs),
        make_step=make_texture_step,
        examples_per_item=6,
        unit="patches",
    )


def check_dataset(config: RunConfig, dataset: Dataset) -> None:
    """ConfigError when the data set's category or patch size differs from the config's."""
    if dataset.l != config.l:
        raise ConfigError(f"{dataset.root}: patches are {dataset.l} px but the config says l = {config.l} (set l={dataset.l})")
    if dataset.category != config.category:
        raise ConfigError(f"{dataset.root}: a {dataset.category} data set but the config's category is {config.category}")


def train_texture_vae(config: RunConfig, dataset: Dataset, workdir: str | Path, *, mesh=None, progress: bool = True) -> dict:
    """Train (or resume) the TextureVAE on the data set's training parts; see `run_stage` for what it returns."""
    check_dataset(config, dataset)
    return run_stage(texture_stage(config), config, TexturePatchSource(dataset, "train"), workdir, mesh=mesh, progress=progress)


def load_texture_vae(workdir: str | Path, step: int | None = None) -> tuple[TextureVAE, RunConfig, int]:
    """(model, run config, checkpoint step) from RUN/texture_vae/ (config.json and the newest
    or given checkpoint), without the optimizer state; works in a fresh process."""
    return load_stage_model(workdir, STAGE, lambda config: TextureVAE(config.texture_vae, nnx.Rngs(0)), step,
                            hint="train the TextureVAE first (tmnet train texture-vae)")


@partial(jax.jit, static_argnums=0)
def _reconstruct(graphdef, params, extra, patches):
    model = model_of(graphdef, params, extra)
    flat = patches.reshape((-1,) + patches.shape[2:])
    codes = model.encode(flat)
    recon = jnp.clip(model.decode_codes(codes.top, codes.bottom), -1.0, 1.0)
    return recon.reshape(patches.shape), codes.top, codes.bottom


def reconstruct(model: TextureVAE, patches: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """patches (B, 6, l, l, C) in [-1, 1] -> (decoded patches clipped to [-1, 1], top (B*6, Ht, Wt), bottom (B*6, Hb, Wb))."""
    graphdef, params, extra = split_model(model)
    out = _reconstruct(graphdef, params, extra, jnp.asarray(patches))
    return tuple(np.asarray(x) for x in out)


def evaluate_texture_vae(model: TextureVAE, dataset: Dataset, split: str = "test", batch_size: int = 8) -> dict[str, Any]:
    """Held-out reconstruction quality of the parts of `split`.

    psnr: dB over RGB of texels whose input alpha is 1 (values in [0, 1], pooled MSE);
    alpha_accuracy: fraction of texels whose decoded alpha (thresholded at 0.5) matches;
    hole_recall: fraction of the input's transparent texels decoded transparent (None
    when the split has none); hole_precision: fraction of the decoded transparent
    texels that are transparent in the input (None when none is decoded);
    perplexity_top / _bottom: effective codes used over the split, also as fractions of
    the codebook; seam / seam_input: mean seam consistency of decoded / input atlases
    (mean |RGBA difference| in [0, 1] over the 12 seam pairs).
    """
    source = TexturePatchSource(dataset, split)
    if len(source) == 0:
        raise ConfigError(f"{dataset.root}: split {split!r} has no parts to evaluate")
    k = model.config.n_codes
    sq_err, opaque, alpha_ok, texels = 0.0, 0, 0, 0
    holes, decoded_holes, holes_kept = 0, 0, 0
    counts_t, counts_b = np.zeros(k), np.zeros(k)
    seams, seams_in = [], []
    for start in range(0, len(source), batch_size):
        patches = np.stack([source[i]["patches"] for i in range(start, min(start + batch_size, len(source)))])
        recon, top, bottom = reconstruct(model, patches)
        target_alpha = patches[..., 3] > 0
        decoded_alpha = recon[..., 3] > 0
        rgb_err = ((recon[..., :3] - patches[..., :3]) / 2.0) ** 2
        sq_err += float(rgb_err[target_alpha].sum())
        opaque += int(target_alpha.sum()) * 3
        alpha_ok += int((target_alpha == decoded_alpha).sum())
        texels += target_alpha.size
        holes += int((~target_alpha).sum())
        decoded_holes += int((~decoded_alpha).sum())
        holes_kept += int((~target_alpha & ~decoded_alpha).sum())
        counts_t += np.bincount(top.ravel(), minlength=k)
        counts_b += np.bincount(bottom.ravel(), minlength=k)
        for decoded, original in zip(recon, patches):
            seams.append(seam_consistency((decoded + 1.0) / 2.0))
            seams_in.append(seam_consistency((original + 1.0) / 2.0))
    mse = sq_err / max(opaque, 1)
    p_top, p_bottom = float(perplexity(jnp.asarray(counts_t))), float(perplexity(jnp.asarray(counts_b)))
    return {
        "split": split,
        "parts": len(source),
        "psnr": float(10 * np.log10(1.0 / max(mse, 1e-12))),
        "alpha_accuracy": alpha_ok / max(texels, 1),
        "hole_recall": holes_kept / holes if holes else None,
        "hole_precision": holes_kept / decoded_holes if decoded_holes else None,
        "perplexity_top": p_top,
        "perplexity_bottom": p_bottom,
        "perplexity_top_fraction": p_top / k,
        "perplexity_bottom_fraction": p_bottom / k,
        "seam": float(np.mean(seams)),
        "seam_input": float(np.mean(seams_in)),
    }
