"""Loaders for the training stages: part features, structure codes (with part latents),
texture patches (the sources of the encoded index maps are `tmnet_jax.runs.sources`).

Each source is map-style and reads one example from disk when asked (nothing
holds the data set in memory). A `Loader` streams this host's share of the
examples (`index % process_count == process_index`) in a seeded shuffle that
changes every epoch, in batches; its state (`{"next_index": ...}`, JSON) is
saved with checkpoints and restored to continue exactly where it stopped.
`to_global` turns the per-host batches into arrays sharded over a device
mesh's data axis with `jax.make_array_from_process_local_data`.

Built on grain's MapDataset (shuffle, repeat, batch, checkpointable iterators).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from tmnet_jax.data.dataset import Dataset, DatasetError
from tmnet_jax.fileio import NPZ_LOCK
from tmnet_jax.geometry.box import atlas_to_patches, texels_to_unit


class Source(Protocol):
    """A map-style source: len() examples, each a dict of NumPy arrays."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> dict[str, np.ndarray]: ...


def _part_items(dataset: Dataset, split: str, parts: list[str] | None) -> list[tuple[str, int]]:
    """(shape, part index) of every present part of the split's shapes, optionally only `parts`."""
    wanted = None if parts is None else {dataset.parts.index(p) for p in parts}
    items = []
    for shape in dataset.split(split):
        exists = dataset.geometry(shape)["exists"]
        items += [(shape, int(i)) for i in np.flatnonzero(exists) if wanted is None or i in wanted]
    return items


class PartFeatureSource:
    """Normalised ACAP features of single parts: {"features": (N, 9) float32 in [-0.95, 0.95], "part": () int32}.

    parts: restrict to these part names (one PartVAE per part: e.g. ["seat"]).
    """

    def __init__(self, dataset: Dataset, split: str = "train", parts: list[str] | None = None):
        self.dataset, self.items = dataset, _part_items(dataset, split, parts)
        self.normalizer = dataset.normalizer

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        shape, part = self.items[index]
        features = self.dataset.geometry(shape)["features"][part]
        return {"features": self.normalizer.normalize(features).astype(np.float32), "part": np.int32(part)}


class StructureSource:
    """Whole shapes for the SP-VAE: {"structure": (n, 2n+9) float32, "exists": (n,) float32}
    and, with `latents`, {"latents": (n, d) float32} (zeros for absent parts).

    latents: a .npz file mapping shape name -> (n, d) part latents (what the
    PartVAE stage writes), opened lazily (np.load reads one array per access).
    """

    def __init__(self, dataset: Dataset, split: str = "train", latents: str | Path | None = None):
        self.dataset, self.shapes = dataset, dataset.split(split)
        self._latents = np.load(Path(latents), allow_pickle=False) if latents is not None else None
        if self._latents is not None:
            missing = [s for s in self.shapes if s not in self._latents.files]
            if missing:
                raise DatasetError(f"{latents}: no part latents for {len(missing)} shapes, e.g. {missing[0]!r}")

    def __len__(self) -> int:
        return len(self.shapes)

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        shape = self.shapes[index]
        g = self.dataset.geometry(shape)
        out = {"structure": g["structure"].astype(np.float32), "exists": g["exists"].astype(np.float32)}
        if self._latents is not None:
            with NPZ_LOCK:  # reads (and parses) the array's header now
                latents = self._latents[shape]
            out["latents"] = latents.astype(np.float32) * out["exists"][:, None]
        return out


class TexturePatchSource:
    """The six patches of one part's atlas: {"patches": (6, l, l, C) float32 in [-1, 1] (C = the data set's
    channels: 4 RGBA, 3 RGB), "part": () int32}."""

    def __init__(self, dataset: Dataset, split: str = "train", parts: list[str] | None = None):
        self.dataset, self.items = dataset, _part_items(dataset, split, parts)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        shape, part = self.items[index]
        atlas = self.dataset.atlas(shape, self.dataset.parts[part])
        return {"patches": texels_to_unit(atlas_to_patches(atlas)), "part": np.int32(part)}


@dataclass(frozen=True)
class LoaderConfig:
    """How batches are drawn.

    batch_size: global batch size (all hosts together; divisible by the process count).
    seed: shuffle seed (the order differs every epoch, deterministically).
    shuffle: False keeps the data set order (evaluation).
    """

    batch_size: int
    seed: int = 0
    shuffle: bool = True


class Loader:
    """An endless, resumable stream of this host's batches (dicts of (local_batch, ...) arrays)."""

    def __init__(
        self, source: Source, config: LoaderConfig, process_index: int | None = None, process_count: int | None = None
    ):
        import grain

        if process_index is None or process_count is None:
            import jax

            process_index, process_count = jax.process_index(), jax.process_count()
        if config.batch_size % process_count:
            raise DatasetError(f"batch size {config.batch_size} is not divisible by the {process_count} processes")
        if len(source) < process_count:
            raise DatasetError(f"{len(source)} examples cannot be shared by {process_count} processes")
        self.source, self.config = source, config
        self.local_batch = config.batch_size // process_count
        host = grain.MapDataset.source(source)[process_index::process_count]
        self.examples_per_epoch = len(host)
        if config.shuffle:
            host = host.shuffle(seed=config.seed)
        self._dataset = host.repeat().batch(self.local_batch, drop_remainder=True)
        self._iterator = iter(self._dataset.to_iter_dataset())
        self._next = 0

    def __iter__(self) -> "Loader":
        return self

    def __next__(self) -> dict[str, np.ndarray]:
        batch = next(self._iterator)
        self._next += 1
        return batch

    @property
    def position(self) -> int:
        """Batches drawn so far (since the start of training)."""
        return self._next

    @property
    def epoch(self) -> float:
        """Epochs of this host's examples drawn so far (fractional)."""
        return self._next * self.local_batch / self.examples_per_epoch

    def state(self) -> dict[str, Any]:
        """JSON-serialisable state for checkpoints."""
        return {"next_index": self._next, "seed": self.config.seed, "batch_size": self.config.batch_size}

    def restore(self, state: dict[str, Any]) -> None:
        """Continue exactly after the batch at which `state` was taken."""
        if state.get("seed") != self.config.seed or state.get("batch_size") != self.config.batch_size:
            raise DatasetError(
                f"loader state {state} does not match seed {self.config.seed} / batch size {self.config.batch_size}"
            )
        self._iterator = iter(self._dataset.to_iter_dataset())
        self._iterator.set_state({"next_index": int(state["next_index"])})
        self._next = int(state["next_index"])


def to_global(batch: dict[str, np.ndarray], sharding) -> dict[str, Any]:
    """Per-host batch -> global jax.Arrays laid out by `sharding` (e.g. NamedSharding(mesh, P("data")))."""
    import jax

    return {k: jax.make_array_from_process_local_data(sharding, np.asarray(v)) for k, v in batch.items()}
