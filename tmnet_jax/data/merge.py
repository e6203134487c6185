"""`tmnet data merge`: prepared data sets -> one data set, with the manifest one `prepare` of all their shapes
writes (prepare's `build_manifest`: splits by name hash, ranges of the whole training split).

The inputs are either every shard 0 ... N-1 of one `prepare --shard K/N` set, or data sets without shard
info; either way they must have been prepared with the same settings and hold disjoint shapes. Refused with
one line, before any shape is placed: other settings than the first input's, a shard set with a shard missing,
given twice or of another N, shards mixed with unsharded data sets, a shape in two inputs (or listed by a
shard it does not hash to), shards prepared from different raw folders, an OUT that holds anything but a
data set to replace (`force`); and, while the shapes are placed, a shape whose files fail the checksums its
summary.json records (`damage`, what prepare's resume checks: preparing that input again redoes it); a
refused merge leaves nothing at OUT (or the data set that was there). Shape
folders are hard-linked (copied where a link cannot be made, e.g. another file system; tmnet replaces files
and never changes them in place, so a link survives a later prepare of the shard), the inputs' report.json
are joined, and everything is built in a hidden sibling of OUT, renamed to OUT at the end (the manifest
last); the inputs and OUT are locked meanwhile.
"""

from __future__ import annotations

import itertools
import os
import shutil
from contextlib import ExitStack
from pathlib import Path

from tmnet_jax.data.dataset import MANIFEST, Dataset, DatasetError
from tmnet_jax.data.prepare import build_manifest, damage, in_shard, shard_of
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import FolderLock, atomic_folder, atomic_write_json, read_json
from tmnet_jax.resume import check_same_settings

REPORT = "report.json"


class MergeError(TmnetError, ValueError):
    """Data sets that cannot be merged into one."""


def merge(inputs, out: str | Path, force: bool = False, progress=None) -> dict:
    """Merge the prepared data set folders `inputs` into a new data set at `out`; returns {"shapes", "train",
    "test", "failed", "linked", "copied"} (shape counts; linked, copied: files). force: replace a data set
    already at OUT. progress(name) after each shape."""
    inputs, out = [Path(p) for p in inputs], Path(out)
    if not inputs:
        raise MergeError("no data set to merge")
    for folder in inputs:
        Dataset.open(folder)  # before locking it: the lock would create a mistyped folder
        if out.resolve() in (folder.resolve(), *folder.resolve().parents):
            raise MergeError(f"{out}: is or holds the input {folder}; give another --out")
    created = not out.exists()
    with ExitStack() as locks:
        for folder in (*inputs, out):
            locks.enter_context(FolderLock(folder, "data set"))
        try:
            check_out(out, force)
            datasets = [Dataset.open(folder) for folder in inputs]
            recorded = common_settings(datasets)
            count = shard_count(datasets)
            raw = common_raw(datasets, sharded=count is not None)
            owners = shape_owners(datasets)
            failed, redone = joined_reports(datasets, owners)
            with atomic_folder(out) as tmp:
                summaries, files = place_shapes(owners, recorded, tmp / "shapes", progress)
                report = {"failed": failed, "redone": redone, "done": len(summaries)}
                atomic_write_json(tmp / REPORT, report | {"merged_from": [str(p.resolve()) for p in inputs]})
                manifest = build_manifest(recorded, summaries, raw)
                atomic_write_json(tmp / MANIFEST, manifest)
        except BaseException:
            if created:  # a refused merge leaves no empty OUT behind (the lock made it)
                shutil.rmtree(out, ignore_errors=True)
            raise
    splits = manifest["splits"]
    counts = {"shapes": len(summaries), "train": len(splits["train"]), "test": len(splits["test"])}
    return counts | {"failed": len(failed)} | files


def check_out(out: Path, force: bool) -> None:
    """MergeError unless OUT may be written: absent, empty (but for a lock file) or, with `force`, a data set
    (replaced as a whole)."""
    if not out.is_dir():
        if out.exists():
            raise MergeError(f"{out}: is a file, not a folder")
        return
    if all(p.name == FolderLock.NAME for p in out.iterdir()):
        return
    if not (out / MANIFEST).exists():
        raise MergeError(f"{out}: not empty and not a data set; give a new or empty --out")
    if not force:
        raise MergeError(f"{out}: holds a data set already; --force replaces it, or give another --out")


def common_settings(datasets: list[Dataset]) -> dict:
    """The settings (manifest "config") every input was prepared with; ResumeMismatchError naming an input
    whose settings differ from the first's, with the differences."""
    recorded = [ds.manifest.get("config") for ds in datasets]
    for ds, config in zip(datasets, recorded):
        keys = ("category", "test_fraction", "split_seed", "bake")  # what build_manifest reads
        if not (isinstance(config, dict) and all(k in config for k in keys) and "l" in (config["bake"] or {})):
            raise DatasetError(f"{ds.root / MANIFEST}: records no prepare settings (config); prepare it again")
    for ds, config in zip(datasets[1:], recorded[1:]):
        check_same_settings(
            str(ds.root / MANIFEST),
            recorded[0],
            config,
            f"every data set merged must be prepared with the settings of {datasets[0].root}",
        )
    return recorded[0]


def shard_info(ds: Dataset) -> tuple[int, int] | None:
    """(K, N) of a shard's manifest, None for a data set that is no shard; DatasetError for a damaged one."""
    value = ds.manifest.get("shard")
    if value is None:
        return None
    ok = isinstance(value, list) and len(value) == 2 and all(type(v) is int for v in value)
    if not (ok and 0 <= value[0] < value[1]):
        raise DatasetError(f"{ds.root / MANIFEST}: damaged manifest (shard is {value!r}, not [K, N])")
    return value[0], value[1]


def shard_count(datasets: list[Dataset]) -> int | None:
    """N of a complete shard set (every shard 0 ... N-1 exactly once), None when no input is a shard;
    MergeError for anything between (a shard missing or given twice, shards of another N, unsharded
    inputs among shards)."""
    shards = [shard_info(ds) for ds in datasets]
    if all(s is None for s in shards):
        return None
    if None in shards:
        loose, shard = datasets[shards.index(None)], datasets[next(i for i, s in enumerate(shards) if s)]
        raise MergeError(
            f"{loose.root}: not a shard, but {shard.root} is; merge the shards of one set, or data sets of no shard"
        )
    by_count = {n: ds for ds, (_, n) in zip(datasets, shards)}
    if len(by_count) > 1:
        (n, a), (m, b) = itertools.islice(by_count.items(), 2)
        raise MergeError(f"shards of different sets: {a.root} is one of {n} shards, {b.root} one of {m}")
    (n,) = by_count
    seen: dict[int, Path] = {}
    for ds, (k, _) in zip(datasets, shards):
        if k in seen:
            raise MergeError(f"{seen[k]} and {ds.root} are both shard {k}/{n}")
        seen[k] = ds.root
    if len(seen) < n:
        missing = list(itertools.islice((k for k in range(n) if k not in seen), 8))
        more = ", ..." if n - len(seen) > len(missing) else ""
        raise MergeError(
            f"{n - len(seen)} of {n} shards missing (K = {', '.join(map(str, missing))}{more}); merge every shard "
            f"K/{n} of the set"
        )
    return n


def common_raw(datasets: list[Dataset], sharded: bool) -> str | None:
    """The raw folder the inputs were prepared from (kept as the merged manifest's "raw"); None when
    unsharded inputs name different ones (`tmnet eval` then needs --reference); MergeError when shards do."""
    raws = {ds.manifest.get("raw") for ds in datasets}
    if len(raws) == 1:
        return raws.pop()
    if sharded:
        raise MergeError(
            f"shards of one set prepared from different raw folders ({', '.join(sorted(map(str, raws)))}); "
            "prepare every shard from the same RAW"
        )
    return None


def shape_owners(datasets: list[Dataset]) -> dict[str, Dataset]:
    """{shape name: the input holding it}, sorted by name; MergeError for a shape in two inputs or listed by
    a shard it does not hash to (`shard_of`)."""
    owners: dict[str, Dataset] = {}
    for ds in datasets:
        shard = shard_info(ds)
        for name in ds.shapes:
            if name in owners:
                raise MergeError(
                    f"{name} is in both {owners[name].root} and {ds.root}; merge data sets of disjoint shapes"
                )
            if not in_shard(name, shard):
                raise MergeError(
                    f"{ds.root / MANIFEST}: lists {name}, a shape of shard {shard_of(name, shard[1])}/{shard[1]}, not "
                    f"{shard[0]}/{shard[1]}"
                )
            owners[name] = ds
    return dict(sorted(owners.items()))


def joined_reports(datasets: list[Dataset], owners: dict[str, Dataset]) -> tuple[list[dict], dict[str, str]]:
    """(failed, redone) of the inputs' report.json joined: the failed shapes that no input holds, by name, and
    the shapes their last run redid; DatasetError for a damaged report."""
    failed, redone = [], {}
    for ds in datasets:
        path = ds.root / REPORT
        if not path.exists():
            continue
        report = read_json(path, "missing", DatasetError)
        if not (
            isinstance(report, dict)
            and isinstance(report.get("failed", []), list)
            and all(isinstance(f, dict) for f in report.get("failed", []))
            and isinstance(report.get("redone", {}), dict)
        ):
            raise DatasetError(f"{path}: damaged report (prepare {ds.root} again to rewrite it)")
        failed += [f for f in report.get("failed", []) if f.get("name") not in owners]
        redone |= report.get("redone", {})
    return sorted(failed, key=lambda f: str(f.get("name"))), redone


def intact(folder: Path, recorded: dict) -> tuple[dict | None, str | None]:
    """(summary, None) for an intact shape folder written with the settings `recorded`, (None, why) otherwise:
    prepare's resume check (`damage`: settings, every file's sha256), and a summary that has the feature
    ranges the manifest needs and names only files of its own folder."""
    summary, why = damage(folder, recorded)
    if summary is None:
        return None, why
    if not all(isinstance(summary.get(k), list) and len(summary[k]) == 2 for k in ("rot_range", "scale_range")):
        return None, f"{folder / 'summary.json'} lacks the shape's feature ranges"
    if any(Path(f).name != f or f.startswith(".") for f in summary["files"]):
        return None, f"{folder / 'summary.json'} lists a file outside its folder"
    return summary, None


def place_shapes(
    owners: dict[str, Dataset], recorded: dict, shapes: Path, progress=None
) -> tuple[dict[str, dict], dict[str, int]]:
    """Check every shape (`intact`) and place its files (summary.json and those it lists) in SHAPES/<name>/;
    returns ({name: summary}, {"linked": files, "copied": files}). MergeError naming the first damaged shape
    (and how many there are) once all are checked."""
    summaries, files, damaged = {}, {"linked": 0, "copied": 0}, []
    for name, ds in owners.items():
        folder = ds.shape_dir(name)
        summary, why = intact(folder, recorded)
        if summary is None:
            damaged.append((folder, ds.root, why))
        elif not damaged:  # once one is damaged the rest are only checked
            summaries[name] = summary
            (shapes / name).mkdir(parents=True)
            for file in ("summary.json", *summary["files"]):
                files[link_or_copy(folder / file, shapes / name / file)] += 1
        if progress is not None:
            progress(name)
    if damaged:
        folder, root, why = damaged[0]
        if why == "unfinished":
            why = f"listed in {root / MANIFEST} but unfinished (no summary.json)"
        where = why if str(folder) in why else f"{folder}: {why}"
        more = f" (and {len(damaged) - 1} more damaged shape{'s' if len(damaged) > 2 else ''})" if damaged[1:] else ""
        redo = " with --redo" if why == "written by an older tmnet" else ""
        raise MergeError(f"{where}{more}; run the `tmnet data prepare` of {root} again{redo} to redo it, then merge")
    return summaries, files


def link_or_copy(source: Path, target: Path) -> str:
    """Hard-link SOURCE at TARGET ("linked"), or copy it where no link can be made ("copied": another file
    system, or one without hard links)."""
    try:
        os.link(source, target)
        return "linked"
    except OSError:
        shutil.copy2(source, target)
        return "copied"
