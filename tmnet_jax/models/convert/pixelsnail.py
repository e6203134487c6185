"""PixelSNAIL state dicts of the reference code -> `tmnet_jax.models.pixelsnail.PixelSNAIL`.

Sources: "rosinality" (vq-vae-2-pytorch `pixelsnail.py`: `PixelSNAIL`, top and bottom) and
"tmnet-pytorch" (IGLICT/TM-NET `python/networks/networks_pixelsnail.py`: `PixelSNAILTop`, whose
condition vector is quantised into tokens, and `PixelSNAIL` for the bottom). The config must describe
the reference network exactly; the presets named after the references do (`reference_presets`).
"""

from __future__ import annotations

import numpy as np

from tmnet_jax.models.abstract import abstract_model
from tmnet_jax.models.convert.state_dict import ConversionError, Entry, apply_entries
from tmnet_jax.models.pixelsnail import PixelSNAIL, PixelSNAILConfig

SOURCES = ("rosinality", "tmnet-pytorch")


def _wn(key: str, path: tuple, bias: bool = True, linear: bool = False) -> list[Entry]:
    """A weight-normalised conv (or linear layer) at torch prefix `key`, our WNConv at `path`."""
    out = [
        Entry(f"{key}.weight_g", path + ("g",), "wn_g_linear" if linear else "wn_g"),
        Entry(f"{key}.weight_v", path + ("v",), "wn_v_linear" if linear else "wn_v"),
    ]
    return out + ([Entry(f"{key}.bias", path + ("b",), "same")] if bias else [])


def _gated(key: str, path: tuple, causal: bool, aux: bool = False, cond: bool = False) -> list[Entry]:
    """A GatedResBlock: causal convs are CausalConv2d (one more `.conv` level) around WNConv2d."""
    inner = ".conv.conv" if causal else ".conv"
    entries = _wn(f"{key}.conv1{inner}", path + ("conv1",)) + _wn(f"{key}.conv2{inner}", path + ("conv2",))
    if aux:
        entries += _wn(f"{key}.aux_conv.conv", path + ("aux_conv",))
    if cond:
        entries += _wn(f"{key}.condition.conv", path + ("cond_conv",), bias=False)
    return entries


def check_reference_config(c: PixelSNAILConfig, source: str) -> None:
    """ConversionError unless the config can express a network of `source` (its side effects included)."""
    if source not in SOURCES:
        raise ConversionError(f"unknown reference {source!r}; expected one of: {', '.join(SOURCES)}")
    if c.cond_kind == "vector":
        raise ConversionError(
            "cond_kind 'vector' (fully connected layers broadcast over the map) is tmnet-jax's own; the authors' "
            "top prior quantises its condition (cond_kind 'quantized_vector', preset tmnet-pytorch-top-*)"
        )
    if c.cond_kind == "quantized_vector" and source != "tmnet-pytorch":
        raise ConversionError("cond_kind 'quantized_vector' is the authors' top prior (--from tmnet-pytorch)")
    want = source == "tmnet-pytorch"  # the authors' gated blocks use ELU(inplace=True)
    if c.torch_inplace_elu != want:
        raise ConversionError(
            f"torch_inplace_elu must be {want} for {source} weights (the authors' residual blocks apply ELU in "
            "place; rosinality's do not)"
        )


def pixelsnail_entries(c: PixelSNAILConfig, source: str) -> list[Entry]:
    """Every tensor of the reference network that `c` describes, with where it goes."""
    check_reference_config(c, source)
    e = [Entry("background", (), "ignore", (1, 2, c.height, c.width), optional=True)]  # positions: recomputed
    e += _wn("horizontal.conv.conv", ("horizontal",)) + _wn("vertical.conv.conv", ("vertical",))
    has_cond = c.cond_channels > 0
    for i in range(c.n_block):
        key, path = f"blocks.{i}", ("blocks", i)
        for r in range(c.n_res_block):
            e += _gated(f"{key}.resblocks.{r}", path + ("res", r), causal=True, cond=has_cond)
        if c.attention:
            e += _gated(f"{key}.key_resblock", path + ("key_res",), causal=False)
            e += _gated(f"{key}.query_resblock", path + ("query_res",), causal=False)
            for name in ("query", "key", "value"):
                e += _wn(f"{key}.causal_attention.{name}", path + ("attn", name), linear=True)
            e += _gated(f"{key}.out_resblock", path + ("out_res",), causal=False, aux=True)
        else:
            e += _wn(f"{key}.out.conv", path + ("out",))
    if c.cond_on_half_grid:
        e += _wn("cond_resnet.blocks.0.conv", ("cond_net", "conv"))
        for j in range(c.n_cond_res_block):
            e += _gated(f"cond_resnet.blocks.{j + 1}", ("cond_net", "res", j), causal=False)
    for j in range(c.n_out_res_block):
        e += _gated(f"out.{j}", ("out_res", j), causal=False)
    e += _wn(f"out.{c.n_out_res_block + 1}.conv", ("out",))
    if c.cond_kind == "quantized_vector":
        e += _condition_tokens(c)
    return e


def _condition_tokens(c: PixelSNAILConfig) -> list[Entry]:
    """The authors' `linear1..3` (+ `bn1`, `bn2`) and the condition's `quantize` codebook."""
    e = []
    for k in range(len(c.cond_hidden)):
        path = ("cond_tokens", "mlp", "layers", k)
        e += [
            Entry(f"linear{k + 1}.weight", path + ("kernel",), "linear"),
            Entry(f"linear{k + 1}.bias", path + ("bias",), "same"),
        ]
        if c.cond_batchnorm and k < len(c.cond_hidden) - 1:
            norm = ("cond_tokens", "mlp", "norms", k)
            e += [
                Entry(f"bn{k + 1}.weight", norm + ("scale",), "same"),
                Entry(f"bn{k + 1}.bias", norm + ("bias",), "same"),
                Entry(f"bn{k + 1}.running_mean", norm + ("mean",), "same"),
                Entry(f"bn{k + 1}.running_var", norm + ("var",), "same"),
                Entry(f"bn{k + 1}.num_batches_tracked", (), "ignore", ()),
            ]
    e.append(Entry("quantize.embed", ("cond_tokens", "embed"), "codebook"))
    # The EMA statistics only train the codebook.
    e.append(Entry("quantize.cluster_size", (), "ignore", (c.cond_codes,)))
    e.append(Entry("quantize.embed_avg", (), "ignore", (c.cond_sub_dim, c.cond_codes)))
    return e


def convert_pixelsnail(
    state: dict[str, np.ndarray], config: PixelSNAILConfig, source: str, name: str = "state dict"
) -> PixelSNAIL:
    """A PixelSNAIL of `config` carrying the weights of a reference state dict (`name` labels errors)."""
    model = abstract_model(lambda rngs: PixelSNAIL(config, rngs))
    return apply_entries(model, pixelsnail_entries(config, source), state, name)
