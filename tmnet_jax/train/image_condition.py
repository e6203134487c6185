"""The image-condition stage (`tmnet train image-condition`, part of `train all` with image_condition.enabled):
guide renders of every shape of the data set for the image-guided top priors.

Each training and held-out shape's textured reference (`tmnet_jax.data.references.reference_parts`) is rendered
from `image_condition.views` random cameras (`tmnet_jax.geometry.cameras.random_cameras`, a stream of its own per
shape) with per-part masks from the same rays, into RUN/image_condition/<shape>.npz
(`tmnet_jax.data.image_condition`); with VGG16 features, the logits of every part's crop are stored too.

Resumable: a shape whose file is present, readable and made with the same settings is kept; a missing, damaged
or mismatched one is rendered again. A shape whose reference cannot be read is skipped and reported; the rest
goes on. RUN/image_condition/index.json records the settings, the shapes, the skipped ones and the timings.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.image_condition import (
    guide_cameras,
    part_crops,
    read_guides,
    render_guides,
    write_guides,
)
from tmnet_jax.data.references import reference_parts
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_json
from tmnet_jax.geometry.crops import VGG16_FEATURES
from tmnet_jax.models.image_prior import vgg16_image_features
from tmnet_jax.progress import Progress
from tmnet_jax.runs.config import ConfigError, RunConfig
from tmnet_jax.runs.layout import RunLayout

INDEX = "index.json"


def render_image_conditions(
    config: RunConfig,
    dataset: Dataset,
    workdir: str | Path,
    *,
    vgg16: str | Path | None = None,
    vgg16_config=None,
    progress: bool = True,
) -> dict[str, Any]:
    """Write (or complete) RUN/image_condition for every shape of `dataset` (see the module docstring); returns
    {"stage", "shapes", "rendered", "kept", "skipped": {shape: why}, "seconds", "reference"}. vgg16: the VGG16
    weights file for image_condition.features "vgg16"; vgg16_config: its sizes (default torchvision's; the
    class count must stay 1000)."""
    image = config.image_condition
    if not image.enabled:
        raise ConfigError("image_condition.enabled is false: this run has no image-guided priors")
    extractor = None
    if image.features == "vgg16":
        if vgg16 is None:
            raise ConfigError("image_condition.features is 'vgg16': pass the VGG16 weights (--vgg16)")
        from tmnet_jax.models.vgg16 import VGG16Config, load_vgg16

        vgg16_config = vgg16_config or VGG16Config()
        if vgg16_config.classes != VGG16_FEATURES:
            raise ConfigError(f"the guide features are {VGG16_FEATURES} VGG16 logits, not {vgg16_config.classes}")
        extractor = load_vgg16(vgg16, vgg16_config)
    layout = RunLayout(workdir)
    folder = layout.image_condition_dir
    folder.mkdir(parents=True, exist_ok=True)
    settings = image.render_settings()
    reference_of, source = reference_parts(dataset)
    names = list(dict.fromkeys(dataset.split("train") + dataset.split("test")))
    rendered, kept, skipped = 0, 0, {}
    t0 = time.perf_counter()
    bar = Progress(len(names), label="image-condition", enabled=progress)
    for name in names:
        path = folder / f"{name}.npz"
        if read_guides(path, settings) is not None:
            kept += 1
        else:
            try:
                parts = reference_of(name)
            except (TmnetError, OSError) as exc:  # one bad shape is reported, the others go on
                skipped[name] = str(exc).splitlines()[0]
                bar.update(1, shape=name)
                continue
            cameras = guide_cameras(image, name, image.views)
            images, ids = render_guides(parts, cameras, image.size)
            vgg = None
            if extractor is not None:
                n = len(dataset.parts)
                vgg = [vgg16_image_features(extractor, part_crops(im, i, n, image.crop)) for im, i in zip(images, ids)]
            write_guides(path, images, ids, cameras, settings, vgg)
            rendered += 1
        bar.update(1, shape=name)
    bar.close()
    summary = {
        "stage": folder.name,
        "shapes": len(names) - len(skipped),
        "rendered": rendered,
        "kept": kept,
        "skipped": skipped,
        "seconds": round(time.perf_counter() - t0, 2),
        "reference": source,
    }
    atomic_write_json(folder / INDEX, summary | {"settings": settings})
    return summary
