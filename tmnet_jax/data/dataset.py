"""The prepared data set on disk (what `tmnet data prepare` writes and the loaders read).

    DATASET/manifest.json            format_version, category, parts, template, l, channels, splits, ranges,
                                     config
    DATASET/report.json              shapes that failed, with their reasons
    DATASET/shapes/<name>/geometry.npz
        part_names (n,)             the category's part list
        exists (n,) uint8           which parts the shape has
        vertices (n, N, 3) float32  registered boxes, world units (zeros for absent parts)
        features (n, N, 9) float32  raw ACAP features (normalise with the manifest's ranges)
        structure (n, 2n+9) float32 structure codes
    DATASET/shapes/<name>/atlas_<part>.png   atlas (3l x 4l) of each present part: RGBA, or RGB for a
                                             category of 3 channels (cars)
    DATASET/shapes/<name>/summary.json       per-shape numbers (feature ranges, fit, timings)

Every file is written atomically and a shape folder appears only when complete,
so a data set is valid at every moment. Nothing is loaded with pickle.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import read_json, read_npz
from tmnet_jax.geometry.acap import FeatureNormalizer

FORMAT_VERSION = 1
MANIFEST = "manifest.json"


class DatasetError(TmnetError, ValueError):
    """A data set folder that is missing, of another format version, or damaged."""


def read_atlas_png(path: Path, channels: int = 4) -> np.ndarray:
    """(H, W, channels) uint8 (4 RGBA, 3 RGB) from a PNG of exactly that many channels; DatasetError naming the
    file when it is unreadable or has other channels."""
    from tmnet_jax.geometry.png import ImageFileError, read_png_exact

    try:
        return read_png_exact(path, channels)
    except ImageFileError as exc:
        raise DatasetError(str(exc)) from None


def _is_name(value) -> bool:
    """A shape or part name that is a plain file name (no folder, not hidden)."""
    return (
        isinstance(value, str)
        and 0 < len(value) <= 255
        and "/" not in value
        and "\\" not in value
        and (not value.startswith("."))
    )


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value)


def manifest_problem(m: dict) -> str | None:
    """What is wrong with a manifest's fields (None when nothing): types, and names that could leave the folder."""
    if not isinstance(m.get("category"), str):
        return "category is not a name"
    if not (isinstance(m.get("parts"), list) and m["parts"] and all(_is_name(p) for p in m["parts"])):
        return "parts is not a list of part names"
    if not isinstance(m.get("l"), int) or isinstance(m["l"], bool) or not 1 <= m["l"] <= 65536:
        return f"l is {m.get('l')!r}, not a patch size"
    if m.get("channels") not in (3, 4) or isinstance(m.get("channels"), bool):
        return f"channels is {m.get('channels')!r}, not 3 or 4"
    splits = m.get("splits")
    if not (isinstance(splits, dict) and {"train", "test"} <= set(splits)):
        return "splits lacks train and test"
    for split, names in splits.items():
        if not (isinstance(names, list) and all(_is_name(n) for n in names)):
            return f"split {split!r} is not a list of shape names"
    ranges = m.get("ranges")
    keys = ("rot_min", "rot_max", "scale_min", "scale_max")
    if not (isinstance(ranges, dict) and all(_is_number(ranges.get(k)) for k in keys)):
        return "ranges lacks finite " + ", ".join(keys)
    template = m.get("template")
    if not (isinstance(template, dict) and isinstance(template.get("vertices"), int)):
        return "template lacks its vertex count"
    return None


@dataclass(frozen=True)
class Dataset:
    """A prepared data set: its folder and manifest."""

    root: Path
    manifest: dict

    @classmethod
    def open(cls, root: str | Path) -> "Dataset":
        """Open a data set folder; DatasetError if it is not one."""
        root = Path(root)
        path = root / MANIFEST
        manifest = read_json(path, "missing; not a prepared data set (run `tmnet data prepare`)", DatasetError)
        if not isinstance(manifest, dict):
            raise DatasetError(f"{path}: not a manifest (a JSON object expected)")
        if manifest.get("format_version") != FORMAT_VERSION:
            raise DatasetError(
                f"{path}: format version {manifest.get('format_version')!r}, this tmnet reads {FORMAT_VERSION}"
            )
        problem = manifest_problem(manifest)
        if problem:
            raise DatasetError(f"{path}: damaged manifest ({problem}); run `tmnet data prepare` again to rewrite it")
        return cls(root, manifest)

    @classmethod
    def open_shape(cls, folder: str | Path) -> tuple["Dataset", str]:
        """(data set, shape name) of a prepared shape folder DATASET/shapes/<name>; DatasetError otherwise."""
        folder = Path(folder)
        if not (folder / "geometry.npz").exists() or folder.parent.name != "shapes":
            raise DatasetError(f"{folder}: not a prepared shape folder (use DATASET/shapes/<name>)")
        dataset = cls.open(folder.parent.parent)
        if folder.name not in dataset.shapes:
            raise DatasetError(f"{folder}: not a shape of {dataset.root}'s manifest")
        return dataset, folder.name

    @property
    def category(self) -> str:
        return self.manifest["category"]

    @property
    def parts(self) -> list[str]:
        return list(self.manifest["parts"])

    @property
    def l(self) -> int:
        return int(self.manifest["l"])

    @property
    def channels(self) -> int:
        """Texture channels of the atlases: 4 (RGBA) or 3 (RGB)."""
        return int(self.manifest["channels"])

    def split(self, name: str) -> list[str]:
        """Shape names of a split ("train" or "test")."""
        try:
            return list(self.manifest["splits"][name])
        except KeyError:
            raise DatasetError(
                f"{self.root}: no split {name!r}; splits: {', '.join(self.manifest['splits'])}"
            ) from None

    @property
    def shapes(self) -> list[str]:
        return sorted(self.manifest["splits"]["train"] + self.manifest["splits"]["test"])

    @property
    def normalizer(self) -> FeatureNormalizer:
        """Feature normalisation fitted on the training split."""
        return FeatureNormalizer.from_dict(self.manifest["ranges"])

    def shape_dir(self, shape: str) -> Path:
        """DATASET/shapes/<shape>: a shape's folder."""
        return self.root / "shapes" / shape

    def raw_folder(self, reference: str | Path | None = None) -> Path:
        """The raw shape folders the data set was prepared from: `reference` when given, else the manifest's
        "raw"; DatasetError when neither names an existing folder."""
        recorded = self.manifest.get("raw")
        folder = Path(reference) if reference is not None else Path(recorded) if isinstance(recorded, str) else None
        if folder is None:
            raise DatasetError(
                f"{self.root}: the manifest does not name the raw folder (prepared by an older tmnet or imported); "
                "give the ground-truth shapes with --reference RAW"
            )
        if not folder.is_dir():
            raise DatasetError(
                f"{folder}: raw folder does not exist (give the ground-truth shapes with --reference RAW)"
            )
        return folder

    def geometry(self, shape: str) -> dict[str, np.ndarray]:
        """The arrays of one shape (see the module docstring)."""
        path = self.shape_dir(shape) / "geometry.npz"
        try:
            return read_npz(path)
        except TmnetError as exc:
            raise DatasetError(str(exc)) from None

    def atlas(self, shape: str, part: str) -> np.ndarray:
        """(3l, 4l, C) uint8 atlas of one part, C = `channels` (RGBA or RGB)."""
        return read_atlas_png(self.shape_dir(shape) / f"atlas_{part}.png", self.channels)

    def info(self) -> dict:
        """A summary for `tmnet data info`."""
        counts = np.zeros(len(self.parts), dtype=np.int64)
        for shape in self.shapes:
            exists = self.geometry(shape).get("exists")
            if exists is None or exists.shape != counts.shape:
                raise DatasetError(
                    f"{self.shape_dir(shape) / 'geometry.npz'}: no `exists` array of {len(counts)} parts"
                )
            counts += exists.astype(np.int64)
        report_path = self.root / "report.json"
        failed = []
        if report_path.exists():
            report = read_json(report_path, "missing", DatasetError)
            failed = report.get("failed", []) if isinstance(report, dict) else None
            if not isinstance(failed, list):
                raise DatasetError(f"{report_path}: damaged report (no list of failed shapes)")
        return {
            "root": str(self.root),
            "format_version": self.manifest["format_version"],
            "category": self.category,
            "shapes": len(self.shapes),
            "train": len(self.split("train")),
            "test": len(self.split("test")),
            "failed": len(failed),
            "l": self.l,
            "channels": self.channels,
            "template_vertices": self.manifest["template"]["vertices"],
            "part_counts": dict(zip(self.parts, counts.tolist())),
            "ranges": self.manifest["ranges"],
        }
