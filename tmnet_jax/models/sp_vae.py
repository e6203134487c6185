"""SP-VAE: a variational autoencoder of a whole shape's structure and part geometry (docs/models.md#sp-vae).

Per part it sees the PartVAE latent z_p (d values) and the structure code
(2n + 9 values: exists, supports, supported-by, center, symmetric, plane),
flattened over the n parts of the category. Continuous entries (latents,
centers, planes) are standardised with per-part statistics of the training set
(`Statistic` variables, saved with the model); binary entries stay 0 / 1 and
are predicted as logits with cross-entropy (SDM-NET's treatment: better than
TM-NET's squared error). MLP encoder (LeakyReLU) to the latent mean and
log-variance; the decoder mirrors it.

The authors' SP-VAE (for their weights) is expressed by five switches: BatchNorm after
the hidden layers (`batchnorm`), no BatchNorm or activation after the encoder's last
hidden layer (`encoder_last_activation` False), a sigmoid on the mean (`mu_activation`),
raw inputs (`standardise` False: latents and structure entries as they are) and a tanh
output whose binary entries are values, not logits (`output_activation` "tanh").

Loss per shape: binary_weight x cross-entropy of existence (all parts) and of the
relation / symmetry flags (existing parts) + continuous_weight x squared error
of the standardised centers and planes + latent_weight x squared error of the
standardised part latents (both over existing parts) + kl_weight x KL.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.geometry.structure import StructureLayout
from tmnet_jax.models.part_vae import gaussian_kl, kl_scale
from tmnet_jax.models.pure import model_of, split_model
from tmnet_jax.program_cache import kept


@dataclass(frozen=True)
class SPVAEConfig:
    """Sizes and loss weights of the SP-VAE.

    hidden: encoder MLP widths (the decoder uses them reversed); latent: latent size.
    negative_slope: of the LeakyReLU. kl_weight, kl_anneal_steps: the KL term and its linear warm-up.
    binary_weight, continuous_weight, latent_weight: weights of the three reconstruction terms.
        The binary terms are a few values per part against d latent values; at weight 1 the
        model neglected them (arm existence: held-out accuracy 96.7 %, armchairs in 90 % of prior
        samples for 34 % of the data); weight 10 gave 100 % and 50 % (tiny config, 240 chairs).
    batchnorm, encoder_last_activation, mu_activation ("none" | "sigmoid"), standardise,
    output_activation ("none" | "tanh"): the authors' variant (the module docstring).
    """

    hidden: tuple[int, ...] = (1024, 512, 256)
    latent: int = 128
    negative_slope: float = 0.2
    kl_weight: float = 1e-3
    kl_anneal_steps: int = 0
    binary_weight: float = 10.0
    continuous_weight: float = 1.0
    latent_weight: float = 1.0
    batchnorm: bool = False
    encoder_last_activation: bool = True
    mu_activation: str = "none"
    standardise: bool = True
    output_activation: str = "none"


class Statistic(nnx.Variable):
    """Standardisation statistics of the training set (not trained)."""


@dataclass(frozen=True)
class ShapeCode:
    """A decoded shape, batched: exists (B, n) probability, structure (B, n, 2n+9) with binary
    entries as probabilities, latents (B, n, d) part latents in PartVAE units."""

    exists: jax.Array | np.ndarray
    structure: jax.Array | np.ndarray
    latents: jax.Array | np.ndarray


jax.tree_util.register_dataclass(ShapeCode, data_fields=["exists", "structure", "latents"], meta_fields=[])


def shape_statistics(latents: np.ndarray, structure: np.ndarray, min_std: float = 1e-2) -> dict[str, np.ndarray]:
    """Per-part mean / std of latents (S, n, d) and continuous structure entries of structure (S, n, 2n+9)
    over the shapes where the part exists; std floored at `min_std`, parts never present get (0, 1)."""
    n = structure.shape[1]
    exists = structure[:, :, 0] > 0.5
    continuous = structure[:, :, ~StructureLayout(n).binary_mask()]
    out = {}
    for name, values in (("latent", latents), ("continuous", continuous)):
        count = exists.sum(0)[:, None]
        weights = exists[:, :, None]
        mean = (values * weights).sum(0) / np.maximum(count, 1)
        var = (((values - mean) ** 2) * weights).sum(0) / np.maximum(count, 1)
        out[f"{name}_mean"] = np.where(count > 0, mean, 0.0).astype(np.float32)
        out[f"{name}_std"] = np.where(count > 0, np.maximum(np.sqrt(var), min_std), 1.0).astype(np.float32)
    return out


def _mlp(widths, rngs):
    return nnx.List([nnx.Linear(a, b, rngs=rngs) for a, b in zip(widths[:-1], widths[1:])])


def _norms(widths, on: bool, rngs):
    """BatchNorms (running statistics, PyTorch's eps) for the layers of these output widths, when `on`."""
    return nnx.List([nnx.BatchNorm(w, epsilon=1e-5, use_running_average=True, rngs=rngs) for w in widths] if on else [])


class SPVAE(nnx.Module):
    """The SP-VAE for n parts with d-dimensional part latents; see the module docstring."""

    def __init__(self, config: SPVAEConfig, num_parts: int, part_latent: int, rngs: nnx.Rngs):
        self.config, self.num_parts, self.part_latent = config, num_parts, part_latent
        layout = StructureLayout(num_parts)
        self.binary_entries = tuple(bool(b) for b in layout.binary_mask())  # static (hashable) model data
        s, c = layout.size, int((~self.binary).sum())
        self.width = part_latent + s
        self.latent_mean = Statistic(jnp.zeros((num_parts, part_latent)))
        self.latent_std = Statistic(jnp.ones((num_parts, part_latent)))
        self.continuous_mean = Statistic(jnp.zeros((num_parts, c)))
        self.continuous_std = Statistic(jnp.ones((num_parts, c)))
        widths = (num_parts * self.width,) + tuple(config.hidden)
        self.encoder = _mlp(widths, rngs)
        activated = widths[1:] if config.encoder_last_activation else widths[1:-1]
        self.encoder_norms = _norms(activated, config.batchnorm, rngs)
        self.to_mu = nnx.Linear(widths[-1], config.latent, rngs=rngs)
        self.to_logvar = nnx.Linear(widths[-1], config.latent, kernel_init=nnx.initializers.zeros_init(), rngs=rngs)
        back = (config.latent,) + tuple(config.hidden[::-1])
        self.decoder = _mlp(back, rngs)
        self.decoder_norms = _norms(back[1:], config.batchnorm, rngs)
        self.out = nnx.Linear(back[-1], num_parts * self.width, rngs=rngs)

    @property
    def binary(self) -> np.ndarray:
        """(2n + 9,) bool: which structure entries are binary."""
        return np.asarray(self.binary_entries)

    def set_statistics(self, stats: dict[str, np.ndarray]) -> None:
        """Install `shape_statistics` output."""
        for name in ("latent_mean", "latent_std", "continuous_mean", "continuous_std"):
            getattr(self, name)[...] = jnp.asarray(stats[name], jnp.float32)

    def _hidden(self, layers, norms, x, activate_last: bool = True):
        """The MLP layers, each followed by its BatchNorm (if any) and the LeakyReLU, except the last one
        when not activate_last."""
        for k, layer in enumerate(layers):
            x = layer(x)
            if activate_last or k < len(layers) - 1:
                x = norms[k](x) if norms else x
                x = jax.nn.leaky_relu(x, self.config.negative_slope)
        return x

    def standardise(self, latents, structure):
        """(B, n, d), (B, n, 2n+9) -> (B, n, d + 2n + 9): standardised latents and continuous entries,
        binary entries as they are, absent parts all zero (with `standardise` off: everything as it is)."""
        if not self.config.standardise:
            return jnp.concatenate([latents, structure], -1)
        exists = structure[..., :1] > 0.5
        z = (latents - self.latent_mean[...]) / self.latent_std[...]
        cont = (structure[..., ~self.binary] - self.continuous_mean[...]) / self.continuous_std[...]
        code = structure.at[..., ~self.binary].set(cont)
        return jnp.where(exists, jnp.concatenate([z, code], -1), 0.0)

    def encode(self, latents, structure):
        """-> (mu (B, L), logvar (B, L))."""
        x = self.standardise(latents, structure).reshape(latents.shape[0], -1)
        x = self._hidden(self.encoder, self.encoder_norms, x, self.config.encoder_last_activation)
        mu = self.to_mu(x)
        return (jax.nn.sigmoid(mu) if self.config.mu_activation == "sigmoid" else mu), self.to_logvar(x)

    def decode_standardised(self, z):
        """latents (B, L) -> (B, n, d + 2n + 9): standardised values, binary entries as logits (with
        output_activation "tanh": raw values in (-1, 1), binary entries as values)."""
        y = self.out(self._hidden(self.decoder, self.decoder_norms, z))
        y = jnp.tanh(y) if self.config.output_activation == "tanh" else y
        return y.reshape(z.shape[0], self.num_parts, self.width)

    def decode(self, z) -> ShapeCode:
        """latents (B, L) -> ShapeCode in data units (binary entries as probabilities)."""
        y = self.decode_standardised(z)
        d = self.part_latent
        latents, code = y[..., :d], y[..., d:]
        if self.config.standardise:
            latents = latents * self.latent_std[...] + self.latent_mean[...]
            cont = code[..., ~self.binary] * self.continuous_std[...] + self.continuous_mean[...]
        else:
            cont = code[..., ~self.binary]
        logits = self.config.output_activation != "tanh"
        binary = jax.nn.sigmoid(code[..., self.binary]) if logits else jnp.clip(code[..., self.binary], 0.0, 1.0)
        structure = code.at[..., self.binary].set(binary)
        structure = structure.at[..., ~self.binary].set(cont)
        return ShapeCode(structure[..., 0], structure, latents)

    def __call__(self, latents, structure, key=None):
        """-> (standardised output with logits (B, n, d + 2n + 9), mu, logvar); reparameterised when key is given."""
        mu, logvar = self.encode(latents, structure)
        z = mu if key is None else mu + jnp.exp(0.5 * logvar) * jax.random.normal(key, mu.shape)
        return self.decode_standardised(z), mu, logvar


def sigmoid_cross_entropy(logits, labels):
    """Elementwise binary cross-entropy of logits against 0 / 1 labels (log-sigmoid form, stable)."""
    labels = labels.astype(logits.dtype)
    return -labels * jax.nn.log_sigmoid(logits) - (1.0 - labels) * jax.nn.log_sigmoid(-logits)


def sp_vae_losses(model: SPVAE, output, latents, structure, mu, logvar, step) -> dict:
    """Loss terms (batch means); see the module docstring. output: `SPVAE.__call__`'s first value."""
    config, d = model.config, model.part_latent
    target = model.standardise(latents, structure)
    exists = structure[..., 0] > 0.5  # (B, n)
    binary = model.binary
    logits, labels = output[..., d:][..., binary], target[..., d:][..., binary]
    ce = sigmoid_cross_entropy(logits, labels)  # (B, n, nb); column 0 is existence
    ce_exists = ce[..., 0].sum(-1)
    ce_flags = jnp.where(exists[..., None], ce[..., 1:], 0.0).sum((-1, -2))
    cont_err = jnp.where(
        exists[..., None], (output[..., d:][..., ~binary] - target[..., d:][..., ~binary]) ** 2, 0.0
    ).sum((-1, -2))
    latent_err = jnp.where(exists[..., None], (output[..., :d] - target[..., :d]) ** 2, 0.0).sum((-1, -2))
    kl = gaussian_kl(mu, logvar)
    loss = (
        config.binary_weight * (ce_exists + ce_flags)
        + config.continuous_weight * cont_err
        + config.latent_weight * latent_err
        + kl_scale(config.kl_weight, config.kl_anneal_steps, step) * kl
    )
    predicted = output[..., d] > 0.0
    return {
        "loss": loss.mean(),
        "binary_ce": (ce_exists + ce_flags).mean(),
        "continuous": cont_err.mean(),
        "latent": latent_err.mean(),
        "kl": kl.mean(),
        "exists_accuracy": (predicted == exists).mean(),
    }


@partial(jax.jit, static_argnums=0)
def _encode(graphdef, params, extra, latents, structure):
    return model_of(graphdef, params, extra).encode(latents, structure)[0]


@kept
def _decode(graphdef, params, extra, z):
    code = model_of(graphdef, params, extra).decode(z)
    return code.exists, code.structure, code.latents  # plain tuples: a kept program's outputs


def encode_shapes(model: SPVAE, latents: np.ndarray, structure: np.ndarray) -> np.ndarray:
    """Part latents (B, n, d) and structure codes (B, n, 2n+9) -> posterior means (B, L)."""
    return np.asarray(
        _encode(*split_model(model), jnp.asarray(latents, jnp.float32), jnp.asarray(structure, jnp.float32))
    )


def decode_shapes(model: SPVAE, z: np.ndarray) -> ShapeCode:
    """Shape latents (B, L) -> ShapeCode of NumPy arrays (binary entries as probabilities)."""
    return ShapeCode(*map(np.asarray, _decode(*split_model(model), np.asarray(z, np.float32))))
