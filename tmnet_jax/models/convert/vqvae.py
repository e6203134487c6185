"""VQ-VAE-2 state dicts of the reference code -> `tmnet_jax.models.texture_vae.TextureVAE`.

Sources: "rosinality" (vq-vae-2-pytorch `vqvae.py`: `VQVAE`, bottom stride 4) and "tmnet-pytorch"
(IGLICT/TM-NET `python/networks/networks_vqvae.py`: `VQVAE` with a `stride` of 2, 4, 8 or 16 and
residual blocks whose first ReLU works in place). The reference's `channel` c is our `hidden[-1]`; its
bottom encoder's widths are c / 2^k up to c (our `hidden`), its top encoder's stride-2 conv c / 2
(our `top_hidden`).
"""

from __future__ import annotations

import numpy as np

from tmnet_jax.models.abstract import abstract_model
from tmnet_jax.models.convert.state_dict import ConversionError, Entry, apply_entries
from tmnet_jax.models.texture_vae import TextureVAE, TextureVAEConfig

SOURCES = ("rosinality", "tmnet-pytorch")


def _conv(key: str, path: tuple, how: str = "conv") -> list[Entry]:
    return [Entry(f"{key}.weight", path + ("kernel",), how), Entry(f"{key}.bias", path + ("bias",), "same")]


def _res(key: str, path: tuple) -> list[Entry]:
    """A ResBlock: Sequential(ReLU, Conv3x3, ReLU, Conv1x1)."""
    return _conv(f"{key}.conv.1", path + ("conv1",)) + _conv(f"{key}.conv.3", path + ("conv2",))


def _encoder(key: str, path: tuple, downs: int, res_blocks: int) -> list[Entry]:
    """blocks: stride-2 convs at 0, 2, ..., the 3x3 conv after them, then the residual blocks."""
    e = []
    for k in range(downs):
        e += _conv(f"{key}.blocks.{2 * k}", path + ("down", k))
    e += _conv(f"{key}.blocks.{2 * downs}", path + ("conv",))
    for r in range(res_blocks):
        e += _res(f"{key}.blocks.{2 * downs + 1 + r}", path + ("res", r))
    return e


def _decoder(key: str, path: tuple, ups: int, res_blocks: int) -> list[Entry]:
    """blocks: the 3x3 conv, the residual blocks, a ReLU, then transposed convs every second slot."""
    e = _conv(f"{key}.blocks.0", path + ("conv",))
    for r in range(res_blocks):
        e += _res(f"{key}.blocks.{1 + r}", path + ("res", r))
    for j in range(ups):
        e += _conv(f"{key}.blocks.{res_blocks + 2 + 2 * j}", path + ("up", j), "conv_transpose")
    return e


def _quantizer(key: str, path: tuple) -> list[Entry]:
    return [
        Entry(f"{key}.embed", path + ("embed",), "codebook"),
        Entry(f"{key}.cluster_size", path + ("cluster_size",), "same"),
        Entry(f"{key}.embed_avg", path + ("embed_avg",), "codebook"),
    ]


def check_reference_config(c: TextureVAEConfig, source: str) -> None:
    """ConversionError unless the config can express a VQ-VAE of `source`."""
    if source not in SOURCES:
        raise ConversionError(f"unknown reference {source!r}; expected one of: {', '.join(SOURCES)}")
    problems = []
    if c.layout != "patches":
        problems.append(f"layout must be 'patches' (the references are two-level), got {c.layout!r}")
    ch = c.hidden[-1]
    if tuple(c.hidden) != tuple(ch // 2**k for k in reversed(range(len(c.hidden)))):
        problems.append(f"hidden must halve from the last width down (c/2^k .. c), got {c.hidden}")
    if c.top_downsamples != 1 or tuple(c.top_widths) != (ch // 2,):
        problems.append(
            f"the top encoder must be one stride-2 conv of width {ch // 2} (top_hidden), got {c.top_widths}"
        )
    if source == "rosinality" and len(c.hidden) != 2:
        problems.append(f"rosinality's bottom encoder has stride 4 (two entries in hidden), got {len(c.hidden)}")
    want = source == "tmnet-pytorch"  # the authors' ResBlock starts with ReLU(inplace=True)
    if c.torch_inplace_relu != want:
        problems.append(f"torch_inplace_relu must be {want} for {source} weights")
    if problems:
        raise ConversionError(f"the TextureVAE config cannot express a {source} VQ-VAE: " + "; ".join(problems))


def vqvae_entries(c: TextureVAEConfig, source: str) -> list[Entry]:
    """Every tensor of the reference VQ-VAE that `c` describes, with where it goes."""
    check_reference_config(c, source)
    n = c.res_blocks
    e = _encoder("enc_b", ("enc_b",), len(c.hidden), n) + _encoder("enc_t", ("enc_t",), 1, n)
    e += _conv("quantize_conv_t", ("pre_t",)) + _quantizer("quantize_t", ("quant_t",))
    e += _decoder("dec_t", ("dec_t",), 1, n)
    # The reference concatenates [top decoder output, bottom encoder output]; we concatenate the other way round.
    e += _conv("quantize_conv_b", ("pre_b",), f"conv_swap_in:{c.code_dim}") + _quantizer("quantize_b", ("quant_b",))
    e += _conv("upsample_t", ("up_t", 0), "conv_transpose")
    e += _decoder("dec", ("dec",), len(c.hidden), n)
    return e


def convert_vqvae(
    state: dict[str, np.ndarray], config: TextureVAEConfig, source: str, name: str = "state dict"
) -> TextureVAE:
    """A TextureVAE of `config` carrying the weights of a reference VQ-VAE state dict (`name` labels errors)."""
    model = abstract_model(lambda rngs: TextureVAE(config, rngs))
    return apply_entries(model, vqvae_entries(config, source), state, name)
