"""Cached PixelSNAIL generation: one raster position per step (see the package docstring).

The step functions mirror `tmnet_jax.models.pixelsnail` layer by layer, but on one
position (B, C) and with precomputed weights: `freeze` evaluates every weight
norm once, `condition` runs everything that depends only on the condition once,
`init_cache` allocates the per-layer caches, and `step` computes the logits at
position p from the codes at positions < p, updating the caches.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
from jax import lax
from flax import nnx

from tmnet_jax.models.pixelsnail import GatedResBlock, PixelSNAIL, WNConv, background_at, glu_residual


def _point(conv: WNConv):
    """(in, out) matrix and bias (or None) of a 1x1 conv."""
    return conv.kernel()[0, 0], conv.bias()


def _block_weights(block: GatedResBlock) -> dict:
    full = block.kernel_size > 1
    w = {
        "conv1": (block.conv1.kernel(), block.conv1.bias()) if full else _point(block.conv1),
        "conv2": (block.conv2.kernel(), block.conv2.bias()) if full else _point(block.conv2),
    }
    if block.aux_conv is not None:
        w["aux"] = _point(block.aux_conv)
    if block.cond_conv is not None:
        w["cond"] = _point(block.cond_conv)[0]
    return w


def freeze(model: PixelSNAIL) -> dict:
    """Every normalised kernel and bias of the model, computed once before the loop."""
    blocks = []
    for blk in model.blocks:
        w = {"res": [_block_weights(r) for r in blk.res]}
        if blk.attention:
            w.update(key=_block_weights(blk.key_res), query=_block_weights(blk.query_res),
                     out_res=_block_weights(blk.out_res),
                     q=_point(blk.attn.query), k=_point(blk.attn.key), v=_point(blk.attn.value))
        else:
            w["out"] = _point(blk.out)
        blocks.append(w)
    return {
        "horizontal": (model.horizontal.kernel(), model.horizontal.bias()),
        "vertical": (model.vertical.kernel(), model.vertical.bias()),
        "blocks": blocks,
        "out_res": [_block_weights(r) for r in model.out_res],
        "out": _point(model.out),
    }


def condition(model: PixelSNAIL, cond):
    """What depends only on the condition: None, (B, C) for a vector, (B, Ht, Wt, C) for a
    top map (read at (i // 2, j // 2): the nearest 2x upsampling)."""
    feats = model.cond_features(cond, deterministic=True)
    if model.config.cond_kind == "vector":
        return feats[:, 0, 0]
    return feats


def init_cache(model: PixelSNAIL, batch: int) -> dict:
    """Zeroed caches: per causal residual block, rings of the last k rows of each conv's
    input (column-padded by k // 2); per attention block, keys and values of all positions."""
    c = model.config
    k, pad = c.kernel_size, c.kernel_size // 2
    wp = c.width + 2 * pad
    blocks = []
    for blk in model.blocks:
        rings = [(jnp.zeros((batch, k, wp, c.channel)), jnp.zeros((batch, k, wp, c.res_channel))) for _ in blk.res]
        entry = {"rings": rings}
        if blk.attention:
            n = c.height * c.width
            entry["keys"] = jnp.zeros((batch, n, c.channel // 2))
            entry["values"] = jnp.zeros((batch, n, c.channel // 2))
        blocks.append(entry)
    return {"blocks": blocks}


def pad_codes(model: PixelSNAIL, codes):
    """The code buffer the input layer reads: (B, H, W) -> (B, H + k//2, W + 2 (k//2)),
    -1 (no code) in the padding above, left and right."""
    pad = model.config.kernel_size // 2
    return jnp.pad(jnp.asarray(codes, jnp.int32), ((0, 0), (pad, 0), (pad, pad)), constant_values=-1)


def _linear(wb, x):
    w, b = wb
    y = x @ w
    return y if b is None else y + b


def _gather_conv(w, window):
    """A conv on one-hot codes as a gather: kernel (kh, kw, K, C), codes (B, kh, kw) (-1 = none) -> (B, C)."""
    kh, kw = window.shape[1:]
    rows = w[jnp.arange(kh)[:, None], jnp.arange(kw)[None, :], jnp.maximum(window, 0)]  # (B, kh, kw, C)
    return jnp.sum(rows * (window >= 0)[..., None], axis=(1, 2))


def _input_step(w: dict, padded, i, j, k: int):
    """The input layer at (i, j) from the padded code buffer; zero, without bias, where the
    reference's shift brings in padding (row 0 of `horizontal`, column 0 of `vertical`)."""
    batch, half = padded.shape[0], k // 2
    (wh, bh), (wv, bv) = w["horizontal"], w["vertical"]
    above = lax.dynamic_slice(padded, (0, i, j), (batch, half, k))  # rows i-k//2..i-1, cols j-k//2..j+k//2
    left = lax.dynamic_slice(padded, (0, i, j), (batch, half + 1, half))  # rows i-k//2..i, cols j-k//2..j-1
    return _gather_conv(wh, above) + bh * (i > 0) + _gather_conv(wv, left) + bv * (j > 0)


def _ring_conv(ring, x, wb, i, j, k: int):
    """Write x (B, C) at (i, j) of a ring of the last k rows, then the causal conv output at
    (i, j). Row i's slot still holds row i - k to the right of j: the masked kernel row
    (zero from the centre on) never reads it."""
    w, b = wb
    ring = lax.dynamic_update_slice(ring, x[:, None, None, :], (0, i % k, j + k // 2, 0))
    window = lax.dynamic_slice(ring, (0, 0, j, 0), (ring.shape[0], k, k, ring.shape[-1]))
    window = window[:, (i + 1 + jnp.arange(k)) % k]  # slots -> rows i-k+1..i
    return jnp.einsum("bhwc,hwco->bo", window, w) + b, ring


def _causal_block(w: dict, rings, x, cond, i, j, k: int, inplace_elu: bool):
    """A causal gated residual block at (i, j): x (B, C) -> (B, C), updated rings."""
    r1, r2 = rings
    e = jax.nn.elu(x)
    h, r1 = _ring_conv(r1, e, w["conv1"], i, j, k)
    h, r2 = _ring_conv(r2, jax.nn.elu(h), w["conv2"], i, j, k)
    if cond is not None:
        h = h + cond @ w["cond"]
    return glu_residual(e if inplace_elu else x, h), (r1, r2)


def _point_block(w: dict, x, aux=None, inplace_elu: bool = False):
    """A 1x1 gated residual block at one position."""
    e = jax.nn.elu(x)
    h = _linear(w["conv1"], e)
    if aux is not None:
        h = h + _linear(w["aux"], jax.nn.elu(aux))
    h = _linear(w["conv2"], jax.nn.elu(h))
    return glu_residual(e if inplace_elu else x, h)


def _attention(w: dict, keys, values, query, key, p, n_head: int):
    """Store position p's key and value, attend from its query to positions < p."""
    batch, n, width = keys.shape
    keys = lax.dynamic_update_slice(keys, _linear(w["k"], key)[:, None], (0, p, 0))
    values = lax.dynamic_update_slice(values, _linear(w["v"], key)[:, None], (0, p, 0))
    dh = width // n_head
    q = _linear(w["q"], query).reshape(batch, n_head, dh)
    scores = jnp.einsum("bhd,bnhd->bhn", q, keys.reshape(batch, n, n_head, dh)) / math.sqrt(dh)
    attn = jax.nn.softmax(jnp.where(jnp.arange(n) < p, scores, -1e9), axis=-1) * (p > 0)
    out = jnp.einsum("bhn,bnhd->bhd", attn, values.reshape(batch, n, n_head, dh))
    return out.reshape(batch, width), keys, values


def step(model: PixelSNAIL, w: dict, feats, cache: dict, padded, p):
    """Logits (B, n_codes) at raster position p from the codes at positions < p in
    `padded` (see `pad_codes`); returns them and the updated cache. `model` supplies
    only the structure; weights come from `freeze`, features from `condition`."""
    c = model.config
    k = c.kernel_size
    i, j = p // c.width, p % c.width
    batch = padded.shape[0]
    out = _input_step(w, padded, i, j, k)
    if c.cond_kind == "top_map":
        cond = feats[:, i // 2, j // 2]
    else:
        cond = feats  # (B, C) or None
    bi, bj = background_at(i, j, c.height, c.width)
    bg = jnp.broadcast_to(jnp.stack([bi, bj]), (batch, 2))
    new_blocks = []
    for blk, bw, bc in zip(model.blocks, w["blocks"], cache["blocks"]):
        x = out
        rings = []
        for rw, ring in zip(bw["res"], bc["rings"]):
            out, ring = _causal_block(rw, ring, out, cond, i, j, k, c.torch_inplace_elu)
            rings.append(ring)
        entry = {"rings": rings}
        if blk.attention:
            x_key = jax.nn.elu(x) if blk.elu_key_input else x
            key = _point_block(bw["key"], jnp.concatenate([x_key, out, bg], -1), inplace_elu=c.torch_inplace_elu)
            query = _point_block(bw["query"], jnp.concatenate([out, bg], -1), inplace_elu=c.torch_inplace_elu)
            attn, entry["keys"], entry["values"] = _attention(bw, bc["keys"], bc["values"], query, key, p, c.n_head)
            out = _point_block(bw["out_res"], out, aux=attn, inplace_elu=c.torch_inplace_elu)
        else:
            out = _linear(bw["out"], jnp.concatenate([out, bg], -1))
        new_blocks.append(entry)
    for rw in w["out_res"]:
        out = _point_block(rw, out, inplace_elu=c.torch_inplace_elu)
    return _linear(w["out"], jax.nn.elu(out)), {"blocks": new_blocks}


def _merged(graphdef, state) -> PixelSNAIL:
    return nnx.merge(graphdef, state)


@partial(jax.jit, static_argnums=0)
def _teacher_forced(graphdef, state, codes, cond):
    model = _merged(graphdef, state)
    c = model.config
    w, feats = freeze(model), condition(model, cond)
    padded = pad_codes(model, codes)

    def body(cache, p):
        logits, cache = step(model, w, feats, cache, padded, p)
        return cache, logits

    _, logits = lax.scan(body, init_cache(model, codes.shape[0]), jnp.arange(c.height * c.width))
    return jnp.moveaxis(logits, 0, 1).reshape(codes.shape + (c.n_codes,))


def teacher_forced_logits(model: PixelSNAIL, codes, cond=None):
    """Logits (B, H, W, n_codes) of a given map through the cached step functions, one
    position at a time: equal (to float rounding) to `model(codes, cond)`."""
    model.check_cond(cond, batch=codes.shape[0])
    graphdef, state = nnx.split(model)
    return _teacher_forced(graphdef, state, jnp.asarray(codes, jnp.int32), cond)


def sample_cached(model: PixelSNAIL, cond, key, temperature, batch: int):
    """Draw (batch, H, W) int32 maps; call inside jit (see `tmnet_jax.sampling.sample`)."""
    c = model.config
    half = c.kernel_size // 2
    w, feats = freeze(model), condition(model, cond)
    padded = jnp.full((batch, c.height + half, c.width + 2 * half), -1, jnp.int32)

    def body(p, carry):
        padded, cache = carry
        logits, cache = step(model, w, feats, cache, padded, p)
        code = jax.random.categorical(jax.random.fold_in(key, p), logits / temperature, axis=-1)
        at = (0, p // c.width + half, p % c.width + half)
        padded = lax.dynamic_update_slice(padded, code.astype(jnp.int32)[:, None, None], at)
        return padded, cache

    padded, _ = lax.fori_loop(0, c.height * c.width, body, (padded, init_cache(model, batch)))
    return padded[:, half:, half : half + c.width]
