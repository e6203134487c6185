"""Cached PixelSNAIL generation: a loop over rows around a loop over columns, one raster
position per inner step (see the package docstring).

The step functions mirror `tmnet_jax.models.pixelsnail` layer by layer, but on one
position (B, C) and with precomputed weights: `freeze` evaluates every weight
norm once, `condition` runs everything that depends only on the condition once,
`init_cache` allocates the per-layer caches, `row_start` computes every causal
conv's rows-above part for a whole row, `step` computes the logits at position
(i, j) from the codes at earlier positions, updating the per-position caches, and
`row_end` shifts the finished row into the rows-above buffers; `generate` runs the
loops for both the sampler and `teacher_forced_logits`.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any, cast

import jax
import jax.numpy as jnp
from flax import nnx
from jax import lax

from tmnet_jax.models.pixelsnail import GatedResBlock, PixelSNAIL, WNConv, background_at, glu_residual
from tmnet_jax.sampling.draws import draw, row_keys


def _point(conv: WNConv):
    """(in, out) matrix and bias (or None) of a 1x1 conv."""
    return conv.kernel()[0, 0], conv.bias()


def _causal_conv_weights(conv: WNConv) -> dict:
    """A masked k x k conv split for the row loop: "above", its k - 1 full kernel rows as one
    ((k - 1) in, k out) matrix (rows (kernel row, in channel), columns (kernel column, out
    channel)), applied once per raster row (`_above_conv`); "cur", the last kernel row's left
    half as a (k // 2 in, out) matrix, the only part applied per position (the rest of the
    last row is masked to zero); "b", the bias; "above_t", "above" transposed, for small
    batches (`SMALL_ROWS`; XLA keeps only the one a batch size uses)."""
    kernel = conv.kernel()
    k, c_in, c_out = kernel.shape[0], kernel.shape[2], kernel.shape[3]
    above = jnp.transpose(kernel[: k - 1], (0, 2, 1, 3)).reshape((k - 1) * c_in, k * c_out)
    return {
        "above": above,
        "above_t": above.T,
        "cur": kernel[k - 1, : k // 2].reshape((k // 2) * c_in, c_out),
        "b": conv.bias(),
    }


def _block_weights(block: GatedResBlock) -> dict:
    if block.kernel_size > 1:
        w = {"conv1": _causal_conv_weights(block.conv1), "conv2": _causal_conv_weights(block.conv2)}
    else:
        w = {"conv1": _point(block.conv1), "conv2": _point(block.conv2)}
    if block.aux_conv is not None:
        w["aux"] = _point(block.aux_conv)
    if block.cond_conv is not None:
        w["cond"] = _point(block.cond_conv)[0]
    return w


def freeze(model: PixelSNAIL) -> dict:
    """Every normalised kernel and bias of the model, computed once before the loop, in the
    config's compute dtype."""
    blocks = []
    for blk in model.blocks:
        w: dict[str, Any] = {"res": [_block_weights(r) for r in blk.res]}
        if blk.attention:
            w.update(
                key=_block_weights(blk.key_res),
                query=_block_weights(blk.query_res),
                out_res=_block_weights(blk.out_res),
                q=_point(blk.attn.query),
                k=_point(blk.attn.key),
                v=_point(blk.attn.value),
            )
        else:
            w["out"] = _point(blk.out)
        blocks.append(w)
    frozen = {
        "horizontal": (model.horizontal.kernel(), model.horizontal.bias()),
        "vertical": (model.vertical.kernel(), model.vertical.bias()),
        "blocks": blocks,
        "out_res": [_block_weights(r) for r in model.out_res],
        "out": _point(model.out),
    }
    return jax.tree.map(lambda a: a.astype(model.config.dtype), frozen)


def condition(model: PixelSNAIL, cond):
    """What depends only on the condition: None, (B, C) for a vector, (B, Ht, Wt, C) for a
    top map (read at (i // 2, j // 2): the nearest 2x upsampling)."""
    feats = model.cond_features(cond, deterministic=True)
    if model.config.cond_kind == "vector":
        return feats[:, 0, 0]
    return feats


def init_cache(model: PixelSNAIL, batch: int) -> dict:
    """Zeroed caches. Per causal conv (two per residual block, nested [block][res] as pairs):
    "above", the conv's input on the k - 1 rows above the current one, (B, W + 2 (k//2), k - 1, C)
    (zero rows above the map, zero padding columns), read once per row; "rows", its input on the
    current row, (B, W + 2 (k//2), C), written and read per position. Per attention block
    ("attn", () for blocks without): keys and values of all positions, (B, n_head, N, dh)."""
    c = model.config
    k, pad = c.kernel_size, c.kernel_size // 2
    wp = c.width + 2 * pad
    zeros = partial(jnp.zeros, dtype=c.dtype)
    above, rows = [], []
    attn: list[tuple[jax.Array, ...]] = []
    for blk in model.blocks:
        above.append(
            [(zeros((batch, wp, k - 1, c.channel)), zeros((batch, wp, k - 1, c.res_channel))) for _ in blk.res]
        )
        rows.append([(zeros((batch, wp, c.channel)), zeros((batch, wp, c.res_channel))) for _ in blk.res])
        if blk.attention:
            n, dh = c.height * c.width, (c.channel // 2) // c.n_head
            attn.append((zeros((batch, c.n_head, n, dh)), zeros((batch, c.n_head, n, dh))))
        else:
            attn.append(())
    return {"above": above, "rows": rows, "attn": attn}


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


# Up to this many matmul rows (batch x padded columns) the rows-above part is computed transposed,
# (k out, rows C) x (rows C, B (W + k - 1)): XLA's CPU matmul with few rows is up to 1.5x slower
# than the same product with them as columns (measured at 36 rows, 1024 x 2560 weights).
SMALL_ROWS = 128


def _above_conv(above, cw: dict, width: int, rows: int):
    """The k - 1 kernel rows above of a causal conv for a whole raster row, plus the bias:
    above (B, W + 2 (k//2), k - 1, C) -> (B, W, out). One (B (W + 2 (k//2)), rows C) x
    (rows C, k out) matmul on the buffer as it lies (no im2col copy; the weights are read
    once per row, not once per position), then output column j sums kernel column d's result
    at padded column j + d. Only the last `rows` buffer rows enter (the others, above the
    map, are zero: rows = min(i, k - 1) at row i)."""
    batch, wp, kr, ch = above.shape
    k = wp - width + 1
    if rows == 0:
        out = jnp.zeros((batch, width, cw["above"].shape[1] // k), above.dtype)
    else:
        a = above[:, :, kr - rows :].reshape(batch * wp, rows * ch)
        if batch * wp <= SMALL_ROWS:
            y = (cw["above_t"][:, (kr - rows) * ch :] @ a.T).reshape(k, -1, batch, wp)
            out = jnp.transpose(sum(y[d, :, :, d : d + width] for d in range(k)), (1, 2, 0))
        else:
            y = (a @ cw["above"][(kr - rows) * ch :]).reshape(batch, wp, k, -1)
            out = cast(jax.Array, sum(y[:, d : d + width, d] for d in range(k)))
    return out if cw["b"] is None else out + cw["b"]


def row_start(w: dict, above, width: int, i, cond_row=None) -> list:
    """Per causal conv (nested as `above`), its rows-above part for the whole current row i
    (B, W, out); the second conv's part also holds the condition's projection, so that no
    per-position step reads the condition weights. cond_row: None, (B, C) (a vector) or
    (B, W // 2, C) (row i // 2 of a half-grid condition, repeated 2x along the columns here).
    Rows 0 .. k - 2 skip the buffer rows above the map (a lax.switch over the number of rows
    inside it)."""
    kr = above[0][0][0].shape[2] if above and above[0] else 0

    def part(rows):
        return lambda above: [
            [
                tuple(_above_conv(a, rw[name], width, rows) for a, name in zip(pair, ("conv1", "conv2")))
                for rw, pair in zip(bw["res"], bab)
            ]
            for bw, bab in zip(w["blocks"], above)
        ]

    pre = part(0)(above) if kr == 0 else lax.switch(jnp.minimum(i, kr), [part(rows) for rows in range(kr + 1)], above)
    if cond_row is None:
        return pre
    if cond_row.ndim == 3:
        cond_row = jnp.repeat(cond_row, 2, axis=1)  # (B, W, C)
    else:
        cond_row = cond_row[:, None]  # (B, 1, C)
    return [
        [(p1, p2 + cond_row @ rw["cond"]) for rw, (p1, p2) in zip(bw["res"], bpre)]
        for bw, bpre in zip(w["blocks"], pre)
    ]


def row_end(above, rows):
    """Shift the finished row into the rows-above buffers (the oldest row drops out)."""
    return jax.tree.map(lambda a, r: jnp.concatenate([a[:, :, 1:], r[:, :, None]], axis=2), above, rows)


def _row_conv(row, x, cw: dict, pre, j, k: int):
    """A causal conv at column j of the current row: its rows-above part `pre` (B, W, out)
    (from `row_start`) at j, plus the last kernel row's left half on the inputs at columns
    j - k//2 .. j - 1 of the row buffer; then x (B, C), the conv's input at j, is written."""
    batch, _, ch = row.shape
    half = k // 2
    # Write first, then read the (untouched) columns left of j from the written buffer: the
    # read depends on the write, so XLA updates the carried buffer in place, no copy per step.
    row = lax.dynamic_update_slice(row, x[:, None], (0, j + half, 0))
    left = lax.dynamic_slice(row, (0, j, 0), (batch, half, ch))  # padded columns j..j+half-1
    y = lax.dynamic_index_in_dim(pre, j, axis=1, keepdims=False) + left.reshape(batch, half * ch) @ cw["cur"]
    return y, row


def _causal_block(w: dict, rows, pre, x, j, k: int, inplace_elu: bool):
    """A causal gated residual block at column j of the current row: x (B, C) -> (B, C), updated rows
    (the condition's projection is in `pre`, see `row_start`)."""
    (r1, r2), (p1, p2) = rows, pre
    e = jax.nn.elu(x)
    h, r1 = _row_conv(r1, e, w["conv1"], p1, j, k)
    h, r2 = _row_conv(r2, jax.nn.elu(h), w["conv2"], p2, j, k)
    return glu_residual(e if inplace_elu else x, h), (r1, r2)


def _point_block(w: dict, x, aux=None, inplace_elu: bool = False):
    """A 1x1 gated residual block at one position."""
    e = jax.nn.elu(x)
    h = _linear(w["conv1"], e)
    if aux is not None:
        h = h + _linear(w["aux"], jax.nn.elu(aux))
    h = _linear(w["conv2"], jax.nn.elu(h))
    return glu_residual(e if inplace_elu else x, h)


def _key_chunk(n: int, width: int) -> int:
    """Positions per attention chunk: whole rows dividing the n = H W positions, about n / 8."""
    rows = n // width
    per_chunk = max(1, rows // 8)
    while rows % per_chunk:
        per_chunk -= 1
    return width * per_chunk


def _attention(w: dict, keys, values, query, key, p, n_head: int, chunk: int):
    """Store position p's key and value, attend from its query to positions < p.
    keys, values: (B, n_head, N, dh), N a multiple of `chunk`. Only the chunks holding positions
    < p are read (a loop over chunks with a running softmax, as flash attention), so the reads
    grow with p as the causal work does instead of costing all N keys at every step."""
    batch, _, n, dh = keys.shape
    keys = lax.dynamic_update_slice(keys, _linear(w["k"], key).reshape(batch, n_head, 1, dh), (0, 0, p, 0))
    values = lax.dynamic_update_slice(values, _linear(w["v"], key).reshape(batch, n_head, 1, dh), (0, 0, p, 0))
    q = _linear(w["q"], query).reshape(batch, n_head, dh) / math.sqrt(dh)

    def chunk_body(c, carry):
        top, total, acc = carry  # running max, softmax denominator, weighted values
        start = c * chunk
        k_c = lax.dynamic_slice_in_dim(keys, start, chunk, axis=2)
        v_c = lax.dynamic_slice_in_dim(values, start, chunk, axis=2)
        scores = jnp.einsum("bhd,bhnd->bhn", q, k_c)
        scores = jnp.where(start + jnp.arange(chunk) < p, scores, -jnp.inf)
        new_top = jnp.maximum(top, scores.max(-1))
        e = jnp.exp(scores - new_top[..., None])
        scale = jnp.exp(top - new_top)
        return new_top, total * scale + e.sum(-1), acc * scale[..., None] + jnp.einsum("bhn,bhnd->bhd", e, v_c)

    init = (jnp.full((batch, n_head), -1e30), jnp.zeros((batch, n_head)), jnp.zeros((batch, n_head, dh)))
    _, total, acc = lax.fori_loop(0, (jnp.maximum(p, 1) - 1) // chunk + 1, chunk_body, init)
    out = acc / jnp.maximum(total, 1e-30)[..., None] * (p > 0)
    return out.reshape(batch, n_head * dh).astype(keys.dtype), keys, values


def step(model: PixelSNAIL, w: dict, pre, rows, attn, padded, i, j):
    """Logits (B, n_codes) at position (i, j) from the codes at earlier positions in `padded`
    (see `pad_codes`), the rows-above parts `pre` of row i (`row_start`, the condition included)
    and the per-position caches `rows` and `attn` (see `init_cache`), which it returns updated.
    `model` supplies only the structure; weights come from `freeze`."""
    c = model.config
    k = c.kernel_size
    p = i * c.width + j
    batch = padded.shape[0]
    out = _input_step(w, padded, i, j, k)
    chunk = _key_chunk(c.height * c.width, c.width)
    bi, bj = background_at(i, j, c.height, c.width)
    bg = jnp.broadcast_to(jnp.stack([bi, bj]).astype(c.dtype), (batch, 2))
    new_rows: list[list] = []
    new_attn: list[tuple] = []
    for blk, bw, bpre, brows, battn in zip(model.blocks, w["blocks"], pre, rows, attn):
        x = out
        block_rows = []
        for rw, rpre, rrows in zip(bw["res"], bpre, brows):
            out, rrows = _causal_block(rw, rrows, rpre, out, j, k, c.torch_inplace_elu)
            block_rows.append(rrows)
        new_rows.append(block_rows)
        if blk.attention:
            x_key = jax.nn.elu(x) if blk.elu_key_input else x
            key = _point_block(bw["key"], jnp.concatenate([x_key, out, bg], -1), inplace_elu=c.torch_inplace_elu)
            query = _point_block(bw["query"], jnp.concatenate([out, bg], -1), inplace_elu=c.torch_inplace_elu)
            keys, values = battn
            a, keys, values = _attention(bw, keys, values, query, key, p, c.n_head, chunk)
            new_attn.append((keys, values))
            out = _point_block(bw["out_res"], out, aux=a, inplace_elu=c.torch_inplace_elu)
        else:
            new_attn.append(())
            out = _linear(bw["out"], jnp.concatenate([out, bg], -1))
    for rw in w["out_res"]:
        out = _point_block(rw, out, inplace_elu=c.torch_inplace_elu)
    return _linear(w["out"], jax.nn.elu(out)).astype(jnp.float32), new_rows, new_attn


def generate(model: PixelSNAIL, w: dict, feats, padded, emit, extra):
    """The raster loop both the sampler and `teacher_forced_logits` run: a fori_loop over rows
    (`row_start`: the rows-above parts of every causal conv for the whole row; `row_end`: shift
    the row into the rows-above buffers) around a fori_loop over columns (`step`).
    emit(p, logits, padded, extra) -> (padded, extra) consumes position p's logits (drawing a
    code into `padded`, or storing them). Returns the final (padded, extra)."""
    c = model.config
    cache = init_cache(model, padded.shape[0])

    def row_body(i, carry):
        above, rows, attn, padded, extra = carry
        cond_row = feats[:, i // 2] if c.cond_on_half_grid else feats
        pre = row_start(w, above, c.width, i, cond_row)

        def col_body(j, carry):
            rows, attn, padded, extra = carry
            logits, rows, attn = step(model, w, pre, rows, attn, padded, i, j)
            padded, extra = emit(i * c.width + j, logits, padded, extra)
            return rows, attn, padded, extra

        rows, attn, padded, extra = lax.fori_loop(0, c.width, col_body, (rows, attn, padded, extra))
        return row_end(above, rows), rows, attn, padded, extra

    carry = (cache["above"], cache["rows"], cache["attn"], padded, extra)
    _, _, _, padded, extra = lax.fori_loop(0, c.height, row_body, carry)
    return padded, extra


def _merged(graphdef, state) -> PixelSNAIL:
    return nnx.merge(graphdef, state)


@partial(jax.jit, static_argnums=0)
def _teacher_forced(graphdef, state, codes, cond):
    model = _merged(graphdef, state)
    c = model.config
    w, feats = freeze(model), condition(model, cond)

    def store(p, logits, padded, out):
        return padded, lax.dynamic_update_slice(out, logits[:, None], (0, p, 0))

    out = jnp.zeros((codes.shape[0], c.height * c.width, c.n_codes))
    _, logits = generate(model, w, feats, pad_codes(model, codes), store, out)
    return logits.reshape(codes.shape + (c.n_codes,))


def teacher_forced_logits(model: PixelSNAIL, codes, cond=None):
    """Logits (B, H, W, n_codes) of a given map through the cached step functions, one
    position at a time: equal (to float rounding) to `model(codes, cond)`."""
    model.check_cond(cond, batch=codes.shape[0])
    graphdef, state = nnx.split(model)
    return _teacher_forced(graphdef, state, jnp.asarray(codes, jnp.int32), cond)


def sample_cached(model: PixelSNAIL, cond, key, temperature, batch: int):
    """Draw (batch, H, W) int32 maps (key: one, or one per row); call inside jit (see
    `tmnet_jax.sampling.prior.sample`)."""
    c = model.config
    half = c.kernel_size // 2
    w, feats = freeze(model), condition(model, cond)
    padded = jnp.full((batch, c.height + half, c.width + 2 * half), -1, jnp.int32)

    keys = row_keys(key, batch)

    def emit(p, logits, padded, extra):
        at = (0, p // c.width + half, p % c.width + half)
        return lax.dynamic_update_slice(padded, draw(keys, p, logits, temperature)[:, None, None], at), extra

    padded, _ = generate(model, w, feats, padded, emit, ())
    return padded[:, half:, half : half + c.width]


def sample_guided_cached(model: PixelSNAIL, cond, uncond, key, temperature, scale, batch: int):
    """Classifier-free guidance (Ho & Salimans 2022): draw (batch, H, W) int32 maps from the logits
    l_c + scale (l_c - l_u) of the prior under `cond` (l_c) and under `uncond` (l_u), both (batch, C), one
    batch of 2 batch rows sharing the drawn codes; the same Gumbel noise as `sample_cached`, so scale = 0
    draws its maps. Call inside jit."""
    c = model.config
    half = c.kernel_size // 2
    w, feats = freeze(model), condition(model, jnp.concatenate([cond, uncond]))
    padded = jnp.full((2 * batch, c.height + half, c.width + 2 * half), -1, jnp.int32)

    keys = row_keys(key, batch)

    def emit(p, logits, padded, extra):
        guided, plain = logits[:batch], logits[batch:]
        code = draw(keys, p, guided + scale * (guided - plain), temperature)
        at = (0, p // c.width + half, p % c.width + half)
        return lax.dynamic_update_slice(padded, jnp.concatenate([code, code])[:, None, None], at), extra

    padded, _ = generate(model, w, feats, padded, emit, ())
    return padded[:batch, half:, half : half + c.width]
