"""PartVAE: a variational autoencoder of one part's ACAP features on the template box (docs/models.md#partvae).

The input is the part's normalised deformation features, (N, 9) values in
[-0.95, 0.95] on the N template vertices. Two mesh convolutions run on the
box's fixed connectivity:

- "sdm" (SDM-NET): y_i = W_self x_i + W_nb mean_{j in N(i)} x_j + b;
- "graph" (TM-NET's variant, a normalised graph convolution):
  y_i = W (s x_i / d_i + sum_{j in N(i)} x_j / sqrt(d_i d_j)) + b with d = degree + s
  and self-loop weight s = `graph_self_weight` (1; the authors' code uses 2, the
  "improved" GCN of PyTorch Geometric).

Encoder: the convolutions (`activation`, tanh by default), flatten, dense layers to the
latent mean and log-variance. Decoder: dense to N x C, the convolutions in reverse
(`activation` after each but the last, which is always tanh: it keeps the output in
the normalised feature range). The authors' GeoVAE is conv "graph", three 9-channel
convolutions, graph_self_weight 2, activation "relu", latent 64. The last
convolution starts at zero weights and adds a per-vertex, per-channel bias
initialised to atanh of the training parts' mean features, so the untrained
decoder outputs the mean part exactly and training learns the deviations (with Adam's bounded steps a
dense layer would otherwise need ~1000 steps just to reach the mean).
Loss: recon_weight x squared error summed over vertices and channels +
kl_weight x KL (optionally annealed linearly from 0 over kl_anneal_steps).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.topology import directed_edges

CONVS = ("sdm", "graph")
NUM_FEATURES = 9


@dataclass(frozen=True)
class PartVAEConfig:
    """Sizes and loss weights of a PartVAE.

    conv: "sdm" (SDM-NET's mesh convolution) or "graph" (TM-NET's graph convolution).
    channels: output channels of the encoder's convolutions (the decoder mirrors them back to 9).
    latent: latent size (SDM-NET 128, TM-NET 64).
    recon_weight: weight of the squared error summed over the N x 9 features.
    kl_weight: weight of the KL term; kl_anneal_steps: linear warm-up of that weight (0 = off).
    graph_self_weight: the self-loop weight of the "graph" convolution (the authors': 2).
    activation: "tanh" or "relu" (the authors') after the convolutions.
    """

    conv: str = "sdm"
    channels: tuple[int, ...] = (9, 9)
    latent: int = 128
    recon_weight: float = 1.0
    kl_weight: float = 1e-3
    kl_anneal_steps: int = 0
    graph_self_weight: float = 1.0
    activation: str = "tanh"


ACTIVATIONS = {"tanh": jnp.tanh, "relu": jax.nn.relu}


@lru_cache(maxsize=None)
def neighbourhood(category: str) -> tuple[np.ndarray, np.ndarray]:
    """(index (N, K) int32, mask (N, K) float32) of every template vertex's 1-ring, padded to the largest degree."""
    box = template_box(category)
    n = box.num_vertices
    src, dst, _ = directed_edges(box.faces, n)  # both directions, sorted by (src, dst)
    pairs = np.stack([src, dst], 1)
    degree = np.bincount(pairs[:, 0], minlength=n)
    k = int(degree.max())
    index = np.zeros((n, k), np.int32)
    mask = np.zeros((n, k), np.float32)
    slot = np.arange(len(pairs)) - np.searchsorted(pairs[:, 0], pairs[:, 0])
    index[pairs[:, 0], slot] = pairs[:, 1]
    mask[pairs[:, 0], slot] = 1.0
    for a in (index, mask):
        a.setflags(write=False)
    return index, mask


class MeshConv(nnx.Module):
    """One mesh convolution on the template connectivity: (B, N, C_in) -> (B, N, C_out)."""

    def __init__(
        self,
        category: str,
        c_in: int,
        c_out: int,
        kind: str,
        rngs: nnx.Rngs,
        zero: bool = False,
        self_weight: float = 1.0,
    ):
        if kind not in CONVS:
            raise ValueError(f"conv must be one of {CONVS}, got {kind!r}")
        self.category, self.kind, self.self_weight = category, kind, float(self_weight)
        init = nnx.initializers.zeros_init() if zero else nnx.initializers.glorot_uniform()
        self.w_self = nnx.Param(init(rngs.params(), (c_in, c_out)))
        self.w_nb = nnx.Param(init(rngs.params(), (c_in, c_out))) if kind == "sdm" else None
        self.bias = nnx.Param(jnp.zeros((c_out,)))

    def __call__(self, x):
        index, mask = neighbourhood(self.category)
        degree = mask.sum(1)
        gathered = x[:, index] * mask[None, :, :, None]  # (B, N, K, C)
        if self.kind == "sdm":
            mean = gathered.sum(2) / degree[None, :, None]
            return x @ self.w_self + mean @ self.w_nb + self.bias
        d = degree + self.self_weight
        scale = 1.0 / np.sqrt(d[:, None] * d[index])  # (N, K)
        aggregated = x * (self.self_weight / d)[None, :, None] + (gathered * scale[None, :, :, None]).sum(2)
        return aggregated @ self.w_self + self.bias


class PartVAE(nnx.Module):
    """features (B, N, 9) -> (reconstruction (B, N, 9), mu (B, L), logvar (B, L)); see the module docstring."""

    def __init__(self, config: PartVAEConfig, category: str, rngs: nnx.Rngs, mean_features=None):
        """mean_features: (N, 9) mean normalised features of the training parts (None: zeros)."""
        self.config, self.category = config, category
        n = template_box(category).num_vertices
        self.num_vertices = n
        mean = jnp.zeros((n, NUM_FEATURES)) if mean_features is None else jnp.asarray(mean_features, jnp.float32)
        self.vertex_bias = nnx.Param(jnp.arctanh(jnp.clip(mean, -0.99, 0.99)))
        widths = (NUM_FEATURES,) + tuple(config.channels)
        conv: dict[str, Any] = dict(kind=config.conv, rngs=rngs, self_weight=config.graph_self_weight)
        self.encoder_convs = nnx.List([MeshConv(category, a, b, **conv) for a, b in zip(widths[:-1], widths[1:])])
        flat = n * widths[-1]
        self.to_mu = nnx.Linear(flat, config.latent, rngs=rngs)
        self.to_logvar = nnx.Linear(flat, config.latent, kernel_init=nnx.initializers.zeros_init(), rngs=rngs)
        self.from_latent = nnx.Linear(config.latent, flat, rngs=rngs)
        back = widths[::-1]
        last = len(back) - 2
        self.decoder_convs = nnx.List(
            [MeshConv(category, a, b, zero=k == last, **conv) for k, (a, b) in enumerate(zip(back[:-1], back[1:]))]
        )

    def encode(self, features):
        """features (B, N, 9) -> (mu (B, L), logvar (B, L))."""
        x, act = features, ACTIVATIONS[self.config.activation]
        for conv in self.encoder_convs:
            x = act(conv(x))
        x = x.reshape(x.shape[0], -1)
        return self.to_mu(x), self.to_logvar(x)

    def decode(self, z):
        """latents (B, L) -> normalised features (B, N, 9) in (-1, 1)."""
        x = self.from_latent(z).reshape(z.shape[0], self.num_vertices, -1)
        last = len(self.decoder_convs) - 1
        for k, conv in enumerate(self.decoder_convs):
            x = conv(x) + (self.vertex_bias if k == last else 0.0)
            x = jnp.tanh(x) if k == last else ACTIVATIONS[self.config.activation](x)
        return x

    def __call__(self, features, key=None):
        """Reparameterised pass (key given) or the posterior mean (key None)."""
        mu, logvar = self.encode(features)
        z = mu if key is None else mu + jnp.exp(0.5 * logvar) * jax.random.normal(key, mu.shape)
        return self.decode(z), mu, logvar


def gaussian_kl(mu, logvar):
    """KL(N(mu, exp(logvar)) || N(0, I)) per example: (B, L) -> (B,)."""
    return -0.5 * jnp.sum(1.0 + logvar - mu**2 - jnp.exp(logvar), axis=-1)


def kl_scale(weight: float, anneal_steps: int, step):
    """The KL weight at `step`: weight, ramped linearly from 0 over anneal_steps when > 0."""
    if anneal_steps <= 0:
        return jnp.asarray(weight, jnp.float32)
    return weight * jnp.minimum(1.0, step.astype(jnp.float32) / anneal_steps)


def part_vae_losses(recon, target, mu, logvar, config: PartVAEConfig, step) -> dict:
    """{"loss", "reconstruction" (summed squared error per part), "mse" (per feature), "kl"}, batch means."""
    squared = jnp.sum((recon - target) ** 2, axis=(1, 2))
    kl = gaussian_kl(mu, logvar)
    loss = config.recon_weight * squared + kl_scale(config.kl_weight, config.kl_anneal_steps, step) * kl
    return {
        "loss": loss.mean(),
        "reconstruction": squared.mean(),
        "mse": squared.mean() / target[0].size,
        "kl": kl.mean(),
    }
