"""One compiled program per sampling phase: a batch of rows (the seed parts of several shapes, or the parts one
prior of the other parts draws) through every level of the priors, top to bottom, and their decode.

`draw_phase(priors, decoders, cond, groups, ...)` runs, in one jitted call with nothing going through the
host between the steps (traced once per machine and source version when `program_cache` is on):

1. per level n, the row keys: row r of a group (call key k, rows) draws with fold_in(fold_in(k, n), r), or
   fold_in(k, n) itself for a group of one row (as `sampling.sample` treats a batch of one);
2. the level's prior: an image-guided prior (`ImagePrior`) first turns the rows' image inputs into its
   condition (and the blank image's, against which classifier-free guidance of strength `guidance` pushes);
   the top level is conditioned on `cond`, every other level on the map just drawn above it;
3. the decode: each row by its part's TextureVAE (`decoders`: (model, rows) pairs), patches clipped to [-1, 1].
   With one model for every row (a shared TextureVAE, or any seed phase) the decode is part of the program;
   with several it is a program of its own after the levels', so that the levels' program depends only on
   the batch size, not on which parts it holds.

With `timings` the same steps run as one program per level and one for the decode, each timed (the
benchmark's split of a whole shape); they draw the same maps and patches.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import cast

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx
from jax import lax

from tmnet_jax.errors import ShapeError
from tmnet_jax.models.image_prior import ImagePrior
from tmnet_jax.models.pixelsnail import PixelSNAIL
from tmnet_jax.program_cache import run_program
from tmnet_jax.sampling.cached import sample_cached, sample_guided_cached


@dataclass(frozen=True)
class PhaseSpec:
    """What the program runs (static): the prior graphdefs of levels first_level .., whether each is
    image-guided, classifier-free guidance on or off, the batch, and the decoders' graphdefs with the rows
    each decodes (empty: no decode)."""

    priors: tuple
    guided_levels: tuple[bool, ...]
    guided: bool
    first_level: int
    batch: int
    decoders: tuple[tuple[nnx.GraphDef, tuple[int, ...]], ...]


def _level_keys(rows: "RowKeys", level: int):
    """Every row's key at `level` (module docstring, step 1)."""

    def one(key, index, single):
        key = jax.random.fold_in(key, level)
        return lax.select(single, key, jax.random.fold_in(key, index))

    data = cast(jax.Array, rows.data)  # traced inside the program
    return jax.vmap(one)(jax.random.wrap_key_data(data), rows.index, rows.single)


@lru_cache(maxsize=1)
def _default_key_impl():
    """The PRNG implementation of `jax.random.key` (what `wrap_key_data` in the program assumes); made once."""
    return jax.random.key_impl(jax.random.key(0))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class RowKeys:
    """Per row: its group's call key (as key data, (B, 2) uint32), its position in the group and whether the
    group is one row ((B,) each). NumPy arrays: they go into the program without an operation of their own."""

    data: np.ndarray
    index: np.ndarray
    single: np.ndarray

    @classmethod
    def of(cls, groups: list[tuple[jax.Array, int]]) -> "RowKeys":
        impl = _default_key_impl()
        if any(jax.random.key_impl(k) != impl for k, _ in groups):
            raise ShapeError(f"the sampling keys must be {impl} keys (jax.random.key)")
        rows = [(g, r, n == 1) for g, (_, n) in enumerate(groups) for r in range(n)]
        data = np.stack([np.asarray(jax.random.key_data(k)) for k, _ in groups])
        return cls(
            data[np.array([g for g, _, _ in rows], np.int64)],
            np.array([r for _, r, _ in rows], np.int32),
            np.array([s for _, _, s in rows]),
        )


def _draw_level(spec: PhaseSpec, prior, guided_level: bool, cond, images, blank, keys, temperature, guidance):
    uncond = None
    if guided_level:
        if spec.guided:
            uncond = prior.condition(cond, blank)
        cond, prior = prior.condition(cond, images), prior.prior
    if prior.config.cond_is_vector:
        cond = jnp.asarray(cond, jnp.float32)
    if uncond is not None:
        return sample_guided_cached(prior, cond, uncond, keys, temperature, guidance, spec.batch)
    return sample_cached(prior, cond, keys, temperature, spec.batch)


def _program(
    spec: PhaseSpec, prior_states, decoder_states, cond, maps_in, images, blank, row_keys, temperature, guidance
):
    """(the maps of spec's levels, the patches of maps_in + those maps, or None without decoders). The first
    level is conditioned on `cond`, or on maps_in's last map when there is one."""
    maps, above = [], maps_in[-1] if maps_in else cond
    for n, (graphdef, state, guided_level) in enumerate(zip(spec.priors, prior_states, spec.guided_levels)):
        keys = _level_keys(row_keys, spec.first_level + n)
        prior = nnx.merge(graphdef, state)
        above = _draw_level(spec, prior, guided_level, above, images, blank, keys, temperature, guidance)
        maps.append(above)
    every = tuple(maps_in) + tuple(maps)
    patches = None
    for (graphdef, rows), state in zip(spec.decoders, decoder_states):
        index = np.asarray(rows)
        decoded = jnp.clip(nnx.merge(graphdef, state).decode_parts(tuple(m[index] for m in every)), -1.0, 1.0)
        if patches is None:
            patches = jnp.zeros((spec.batch,) + decoded.shape[1:], decoded.dtype)
        patches = patches.at[index].set(decoded)
    return tuple(maps), patches


def _run(priors, decoders, batch: int, guided: bool, first_level: int, cond, maps_in, *args):
    """_program on modules: splits them into the static spec and the states."""
    prior_split = [nnx.split(p) for p in priors]
    decoder_split = [(nnx.split(m), tuple(int(r) for r in rows)) for m, rows in decoders]
    spec = PhaseSpec(
        priors=tuple(g for g, _ in prior_split),
        guided_levels=tuple(isinstance(p, ImagePrior) for p in priors),
        guided=guided,
        first_level=first_level,
        batch=batch,
        decoders=tuple((g, rows) for (g, _), rows in decoder_split),
    )
    states = [s for _, s in prior_split], [s for (_, s), _ in decoder_split]
    return run_program(_program, spec, (*states, cond, maps_in, *args))


def draw_phase(
    priors: list[PixelSNAIL | ImagePrior],
    decoders: Sequence[tuple[nnx.Module, np.ndarray]],
    cond: np.ndarray,
    groups: list[tuple[jax.Array, int]],
    temperature: float,
    images: np.ndarray | None = None,
    blank: np.ndarray | None = None,
    guidance: float = 0.0,
    timings: dict[str, float] | None = None,
    names: tuple[str, ...] = (),
) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """(index maps per level (B, H, W) int32, patches (B, 6, l, l, C) float32 in [-1, 1]) of B rows.

    priors: one per level, coarsest first; decoders: (TextureVAE, row positions) covering every row once;
    cond: the top level's condition (B, cond_dim); groups: (key, rows) per shape, rows adding up to B;
    images: the rows' image inputs for image-guided priors; blank: the blank image input (B, ...), used when
    guidance > 0. timings: if given, the phase runs split (module docstring) and the wall seconds of level n
    are added under names[n], the decode's under "decode_s"."""
    batch = sum(rows for _, rows in groups)
    if len(cond) != batch or sorted(int(r) for _, rows in decoders for r in rows) != list(range(batch)):
        raise ShapeError(f"cond ({len(cond)} rows) and the decoders' rows must cover the key groups' {batch} rows")
    guided = guidance > 0.0 and any(isinstance(p, ImagePrior) for p in priors)
    if guided and blank is None:
        raise ShapeError("classifier-free guidance needs the blank image input")
    cond = np.asarray(cond)
    args = (
        None if images is None else np.asarray(images, np.float32),
        np.asarray(blank, np.float32) if guided else None,
        RowKeys.of(groups),
        np.float32(temperature),
        np.float32(guidance),
    )
    if timings is None and len(decoders) == 1:
        maps, patches = _run(priors, decoders, batch, guided, 0, cond, (), *args)
        return tuple(np.asarray(m) for m in maps), np.asarray(patches)
    if timings is None:  # the decode by several models: a program of its own, so the levels' program
        maps = _run(priors, [], batch, guided, 0, cond, (), *args)[0]  # depends on the batch only
    else:
        maps = []
        for n, prior in enumerate(priors):
            start = time.perf_counter()
            (drawn,), _ = _run([prior], [], batch, guided, n, cond, tuple(maps[-1:]), *args)
            maps.append(jax.block_until_ready(drawn))
            add_time(timings, names[n], start)
    start = time.perf_counter()
    _, patches = _run([], decoders, batch, guided, len(priors), cond, tuple(maps), *args)
    patches = np.asarray(patches)
    add_time(timings, "decode_s", start)
    return tuple(np.asarray(m) for m in maps), patches


def add_time(timings: dict[str, float] | None, name: str, start: float) -> None:
    """Add the wall seconds since `start` (time.perf_counter) to timings[name] (None: nothing)."""
    if timings is not None:
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - start
