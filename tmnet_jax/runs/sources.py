"""Map-style sources over a run's encoded index maps (RUN/encoded, `tmnet_jax.runs.encoded`):
what the PixelSNAIL priors train on and are evaluated on.

- `IndexMapSource`: the top and bottom maps of single parts;
- `PriorSource`: the examples of one prior, maps plus their conditions
  (`tmnet_jax.data.conditions`), with the geometry from RUN/part_vae/latents.npz
  or the data set;
- `ImagePriorSource`: the examples of an image-guided top prior, each with a guide view's part crop;
- `prior_sources`: the train and held-out sources of one prior of a run.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from tmnet_jax.data.conditions import GEOMETRY_CONDITIONS, part_geometry, prior_condition
from tmnet_jax.data.dataset import Dataset, DatasetError
from tmnet_jax.data.image_condition import (
    ImageConditionConfig,
    blank_crops,
    part_crops,
    read_guides,
)
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import NPZ_LOCK, read_json
from tmnet_jax.geometry.crops import VGG16_FEATURES
from tmnet_jax.runs.config import RunConfig
from tmnet_jax.runs.encoded import read_encoded_shape, read_index
from tmnet_jax.runs.layout import RunLayout
from tmnet_jax.runs.priors import PriorPlan


class IndexMapSource:
    """TextureVAE index maps of single parts: {"top" (6 Ht, Wt), "bottom" (6 Hb, Wb) int32, "part" () int32}
    (whole atlases: "top", "middle", "bottom" of (3 H, 4 H)).

    encoded: an ENCODED folder; shapes: the names to read (default: every .npz there);
    parts: restrict to these part indices (e.g. [0], the seed part).
    """

    def __init__(self, encoded: str | Path, shapes: list[str] | None = None, parts: list[int] | None = None):
        self.root = Path(encoded)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: no encoded index maps (run `tmnet encode`)")
        names = shapes if shapes is not None else sorted(p.stem for p in self.root.glob("*.npz"))
        self.items = []
        for name in names:
            part_ids = read_encoded_shape(self.root, name, ["parts"])["parts"].astype(np.int64)
            self.items += [(name, k) for k, p in enumerate(part_ids) if parts is None or p in parts]
        if not self.items:
            raise DatasetError(f"{self.root}: no index maps of the requested parts")

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict[str, np.ndarray | np.generic]:
        name, k = self.items[index]
        data = read_encoded_shape(self.root, name)
        maps: dict[str, np.ndarray | np.generic] = {
            level: data[level][k].astype(np.int32) for level in ("top", "middle", "bottom") if level in data
        }
        return maps | {"part": np.int32(data["parts"][k])}


class PriorSource:
    """Examples of one PixelSNAIL prior: `tmnet encode` index maps plus their conditions.

    level "top": {"codes": (6 Ht, Wt) int32, "cond": (C,) float32}, the condition of
    `tmnet_jax.data.conditions.prior_condition` (seed: geometry; others: geometry and,
    when the plan says so, the seed part's texture features). level "bottom": {"codes":
    (6 Hb, Wb) int32, "cond": (6 Ht, Wt) int32}, conditioned on the part's top map (whole
    atlases: "middle" on the top map, "bottom" on the middle map; maps (3 H, 4 H)).
    part: a prior key of `plan` (`tmnet_jax.runs.priors.PriorPlan`, default: the
    category's first part as the seed, one shared prior for the others): "seed", "others"
    or a part name; it takes the present parts that key draws, of shapes whose seed part
    is present. shapes: the split to read (encoded names). geometry: the kind of
    `part_geometry` ("part_latent" needs `latents`, the PartVAE stage's latents.npz;
    "descriptor" needs nothing more).
    """

    def __init__(
        self,
        encoded: str | Path,
        dataset: Dataset,
        shapes: list[str],
        level: str,
        part: str,
        geometry: str = "descriptor",
        latents: str | Path | None = None,
        plan: PriorPlan | None = None,
        order: str = "geometry_first",
    ):
        plan = plan if plan is not None else PriorPlan(tuple(dataset.parts))
        self.order = order
        if level not in plan.levels or part not in plan.keys:
            raise DatasetError(
                f"prior level must be one of {plan.levels} and part one of {plan.keys}, got {level!r}, {part!r}"
            )
        self.plan, members = plan, plan.members(part)
        if geometry not in GEOMETRY_CONDITIONS:
            raise DatasetError(f"geometry condition must be one of {GEOMETRY_CONDITIONS}, got {geometry!r}")
        self.root, self.dataset, self.level, self.part, self.geometry = Path(encoded), dataset, level, part, geometry
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: no encoded index maps (run `tmnet encode`)")
        self._latents = None
        if level == "top" and geometry in ("part_latent", "latent"):
            if latents is None or not Path(latents).exists():
                raise DatasetError(
                    f"{latents}: no PartVAE latents; train the PartVAEs first (tmnet train part-vae) "
                    "or condition on the descriptor (prior_geometry=descriptor)"
                )
            self._latents = np.load(Path(latents), allow_pickle=False)
        self.items: list[tuple[str, int]] = []
        self.item_parts: list[int] = []  # the part index of each item
        for name in shapes:
            if self._latents is not None and name not in self._latents.files:
                raise DatasetError(f"{latents}: no part latents for {name!r}; train the PartVAEs on this data set")
            part_ids = [int(p) for p in read_encoded_shape(self.root, name, ["parts"])["parts"]]
            if plan.seed not in part_ids:
                continue  # no seed part: nothing to condition the others on
            self.items += [(name, k) for k, p in enumerate(part_ids) if p in members]
            self.item_parts += [p for p in part_ids if p in members]
        if not self.items:
            raise DatasetError(f"{self.root}: no {part} parts among {len(shapes)} shapes")

    def __len__(self) -> int:
        return len(self.items)

    def _part_geometry(self, name: str, part: int) -> np.ndarray:
        n = len(self.dataset.parts)
        if self._latents is not None:
            with NPZ_LOCK:
                latent = self._latents[name][part]
            return part_geometry(self.geometry, part, n, latent=latent)
        g = self.dataset.geometry(name)
        features = self.dataset.normalizer.normalize(g["features"][part])
        return part_geometry("descriptor", part, n, features=features, structure_row=g["structure"][part])

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        name, k = self.items[index]
        data = read_encoded_shape(self.root, name)
        part_ids = data["parts"].astype(np.int64)
        above = self.plan.condition_level(self.level)
        if above is not None:
            return {"codes": data[self.level][k].astype(np.int32), "cond": data[above][k].astype(np.int32)}
        codes = data["top"][k].astype(np.int32)
        seed_texture = None
        if self.plan.conditioned_on_seed(self.part):
            seed_texture = data["texture_features"][int(np.flatnonzero(part_ids == self.plan.seed)[0])]
        cond = prior_condition(self._part_geometry(name, int(part_ids[k])), seed_texture, self.order)
        return {"codes": codes, "cond": cond.astype(np.float32)}


GUIDE_CACHE_SHAPES = 64  # about 0.5 MB of crops per shape of 8 parts at crop 32


class ImagePriorSource:
    """The examples of an image-guided top prior: every example of `base` (a top-level PriorSource) once per
    guide view of its shape and `blank_views` more times without an image; each adds "image": the part's crop
    (S, S, 4) float32 (`part_crops`, zeros without an image) or, for VGG16 features, its logits (1000,)
    (zeros without an image). With `geometry_dropout` (training), the geometry part of "cond" is zeros in the
    views `image.drops_geometry` names; without it (held-out evaluation) every example keeps its geometry, as
    when sampling. guides: the image-condition folder (RUN/image_condition, written by the stage)."""

    def __init__(
        self, base: PriorSource, guides: str | Path, image: ImageConditionConfig, geometry_dropout: bool = True
    ):
        if base.level != "top":
            raise DatasetError("only the top priors are image-guided")
        self.base, self.root, self.image, self.geometry_dropout = base, Path(guides), image, geometry_dropout
        self.settings = image.render_settings()
        self.num_parts = len(base.dataset.parts)
        index = self.root / "index.json"
        skipped = set(read_json(index, "missing; run `tmnet train image-condition` first", DatasetError)["skipped"])
        self.indices = [i for i, (name, _) in enumerate(base.items) if name not in skipped]
        names = sorted({base.items[i][0] for i in self.indices})
        bad = [n for n in names if read_guides(self.root / f"{n}.npz", self.settings) is None]
        if bad or not names:
            raise DatasetError(
                f"{self.root}: no guide renders of {len(bad) or 'any'} shapes with this config's image_condition"
                + (f", e.g. {bad[0]!r}" if bad else "")
                + "; run `tmnet train image-condition` first"
            )
        self.per_item = image.views + image.blank_views
        first = self.indices[0]
        self.geometry_size = len(base._part_geometry(base.items[first][0], base.item_parts[first]))
        # a shape's examples (parts x views) share one guide file: read it and cut its crops once
        self._cache: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.indices) * self.per_item

    def is_blank(self, index: int) -> bool:
        """Whether example `index` is an unguided one (no image)."""
        return index % self.per_item >= self.image.views

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        item, view = divmod(index, self.per_item)
        item = self.indices[item]
        example = self.base[item]
        name, part = self.base.items[item][0], self.base.item_parts[item]
        if view >= self.image.views:
            return example | {"image": blank_image(self.image)}
        if self.geometry_dropout and self.image.drops_geometry(view):
            example = example | {"cond": self._without_geometry(example["cond"])}
        return example | {"image": self._shape_inputs(name)[view, part]}

    def _shape_inputs(self, name: str) -> np.ndarray:
        """The image inputs of every view and part of shape `name`: (V, n, crop, crop, 4) crops, or
        (V, n, 1000) VGG16 logits, float32 (the last GUIDE_CACHE_SHAPES shapes' are kept)."""
        if name in self._cache:
            return self._cache[name]
        if len(self._cache) >= GUIDE_CACHE_SHAPES:
            del self._cache[next(iter(self._cache))]
        self._cache[name] = self._read_shape_inputs(name)
        return self._cache[name]

    def _read_shape_inputs(self, name: str) -> np.ndarray:
        guides = read_guides(self.root / f"{name}.npz")
        assert guides is not None  # every shape's guide file was checked in __init__
        if self.image.features == "vgg16":
            return guides["vgg16"].astype(np.float32)
        return np.stack(
            [
                part_crops(image, ids, self.num_parts, self.image.crop)
                for image, ids in zip(guides["images"], guides["part_ids"], strict=True)
            ]
        )

    def _without_geometry(self, cond: np.ndarray) -> np.ndarray:
        """cond with its geometry values (first, or last in the "texture_first" order) set to zero."""
        size = self.geometry_size  # the same for every part of a prior
        cond = cond.copy()
        if self.base.order == "texture_first":
            cond[len(cond) - size :] = 0.0
        else:
            cond[:size] = 0.0
        return cond


def blank_image(image: ImageConditionConfig) -> np.ndarray:
    """The image input of one part without a guide: a zero crop (S, S, 4), or zero features (1000,) for VGG16."""
    if image.features == "vgg16":
        return np.zeros(VGG16_FEATURES, np.float32)
    return blank_crops(1, image.crop)[0]


def prior_sources(
    workdir: str | Path,
    dataset: Dataset,
    level: str,
    part: str,
    encoded: str | Path | None = None,
    config: RunConfig | None = None,
) -> tuple[dict, PriorSource | ImagePriorSource, PriorSource | ImagePriorSource | None]:
    """(index, train source, test source or None) of one prior from RUN/encoded (or `encoded`) and, for
    "part_latent" conditions, RUN/part_vae/latents.npz; config: the run's (its prior_geometry and prior plan;
    default RunConfig's for the data set's category)."""
    config = config if config is not None else replace(RunConfig(), category=dataset.category)
    plan, geometry = PriorPlan.of(config), config.prior_geometry
    layout = RunLayout(workdir)
    encoded = Path(encoded) if encoded is not None else layout.encoded_dir
    index = read_index(encoded)
    order = config.prior_condition_order
    train: PriorSource | ImagePriorSource  # the ImagePriorSource built over the PriorSource below when image-guided
    test: PriorSource | ImagePriorSource | None
    train = PriorSource(
        encoded, dataset, index["splits"]["train"], level, part, geometry, layout.latents_path, plan, order
    )
    test_shapes = index["splits"].get("test", [])
    try:
        test = (
            PriorSource(encoded, dataset, test_shapes, level, part, geometry, layout.latents_path, plan, order)
            if test_shapes
            else None
        )
    except TmnetError:
        test = None  # no such parts among the held-out shapes
    if level == "top" and config.image_condition.enabled:
        guides = layout.image_condition_dir
        train = ImagePriorSource(train, guides, config.image_condition)
        test = None if test is None else ImagePriorSource(test, guides, config.image_condition, geometry_dropout=False)
    return index, train, test
