"""`tmnet study`: the fooling-rate study of the paper's Table 4, as a self-contained web page.

`write_study(real, fake, out)` pairs every generated image with a real one (seeded), puts
the generated one on a random side, and writes OUT/index.html: one file, images inlined,
no network. A participant presses Start; each pair is shown for `seconds` (1 s in the
paper), then hidden, and the participant says which side was real (buttons or the arrow
keys). Answers are kept in the browser's local storage (a reloaded page resumes) and the
page offers them as a CSV at the end. OUT/study.json records the pairs and the seed.

`score(csv_paths)` turns one or more such CSVs (one per participant) into the fooling
rate: the share of answers that took the generated image for the real one, 50 % when
people cannot tell the two apart.

Inputs: a folder whose entries are PNG images, result folders of `tmnet generate` /
`tmnet texture` (their preview.png), or shapes (a mesh file or a folder of mesh files,
rendered from the preview viewpoint). A bad entry is skipped and reported.

The page holds which side is generated (it must, to export a self-scoring CSV): a
participant who reads the page's source can cheat. Run the study in person.
"""

from __future__ import annotations

import base64
import csv
import hashlib
import html
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.data.shapes import is_shape, load_shape_meshes, shape_name
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_bytes, atomic_write_json
from tmnet_jax.geometry.png import encode_png, read_png_rgb
from tmnet_jax.geometry.render import render_views, unit_cube_normalization
from tmnet_jax.pipeline.results import PREVIEW_VIEW

CSV_COLUMNS = ("study", "trial", "pair", "left", "right", "generated_side", "answer", "fooled", "response_ms")
MAX_IMAGES = 2000  # per side: the page inlines every image


class StudyError(TmnetError):
    """A study folder or answers file that cannot be used."""


def study_image(path: Path, size: int) -> np.ndarray:
    """(H, W, 3) uint8 image of one entry (see the module docstring)."""
    if path.is_file() and path.suffix.lower() == ".png":
        return read_png_rgb(path)
    if path.is_dir() and (path / "preview.png").is_file():
        return read_png_rgb(path / "preview.png")
    if is_shape(path):
        meshes = load_shape_meshes(path)
        norm = unit_cube_normalization(np.concatenate([m.vertices for m in meshes]))
        return render_views(meshes, views=12, size=size, normalization=norm)[PREVIEW_VIEW]
    raise StudyError(f"{path}: neither a PNG, a result folder with preview.png, nor a mesh shape")


def fit(image: np.ndarray, size: int) -> np.ndarray:
    """`image` scaled down (area averaging) so that its longer side is at most `size` pixels: the page shows
    renders at that size and inlines every image."""
    import cv2

    h, w = image.shape[:2]
    if max(h, w) <= size:
        return image
    scale = size / max(h, w)
    return cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)


def study_images(folder: str | Path, size: int = 256) -> tuple[dict[str, bytes], list[dict[str, str]]]:
    """({name: PNG bytes} of the usable entries of a folder, sorted, each at most `size` pixels on its longer side;
    [{"path", "reason"}] of the skipped)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise StudyError(f"{folder}: not a folder of images or shapes")
    images, skipped = {}, []
    for path in sorted(p for p in folder.iterdir() if not p.name.startswith(".")):
        if path.suffix.lower() in (".mtl", ".jpg", ".jpeg") or (path.is_file() and path.suffix == ".json"):
            continue  # companions of shapes and results, not entries
        try:
            images[shape_name(path)] = encode_png(fit(study_image(path, size), size))
        except TmnetError as exc:
            skipped.append({"path": str(path), "reason": str(exc)})
        if len(images) > MAX_IMAGES:
            raise StudyError(f"{folder}: over {MAX_IMAGES} images; a study page inlines them all: use a subset")
    if not images:
        raise StudyError(f"{folder}: no usable image, result folder or shape")
    return images, skipped


def make_pairs(real: list[str], fake: list[str], seed: int, count: int | None = None) -> list[dict[str, str]]:
    """[{"pair", "real", "generated", "generated_side"}]: each generated image (all, or `count` of them) with a
    real image (each used as evenly as possible), in a seeded random order and random sides."""
    rng = np.random.default_rng(seed)
    chosen = list(rng.permutation(fake))[: count or None]
    reals = [real[i % len(real)] for i in rng.permutation(max(len(chosen), len(real)))[: len(chosen)]]
    rng.shuffle(reals)
    sides = rng.integers(0, 2, len(chosen))
    return [
        {"pair": f"p{k:04d}", "real": r, "generated": g, "generated_side": "left" if s == 0 else "right"}
        for k, (r, g, s) in enumerate(zip(reals, chosen, sides))
    ]


def _data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def write_study(
    real: str | Path,
    fake: str | Path,
    out: str | Path,
    *,
    seed: int = 0,
    pairs: int | None = None,
    seconds: float = 1.0,
    size: int = 256,
) -> dict[str, Any]:
    """Write OUT/index.html and OUT/study.json (see the module docstring); returns the study record with
    "skipped" entries of both folders."""
    real_images, real_skipped = study_images(real, size)
    fake_images, fake_skipped = study_images(fake, size)
    trials = make_pairs(sorted(real_images), sorted(fake_images), seed, pairs)
    study_id = hashlib.sha256(json.dumps([trials, seed, seconds], sort_keys=True).encode()).hexdigest()[:12]
    images = {f"real/{n}": _data_uri(b) for n, b in real_images.items()}
    images |= {f"generated/{n}": _data_uri(b) for n, b in fake_images.items()}
    page_trials = [
        {
            "pair": t["pair"],
            "left": f"real/{t['real']}" if t["generated_side"] == "right" else f"generated/{t['generated']}",
            "right": f"generated/{t['generated']}" if t["generated_side"] == "right" else f"real/{t['real']}",
            "generated_side": t["generated_side"],
        }
        for t in trials
    ]
    used = {t["left"] for t in page_trials} | {t["right"] for t in page_trials}
    config = {"study": study_id, "seconds": seconds, "trials": page_trials, "columns": list(CSV_COLUMNS)}
    script_json = lambda value: json.dumps(value).replace("</", "<\\/")  # noqa: E731 (no "</script>" inside)
    values = {
        "CONFIG": script_json(config),
        "IMAGES": script_json({k: v for k, v in images.items() if k in used}),
        "SECONDS": html.escape(f"{seconds:g}"),
        "COUNT": str(len(trials)),
    }
    page = re.sub(r"__(CONFIG|IMAGES|SECONDS|COUNT)__", lambda m: values[m.group(1)], PAGE)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "index.html", page.encode("utf-8"))
    record = {
        "study": study_id,
        "seed": seed,
        "seconds": seconds,
        "real": str(real),
        "generated": str(fake),
        "pairs": trials,
        "skipped": real_skipped + fake_skipped,
    }
    atomic_write_json(out / "study.json", record)
    return record


def read_answers(path: str | Path) -> list[dict[str, str]]:
    """The rows of one answers CSV; StudyError naming the file (and line) when it is not one."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StudyError(f"{path}: no such answers file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError(f"{path}: cannot read as UTF-8 text ({exc})") from None
    reader = csv.DictReader(text.splitlines())
    if reader.fieldnames is None or tuple(reader.fieldnames) != CSV_COLUMNS:
        raise StudyError(f"{path}: not a tmnet study answers file (header must be {','.join(CSV_COLUMNS)})")
    rows = []
    for line, row in enumerate(reader, start=2):
        if row["answer"] not in ("left", "right") or row["generated_side"] not in ("left", "right"):
            raise StudyError(f"{path}: line {line}: answer and generated_side must be left or right")
        rows.append(row)
    if not rows:
        raise StudyError(f"{path}: holds no answer")
    return rows


def score(paths: list[str | Path]) -> dict[str, Any]:
    """Fooling rate over every answer of the CSVs: {"answers", "fooled", "fooling_rate", "stderr" (binomial),
    "participants": [{"file", "study", "answers", "fooling_rate"}]}. StudyError when the files come from
    different studies or repeat a trial."""
    per_file, studies, fooled_all = [], set(), []
    for path in paths:
        rows = read_answers(path)
        trials = [r["trial"] for r in rows]
        if len(set(trials)) != len(trials):
            raise StudyError(f"{path}: a trial is answered twice")
        fooled = [r["answer"] == r["generated_side"] for r in rows]
        studies |= {r["study"] for r in rows}
        fooled_all += fooled
        per_file.append(
            {"file": str(path), "study": rows[0]["study"], "answers": len(rows), "fooling_rate": float(np.mean(fooled))}
        )
    if len(studies) > 1:
        raise StudyError(f"answers from {len(studies)} different studies: {', '.join(sorted(studies))}")
    rate = float(np.mean(fooled_all))
    return {
        "answers": len(fooled_all),
        "fooled": int(np.sum(fooled_all)),
        "fooling_rate": rate,
        "stderr": float(np.sqrt(rate * (1.0 - rate) / len(fooled_all))),
        "participants": per_file,
    }


PAGE = r"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>tmnet study</title>
<style>
body { font: 16px system-ui, sans-serif; margin: 0; background: #f4f4f4; color: #222; text-align: center; }
main { max-width: 900px; margin: 2em auto; }
#pair { display: flex; gap: 24px; justify-content: center; min-height: 300px; align-items: center; }
#pair img { width: 45%; max-width: 400px; background: white; border: 1px solid #ccc; }
button { font-size: 18px; padding: 0.5em 1.5em; margin: 0.5em; }
.hidden { display: none; }
#progress { color: #666; }
</style></head>
<body><main>
<h1>Which one is real?</h1>
<section id="intro">
<p>You will see __COUNT__ pairs of images. Each pair shows for __SECONDS__ s. One image of every pair is a
real textured shape, the other is generated. After each pair, say which one you think is <b>real</b>.</p>
<button id="start">Start</button>
</section>
<section id="trial" class="hidden">
<p id="progress"></p>
<div id="pair"><img id="left" alt="left image"><img id="right" alt="right image"></div>
<div id="ask" class="hidden"><p>Which image was real?</p>
<button id="answer-left">&larr; Left</button><button id="answer-right">Right &rarr;</button></div>
</section>
<section id="done" class="hidden">
<p>Thank you. Please download your answers and send the file to the study's organiser.</p>
<button id="download">Download answers (CSV)</button>
<pre id="csv" class="hidden"></pre>
</section>
</main>
<script>
const CONFIG = __CONFIG__;
const IMAGES = __IMAGES__;
const KEY = "tmnet-study-" + CONFIG.study;
const auto = new URLSearchParams(location.hash.slice(1)).get("auto");
let answers = JSON.parse(localStorage.getItem(KEY) || "[]");
let shownAt = 0, waiting = false;
const $ = (id) => document.getElementById(id);

function csvText() {
  const lines = [CONFIG.columns.join(",")];
  const q = (v) => (/[",\n\r]/.test(String(v)) ? '"' + String(v).replace(/"/g, '""') + '"' : String(v));
  for (const a of answers) lines.push(CONFIG.columns.map((c) => q(a[c])).join(","));
  return lines.join("\n") + "\n";
}
function finish() {
  $("intro").classList.add("hidden"); $("trial").classList.add("hidden"); $("done").classList.remove("hidden");
  $("csv").textContent = csvText();
  if (auto) $("csv").classList.remove("hidden");
}
function next() {
  const k = answers.length;
  if (k >= CONFIG.trials.length) { finish(); return; }
  const t = CONFIG.trials[k];
  $("progress").textContent = "pair " + (k + 1) + " of " + CONFIG.trials.length;
  $("ask").classList.add("hidden");
  $("left").src = IMAGES[t.left]; $("right").src = IMAGES[t.right];
  $("pair").style.visibility = "visible";
  setTimeout(() => {
    $("pair").style.visibility = "hidden"; $("ask").classList.remove("hidden");
    waiting = true; shownAt = performance.now();
    if (auto) answer(auto === "generated" ? t.generated_side : auto);
  }, CONFIG.seconds * 1000);
}
function answer(side) {
  if (!waiting) return;
  waiting = false;
  const k = answers.length, t = CONFIG.trials[k];
  answers.push({study: CONFIG.study, trial: k, pair: t.pair, left: t.left, right: t.right,
                generated_side: t.generated_side, answer: side, fooled: side === t.generated_side ? 1 : 0,
                response_ms: Math.round(performance.now() - shownAt)});
  localStorage.setItem(KEY, JSON.stringify(answers));
  next();
}
$("start").onclick = () => { $("intro").classList.add("hidden"); $("trial").classList.remove("hidden"); next(); };
$("answer-left").onclick = () => answer("left");
$("answer-right").onclick = () => answer("right");
document.addEventListener("keydown", (e) => {
  if (e.key === "ArrowLeft") answer("left");
  if (e.key === "ArrowRight") answer("right");
});
$("download").onclick = () => {
  const url = URL.createObjectURL(new Blob([csvText()], {type: "text/csv"}));
  const a = document.createElement("a"); a.href = url; a.download = "tmnet_study_" + CONFIG.study + ".csv";
  a.click(); URL.revokeObjectURL(url);
};
if (answers.length) $("start").textContent = "Resume (" + answers.length + " answered)";
if (auto) $("start").click();
</script>
</body></html>
"""
