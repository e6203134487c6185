"""`tmnet reproduce TABLE`: one command per quantitative table (and ablation figure) of the paper.

For a prepared data set it trains what the table needs, evaluates it with the paper's
protocol (docs/evaluation.md) and writes WORKDIR/TABLE.md and WORKDIR/TABLE.json with
this run's numbers beside the paper's (`tmnet_jax.pipeline.paper`):

    table-2  autoencoding without colour (SSIM alpha), with colour and LPIPS   run tm-net, through the TextureVAE
    table-3  FID and KID of generated shapes' renders                         run tm-net, every stage
    table-4  texturing diversity (LPIPS, 1 - SSIM) and a fooling-rate kit     run tm-net, every stage
    table-5  textured autoencoding SSIM by atlas resolution l                 one run per l (re-baked data)
    fig-16   image-guided texturing: guided against unguided, in the guide's view   an image-guided run
    fig-19   the seed part: the category's against another                    tm-net and a seed-<part> run
    fig-21   the other parts' priors with and without the seed texture        tm-net and a no-seed-texture run

Runs live in WORKDIR/runs/<variant>/ and data sets re-baked at another l in
WORKDIR/data/l<l>/. Ablation runs copy the stages they share with tm-net (PartVAEs,
SP-VAE, TextureVAE, encoded maps) and train their own priors. Every step resumes: a
finished stage is skipped, and each variant's evaluation is kept in
WORKDIR/TABLE/<variant>.json with a fingerprint of its settings, so running the command
again after a kill continues where it stopped.

Scales: "paper" trains the category's packaged config with the paper's schedule and
evaluates at the paper's sizes; "cpu" trains the tiny config with a short schedule
(CPU_OVERRIDES) and evaluates small (minutes per variant on 2 cores).
"""

from __future__ import annotations

import json
import resource
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tmnet_jax.errors import TmnetError
from tmnet_jax.eval.config import EvalConfig
from tmnet_jax.fileio import FolderLock, atomic_write_bytes, atomic_write_json
from tmnet_jax.pipeline.paper import PAPER
from tmnet_jax.resume import fingerprint

if TYPE_CHECKING:
    from tmnet_jax.data.dataset import Dataset

TABLES = tuple(PAPER)
# the tiny config's stages, shorter: a variant trains in minutes on 2 CPU cores
CPU_OVERRIDES = (
    "part_vae_train.steps=300",
    "sp_vae_train.steps=600",
    "texture_train.steps=300",
    "prior_top_train.steps=150",
    "prior_bottom_train.steps=150",
)
WEIGHT_FILES = {"lpips": "lpips.npz", "fid": "fid_inception.npz"}  # expected names in --weights DIR


@dataclass(frozen=True)
class Scale:
    """config: a packaged config name (None: the data set's category's, the paper's sizes); overrides: applied
    to it; evaluation: the evaluation's settings (its views, size, generated shapes, diversity shapes and
    textures, fig-16's held-out shapes and samples per shape); study_textures: textures per shape of table-4's
    study kit; table5_l: the atlas resolutions of table-5; guided_overrides: fig-16's run's own changes."""

    name: str
    config: str | None
    overrides: tuple[str, ...]
    evaluation: EvalConfig
    study_textures: int
    table5_l: tuple[int, ...]
    guided_overrides: tuple[str, ...] = ()


SCALES = {
    "paper": Scale(
        "paper",
        None,
        (),
        EvalConfig(
            views=12,
            size=256,
            generated=1000,
            diversity_shapes=100,
            diversity_k=5,
            diversity_size=256,
            guided_shapes=100,
            guided_k=4,
            seed=0,
        ),
        study_textures=1,
        table5_l=(64, 128, 256, 512),
    ),  # fmt: skip
    # the image-guided top priors see every part once per guide view and once without: twice the steps
    "cpu": Scale(
        "cpu",
        "tiny",
        CPU_OVERRIDES,
        EvalConfig(views=12, size=128, generated=16, diversity_shapes=4, diversity_k=3, guided_shapes=8, guided_k=4),
        study_textures=1,
        table5_l=(32, 64, 128),
        guided_overrides=("prior_top_train.steps=300",),
    ),
}


@dataclass(frozen=True)
class Variant:
    """One trained run of a table. name: its folder under WORKDIR/runs; label: its row; overrides: config changes;
    l: atlas resolution (None: the data set's); through: "texture_vae" (autoencoding only) or "all"; base: the run
    whose non-prior stages it copies."""

    name: str
    label: str
    overrides: tuple[str, ...] = ()
    l: int | None = None
    through: str = "all"
    base: str | None = None


def alternative_seed(dataset: Dataset) -> str:
    """The seed part fig-19 compares with the category's own: the seat for chairs (the paper's), else the other
    part that most training shapes have."""
    import numpy as np

    if "seat" in dataset.parts:
        return "seat"
    counts = sum(dataset.geometry(n)["exists"].astype(int) for n in dataset.split("train"))
    return dataset.parts[1 + int(np.argmax(counts[1:]))]


def variants(table: str, dataset: Dataset, scale: Scale) -> list[Variant]:
    """The runs a table needs (see the module docstring)."""
    main = Variant("tm-net", "TM-NET (this run)")
    if table == "table-2":
        return [replace(main, through="texture_vae")]
    if table in ("table-3", "table-4"):
        return [main]
    if table == "table-5":
        return [
            Variant("tm-net" if l == dataset.l else f"l{l}", f"l = {l}", l=l, through="texture_vae")
            for l in scale.table5_l
        ]
    if table == "fig-16":
        sets = ("image_condition.enabled=true", *scale.guided_overrides)
        return [Variant("image-guided", "image-guided priors", sets, base="tm-net")]
    if table == "fig-19":
        alt = alternative_seed(dataset)
        return [
            replace(main, label=f"seed part {dataset.parts[0]} (the paper's)"),
            Variant(f"seed-{alt}", f"seed part {alt}", (f"seed_part={alt}",), base="tm-net"),
        ]
    if table == "fig-21":
        return [
            replace(main, label="others conditioned on the seed texture (the paper's)"),
            Variant("no-seed-texture", "others on geometry alone", ("seed_texture_condition=false",), base="tm-net"),
        ]
    raise TmnetError(f"unknown table {table!r}; one of {', '.join(TABLES)}")


@dataclass
class Reproduction:
    """The state of one `tmnet reproduce` command."""

    table: str
    dataset: Dataset
    workdir: Path
    scale: Scale
    weights: Path | None = None
    workers: int = 2
    progress: bool = True
    _datasets: dict[int, Dataset] = field(default_factory=dict)

    # -- data and configs ------------------------------------------------------------------------------------------
    def data_at(self, l: int | None) -> Dataset:
        """The data set at atlas resolution l: the given one, or WORKDIR/data/l<l>/ re-baked from its raw folder."""
        if l is None or l == self.dataset.l:
            return self.dataset
        if l not in self._datasets:
            from tmnet_jax.data.augment import AugmentConfig
            from tmnet_jax.data.dataset import Dataset
            from tmnet_jax.data.prepare import PrepareConfig, prepare
            from tmnet_jax.geometry.baking import BakeConfig
            from tmnet_jax.geometry.registration import RegistrationConfig
            from tmnet_jax.geometry.structure import StructureConfig

            recorded = self.dataset.manifest["config"]
            config = PrepareConfig(
                recorded["category"],
                recorded["test_fraction"],
                recorded["split_seed"],
                RegistrationConfig(**recorded["registration"]),
                BakeConfig(**(recorded["bake"] | {"l": l})),
                StructureConfig(**recorded["structure"]),
                AugmentConfig.from_dict(recorded.get("augment")),
            )
            out = self.workdir / "data" / f"l{l}"
            self.say(f"re-baking the data set at l = {l} into {out}")
            result = prepare(self.dataset.raw_folder(), out, config, workers=self.workers)
            for item in result["failed"]:
                self.say(f"skipped {item['name']}: {item['reason']}")
            self._datasets[l] = Dataset.open(out)
        return self._datasets[l]

    def config(self, variant: Variant):
        """The RunConfig of a variant."""
        from tmnet_jax.runs.config import load_config, override

        data = self.data_at(variant.l)
        base = load_config(self.scale.config or data.category)
        sets = [f"category={data.category}", f"l={data.l}", *self.scale.overrides, *variant.overrides]
        return override(base, sets)

    def weight(self, kind: str) -> Path | None:
        """WEIGHTS/<file> of a feature network when --weights is given and holds it."""
        path = self.weights / WEIGHT_FILES[kind] if self.weights is not None else None
        return path if path is not None and path.is_file() else None

    def say(self, line: str) -> None:
        if self.progress:
            print(f"reproduce {self.table}: {line}", flush=True)

    # -- training ---------------------------------------------------------------------------------------------------
    def run_dir(self, variant: Variant) -> Path:
        return self.workdir / "runs" / variant.name

    def train(self, variant: Variant) -> dict[str, float]:
        """Train (or resume) a variant's run; returns its wall and CPU seconds in this command."""
        from tmnet_jax.pipeline.stages import (
            ENCODE,
            PART_VAES,
            SP_VAES,
            TEXTURE_VAES,
            StageContext,
            all_stages,
            prior_specs,
            run_stages,
        )
        from tmnet_jax.runs.priors import PriorPlan

        clock = _Clock()
        config, data = self.config(variant), self.data_at(variant.l)
        if variant.base is not None:
            base = Variant(variant.base, variant.base)
            base_dir = self.run_dir(base)
            run_stages(
                [PART_VAES, SP_VAES, TEXTURE_VAES, ENCODE],
                StageContext(self.config(base), data, base_dir, progress=self.progress),
            )
            base_plan = PriorPlan.of(self.config(base))
            # the seed priors are shared unless the variant's differ (another seed part, image-guided top priors)
            same_seed = PriorPlan.of(config).seed == base_plan.seed and not config.image_condition.enabled
            if same_seed:  # the seed priors are the base's too: train them there
                run_stages(
                    prior_specs(self.config(base))[: len(base_plan.levels)],
                    StageContext(self.config(base), data, base_dir, progress=self.progress),
                )
            copy_shared_stages(base_dir, self.run_dir(variant), seed_priors=base_plan.levels if same_seed else ())
        specs = [PART_VAES, SP_VAES, TEXTURE_VAES] if variant.through == "texture_vae" else all_stages(config)
        self.say(f"training {variant.name} ({', '.join(s.name for s in specs)})")
        run_stages(specs, StageContext(config, data, self.run_dir(variant), progress=self.progress))
        return self.add_time(self.run_dir(variant) / "reproduce_seconds.json", clock.read())

    @staticmethod
    def add_time(path: Path, seconds: dict[str, float]) -> dict[str, float]:
        """Add this command's seconds to those a run's earlier (killed, resumed) commands recorded in `path`."""
        try:
            old = json.loads(path.read_text()) if path.exists() else {}
            total = {k: round(float(old.get(k, 0.0)) + v, 1) for k, v in seconds.items()}
        except (ValueError, TypeError, AttributeError):
            total = dict(seconds)  # a damaged record starts again
        atomic_write_json(path, total)
        return total

    # -- evaluation -------------------------------------------------------------------------------------------------
    def evaluate(self, variant: Variant) -> dict[str, Any]:
        """The table's metrics of a variant, from WORKDIR/TABLE/<variant>.json when its settings match."""
        from tmnet_jax.runs.config import to_dict

        path = self.workdir / self.table / f"{variant.name}.json"
        settings = {
            "table": self.table,
            "scale": self.scale.name,
            "variant": variant.name,
            "config": fingerprint(to_dict(self.config(variant))),
            "weights": {k: str(self.weight(k)) for k in WEIGHT_FILES},
            "data": str(self.data_at(variant.l).root),
        }
        if path.exists():
            try:
                kept = json.loads(path.read_text())
                if kept.get("settings") == fingerprint(settings):
                    return kept
            except ValueError:
                pass  # a damaged result is measured again
        clock = _Clock()
        metrics = self.measure(variant)
        result = {"settings": fingerprint(settings), "variant": variant.name, "metrics": metrics}
        result["eval_seconds"] = clock.read()
        atomic_write_json(path, result)
        return result

    def measure(self, variant: Variant) -> dict[str, Any]:
        from tmnet_jax.eval import run as E
        from tmnet_jax.eval.guided import evaluate_image_guided
        from tmnet_jax.eval.render_compare import RenderProtocol
        from tmnet_jax.inference import load_run
        from tmnet_jax.models.fid_inception import load_fid_inception
        from tmnet_jax.models.lpips import load_lpips

        folder, data, config = self.run_dir(variant), self.data_at(variant.l), self.scale.evaluation
        protocol = RenderProtocol(config.views, config.size)
        lpips = load_lpips(self.weight("lpips")) if self.weight("lpips") else None
        test = data.split("test")
        self.say(f"evaluating {variant.name}")
        if self.table in ("table-2", "table-5"):
            auto = E.autoencoding(load_run(folder, priors=False), data, test, protocol, None, lpips, self.progress)
            return {k: auto[k] for k in ("shapes", "ssim_alpha", "ssim_color", "lpips", "protocol")}
        run = load_run(folder)
        if self.table == "fig-16":
            sheet = self.workdir / self.table / f"{variant.name}.png"
            names = test[: config.guided_shapes]
            report = evaluate_image_guided(run, data, names, config, progress=self.progress, sheet=sheet)
            return report | {"previews": sheet.name}
        if self.table == "table-4":
            div = E.texturing_diversity(run, data, test[: config.diversity_shapes], config, lpips, self.progress)
            self.write_study_kit(folder, data, test)
            return {k: div[k] for k in ("shapes", "textures_per_shape", "lpips", "one_minus_ssim", "protocol")} | {
                "study": str(self.workdir / self.table / "study" / "index.html")
            }
        inception = load_fid_inception(self.weight("fid")) if self.weight("fid") else None
        reference_of, source = E.reference_shapes(data)
        shapes = E.generate_textured(run, config, self.progress)
        scores = E.generation(shapes, run, data, config, reference_of, source, inception, self.progress)
        out = {"fid": scores["fid"], "kid": scores["kid"]}
        if self.table == "table-3":
            return out
        sheet = self.workdir / self.table / f"{variant.name}.png"
        write_previews(shapes, sheet, config.size)
        return out | self.ablation_metrics(folder, data, shapes, run.textures) | {"previews": sheet.name}

    def ablation_metrics(self, run: Path, data: Dataset, shapes, textures) -> dict[str, Any]:
        """fig-19 / fig-21: colour coherence of generated shapes with their seed part (against the data's own), and
        the held-out NLL of the priors (bits per token, from the stages' eval.json)."""
        from tmnet_jax.eval.generation import data_coherence, seed_coherence
        from tmnet_jax.eval.geometry import describe
        from tmnet_jax.runs.layout import RunLayout, prior_stage

        plan = textures.plan
        generated = [seed_coherence({p: t["patches"] for p, t in s.textures.items()}, plan.seed) for s in shapes]
        real = data_coherence(data, data.split("test") or data.split("train"), plan.seed)
        nll = {}
        for level, key in plan.order():
            path = RunLayout(run).eval_path(prior_stage(level, key))
            if path.exists():
                nll[f"{level}_{key}"] = json.loads(path.read_text()).get("nll_bits_per_token")
        return {
            "seed_part": plan.seed_name,
            "seed_texture_condition": plan.seed_texture,
            "coherence_generated": describe([c for c in generated if c is not None]),
            "coherence_data": describe(real),
            "prior_nll_bits_per_token": nll,
        }

    def write_study_kit(self, run: Path, data: Dataset, test: list[str]) -> None:
        """WORKDIR/table-4/study/: a fooling-rate page pairing renders of the test shapes' ground truth with
        `tmnet texture` results on the same shapes."""
        from tmnet_jax.geometry.render import RenderOptions
        from tmnet_jax.pipeline.study import write_study
        from tmnet_jax.pipeline.texture import texture_shape

        base = self.workdir / self.table
        real, fake = base / "study_real", base / "study_textured"
        real.mkdir(parents=True, exist_ok=True)
        raw = data.raw_folder()
        for name in test:
            link = real / name
            if not link.exists():
                link.symlink_to((raw / name).resolve(), target_is_directory=True)
            if not any(fake.glob(f"{name}_*")):
                render = RenderOptions(views=1, size=self.scale.evaluation.size)
                texture_shape(run, raw / name, self.scale.study_textures, fake / name, render=render, progress=False)
        flat = base / "study_generated"
        flat.mkdir(exist_ok=True)
        for result in sorted(fake.glob("*/*/preview.png")):
            atomic_write_bytes(flat / f"{result.parent.name}.png", result.read_bytes())
        write_study(real, flat, base / "study", size=self.scale.evaluation.size)


class _Clock:
    """Wall and CPU seconds (this process and its finished children) since it was made."""

    def __init__(self):
        self.wall, self.cpu = time.perf_counter(), _cpu_seconds()

    def read(self) -> dict[str, float]:
        return {"wall": round(time.perf_counter() - self.wall, 1), "cpu": round(_cpu_seconds() - self.cpu, 1)}


def _cpu_seconds() -> float:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def write_previews(shapes, path: Path, size: int) -> None:
    """One contact sheet of the preview view of every generated shape (the figures' pictures)."""
    from tmnet_jax.eval.generation import render_shape
    from tmnet_jax.eval.render_compare import RenderProtocol
    from tmnet_jax.geometry.png import save_png
    from tmnet_jax.geometry.render import contact_sheet
    from tmnet_jax.pipeline.results import PREVIEW_VIEW

    protocol = RenderProtocol(views=12, size=size)
    images = [render_shape(list(s.parts.values()), protocol)[PREVIEW_VIEW] for s in shapes]
    save_png(path, contact_sheet(images, columns=min(8, len(images))))


def copy_shared_stages(base: Path, run: Path, seed_priors: tuple[str, ...] = ()) -> None:
    """Copy the stages an ablation shares with its base run (PartVAEs, SP-VAE, TextureVAE, encoded maps, the data
    set record, and the seed part's priors of the levels `seed_priors`) into `run`, each atomically and only when
    `run` lacks it."""
    from tmnet_jax.runs.layout import ENCODED, PART_VAE, SP_VAE, TEXTURE_VAE, prior_stage
    from tmnet_jax.runs.priors import SEED

    run.mkdir(parents=True, exist_ok=True)
    names = [PART_VAE, SP_VAE, TEXTURE_VAE, ENCODED]
    names += [prior_stage(level, SEED) for level in seed_priors]
    for name in names:
        target = run / name
        if target.exists():
            continue
        tmp = run / f".{name}.copying"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(base / name, tmp)
        tmp.rename(target)
    if not (run / "dataset.json").exists():
        atomic_write_bytes(run / "dataset.json", (base / "dataset.json").read_bytes())


def reproduce(
    table: str,
    data: str | Path,
    workdir: str | Path,
    *,
    weights: str | Path | None = None,
    scale: str | Scale = "cpu",
    workers: int = 2,
    progress: bool = True,
) -> dict[str, Any]:
    """Train, evaluate and tabulate one table (see the module docstring); returns what WORKDIR/TABLE.json holds.
    scale: a name of SCALES, or a Scale of one's own."""
    if table not in TABLES:
        raise TmnetError(f"unknown table {table!r}; one of {', '.join(TABLES)}")
    if not isinstance(scale, Scale) and scale not in SCALES:
        raise TmnetError(f"unknown scale {scale!r}; one of {', '.join(SCALES)}")
    scale = scale if isinstance(scale, Scale) else SCALES[scale]
    from tmnet_jax.data.dataset import Dataset

    workdir = Path(workdir)
    if weights is not None and not Path(weights).is_dir():
        raise TmnetError(f"{weights}: --weights must be a folder (holding {', '.join(WEIGHT_FILES.values())})")
    dataset = Dataset.open(data)
    job = Reproduction(table, dataset, workdir, scale, Path(weights) if weights else None, workers, progress)
    if table in ("table-2", "table-4", "table-5"):
        dataset.raw_folder()  # the ground truth (and the raw shapes to re-bake) must be there: fail before training
    workdir.mkdir(parents=True, exist_ok=True)
    rows = []
    with FolderLock(workdir, "reproduce folder"):
        for variant in variants(table, dataset, job.scale):
            seconds = job.train(variant)
            result = job.evaluate(variant)
            rows.append({"variant": variant.name, "label": variant.label, "l": job.data_at(variant.l).l}
                        | result | {"train_seconds": seconds})  # fmt: skip
        report = {
            "table": table,
            "scale": scale.name,
            "data": str(dataset.root),
            "category": dataset.category,
            "weights": {k: str(job.weight(k)) if job.weight(k) else None for k in WEIGHT_FILES},
            "paper": PAPER[table],
            "rows": rows,
        }
        from tmnet_jax.pipeline.reproduce_table import markdown

        atomic_write_json(workdir / f"{table}.json", report)
        atomic_write_bytes(workdir / f"{table}.md", markdown(report).encode("utf-8"))
    return report
