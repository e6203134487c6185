"""The authors' geometry VAEs (IGLICT/TM-NET `python/networks/networks_geovae.py` `GeoVAE` and
`networks_spvae.py` `SPVAE`) -> `tmnet_jax.models.part_vae.PartVAE` and `tmnet_jax.models.sp_vae.SPVAE`.

The GeoVAE's graph convolutions (PyTorch Geometric's GCN with self-loop weight 2) are our "graph"
MeshConv with `graph_self_weight` 2; its dense layers see the N x 9 features vertex by vertex in the
authors' vertex order, so a `vertex_order` (their vertex i is our vertex vertex_order[i]) permutes
them into ours. The box connectivity is the same graph in both orders (checked for the chair template:
6,498 edges, all shared). Our decoder's extra biases (the dense layer's and the per-vertex mean) are
set to zero, which the reference does not have.
"""

from __future__ import annotations

import numpy as np

from tmnet_jax.models.abstract import abstract_model
from tmnet_jax.models.convert.state_dict import ConversionError, Entry, apply_entries
from tmnet_jax.models.part_vae import NUM_FEATURES, PartVAE, PartVAEConfig
from tmnet_jax.models.sp_vae import SPVAE, SPVAEConfig

AUTHORS_PART_VAE = PartVAEConfig(conv="graph", channels=(9, 9, 9), latent=64, graph_self_weight=2.0, activation="relu")
AUTHORS_SP_VAE = SPVAEConfig(
    hidden=(1024, 512, 256),
    latent=128,
    negative_slope=0.01,
    batchnorm=True,
    encoder_last_activation=False,
    mu_activation="sigmoid",
    standardise=False,
    output_activation="tanh",
)


def _linear(key: str, path: tuple, bias: bool = True) -> list[Entry]:
    entries = [Entry(f"{key}.weight", path + ("kernel",), "linear")]
    return entries + ([Entry(f"{key}.bias", path + ("bias",), "same")] if bias else [])


def _batchnorm(key: str, path: tuple) -> list[Entry]:
    return [
        Entry(f"{key}.weight", path + ("scale",), "same"),
        Entry(f"{key}.bias", path + ("bias",), "same"),
        Entry(f"{key}.running_mean", path + ("mean",), "same"),
        Entry(f"{key}.running_var", path + ("var",), "same"),
        Entry(f"{key}.num_batches_tracked", (), "ignore", ()),
    ]


# The fields that shape the network (sizes and loss weights may differ: the latent size is checked by the shapes).
_PART_VAE_FIELDS = ("conv", "channels", "graph_self_weight", "activation")
_SP_VAE_FIELDS = (
    "hidden",
    "negative_slope",
    "batchnorm",
    "encoder_last_activation",
    "mu_activation",
    "standardise",
    "output_activation",
)


def _check(config, authors, fields: tuple[str, ...], what: str) -> None:
    wrong = [
        f"{f} {getattr(config, f)!r} (the authors': {getattr(authors, f)!r})"
        for f in fields
        if getattr(config, f) != getattr(authors, f)
    ]
    if wrong:
        raise ConversionError(f"the {what} config cannot express the authors' network: " + "; ".join(wrong))


def geovae_entries(config: PartVAEConfig) -> list[Entry]:
    """Every tensor of the authors' GeoVAE (no InstanceNorm, as it is built) that `config` describes."""
    _check(config, AUTHORS_PART_VAE, _PART_VAE_FIELDS, "PartVAE")
    e = []
    for k in range(len(config.channels)):
        for side, ours in (("geo_encoder", "encoder_convs"), ("geo_decoder", "decoder_convs")):
            e += [
                Entry(f"{side}.conv{k + 1}.weight", (ours, k, "w_self"), "same"),
                Entry(f"{side}.conv{k + 1}.bias", (ours, k, "bias"), "same"),
            ]
    e += _linear("geo_encoder.mlp2mu", ("to_mu",)) + _linear("geo_encoder.mlp2var", ("to_logvar",))
    e += _linear("geo_decoder.mlp1", ("from_latent",), bias=False)
    return e + [Entry("", ("from_latent", "bias"), "zero"), Entry("", ("vertex_bias",), "zero")]


def _permute_vertices(state: dict[str, np.ndarray], order: np.ndarray) -> dict[str, np.ndarray]:
    """The GeoVAE state dict with its dense layers' vertex-major rows / columns moved to our vertex order."""
    n = len(order)
    inverse = np.empty(n, np.int64)
    inverse[np.asarray(order)] = np.arange(n)  # our vertex v is their vertex inverse[v]
    index = (inverse[:, None] * NUM_FEATURES + np.arange(NUM_FEATURES)).reshape(-1)
    out = dict(state)
    for key in ("geo_encoder.mlp2mu.weight", "geo_encoder.mlp2var.weight"):
        if key in out and np.shape(out[key])[-1] == n * NUM_FEATURES:
            out[key] = np.asarray(out[key])[:, index]
    key = "geo_decoder.mlp1.weight"
    if key in out and np.shape(out[key])[0] == n * NUM_FEATURES:
        out[key] = np.asarray(out[key])[index]
    return out


def convert_geovae(
    state: dict[str, np.ndarray],
    config: PartVAEConfig,
    category: str,
    vertex_order: np.ndarray | None = None,
    name: str = "state dict",
) -> PartVAE:
    """A PartVAE of `config` for `category` with the weights of the authors' GeoVAE; vertex_order (N,): our index
    of each of the authors' template vertices (None: the weights already use our order)."""
    if vertex_order is not None:
        state = _permute_vertices(state, vertex_order)
    model = abstract_model(lambda rngs: PartVAE(config, category, rngs))
    return apply_entries(model, geovae_entries(config), state, name)


def spvae_entries(config: SPVAEConfig) -> list[Entry]:
    """Every tensor of the authors' SPVAE (encoder mlp1-3 with bn1-2 used and bn3 built but unused; decoder
    mlp1-3 with bn1-3 and mlp4) that `config` describes."""
    _check(config, AUTHORS_SP_VAE, _SP_VAE_FIELDS, "SP-VAE")
    e = []
    for k in range(3):
        e += _linear(f"encoder.mlp{k + 1}", ("encoder", k))
        if k < 2:
            e += _batchnorm(f"encoder.bn{k + 1}", ("encoder_norms", k))
        else:
            e += [
                Entry(f"encoder.bn3.{leaf}", (), "ignore", shape)
                for leaf, shape in (
                    ("weight", (256,)),
                    ("bias", (256,)),
                    ("running_mean", (256,)),
                    ("running_var", (256,)),
                    ("num_batches_tracked", ()),
                )
            ]
        e += _linear(f"decoder.mlp{k + 1}", ("decoder", k)) + _batchnorm(f"decoder.bn{k + 1}", ("decoder_norms", k))
    e += _linear("encoder.mlp_mu", ("to_mu",)) + _linear("encoder.mlp_logvar", ("to_logvar",))
    e += _linear("decoder.mlp4", ("out",))
    # Standardisation statistics, unused with standardise off: the identity.
    e += [Entry("", (f"{what}_mean",), "zero") for what in ("latent", "continuous")]
    return e + [Entry("", (f"{what}_std",), "one") for what in ("latent", "continuous")]


def convert_spvae(
    state: dict[str, np.ndarray], config: SPVAEConfig, num_parts: int, part_latent: int, name: str = "state dict"
) -> SPVAE:
    """An SPVAE of `config` (n parts, d-dimensional part latents) with the weights of the authors' SPVAE."""
    model = abstract_model(lambda rngs: SPVAE(config, num_parts, part_latent, rngs))
    return apply_entries(model, spvae_entries(config), state, name)
