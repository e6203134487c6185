"""WORKDIR/TABLE.md of `tmnet reproduce`: this run's numbers, then the paper's, as Markdown tables."""

from __future__ import annotations

from typing import Any, Callable

Column = tuple[str, Callable[[dict[str, Any]], Any]]


def _num(value, spec: str = ".3f") -> str:
    return "n/a" if value is None else format(value, spec)


def _minutes(seconds: dict[str, float] | None) -> str:
    return "n/a" if not seconds else f"{seconds['wall'] / 60:.1f} / {seconds['cpu'] / 60:.1f}"


def _kid(kid: dict) -> str:
    return "n/a" if kid.get("value") is None else f"{kid['value']:.4f} ± {kid['stderr']:.4f}"


def _nll(metrics: dict) -> str:
    nll = metrics.get("prior_nll_bits_per_token", {})
    return ", ".join(f"{k} {v:.2f}" for k, v in nll.items() if v is not None) or "n/a"


def _median(stats: dict) -> str:
    return _num(stats.get("median")) if stats.get("count") else "n/a"


AUTOENCODING: list[Column] = [
    ("SSIM alpha", lambda m: _num(m["ssim_alpha"])),
    ("SSIM colour", lambda m: _num(m["ssim_color"])),
    ("LPIPS", lambda m: _num(m["lpips"])),
    ("test shapes", lambda m: m["shapes"]),
]
GENERATION: list[Column] = [
    ("FID", lambda m: _num(m["fid"]["value"], ".1f")),
    ("KID", lambda m: _kid(m["kid"])),
    ("TextureVAE FD*", lambda m: _num(m["fid"]["texture_vae_fd"], ".2f")),
    ("TextureVAE KID*", lambda m: _num(m["kid"]["texture_vae_kid"]["kid"], ".4f")),
    ("generated", lambda m: m["fid"]["protocol"]["generated"]),
]
DIVERSITY: list[Column] = [
    ("LPIPS", lambda m: _num(m["lpips"])),
    ("1 - SSIM", lambda m: _num(m["one_minus_ssim"])),
    ("shapes x textures", lambda m: f"{m['shapes']} x {m['textures_per_shape']}"),
]
ABLATION: list[Column] = [
    ("seed colour distance, generated (median)", lambda m: _median(m["coherence_generated"])),
    ("same, data (median)", lambda m: _median(m["coherence_data"])),
    ("prior held-out NLL, bits/token", _nll),
    ("TextureVAE KID*", lambda m: _num(m["kid"]["texture_vae_kid"]["kid"], ".4f")),
    ("FID", lambda m: _num(m["fid"]["value"], ".1f")),
]
GUIDED: list[Column] = [
    ("masked SSIM, guided", lambda m: _num(m["guided"]["masked_ssim"])),
    ("unguided", lambda m: _num(m["unguided"]["masked_ssim"])),
    ("Lab histogram EMD, guided", lambda m: _num(m["guided"]["histogram_emd"], ".2f")),
    ("unguided", lambda m: _num(m["unguided"]["histogram_emd"], ".2f")),
    ("camera IoU, estimated / known", lambda m: f"{m['camera']['estimated_iou']:.3f} / {m['camera']['known_iou']:.3f}"),
    ("camera error, degrees", lambda m: _num(m["camera"]["angle_error_deg"], ".1f")),
    ("shapes x samples", lambda m: f"{m['shapes']} x {m['samples']}"),
]
COLUMNS = {
    "table-2": AUTOENCODING,
    "table-3": GENERATION,
    "table-4": DIVERSITY,
    "table-5": AUTOENCODING,
    "fig-16": GUIDED,
    "fig-19": ABLATION,
    "fig-21": ABLATION,
}
NOTES = {
    "table-2": "SSIM alpha is the paper's measure (grey renders, alpha kept).",
    "table-3": "* on this run's TextureVAE features: compares runs of this project, not comparable with the paper.",
    "table-4": "The fooling rate needs people: open the study page and score its CSVs with `tmnet study --score`.",
    "table-5": "The paper's Table 5 measures textured autoencoding: compare with SSIM colour.",
    "fig-16": "Each held-out shape is textured from a render of its ground truth (the guide) and without it, "
    "and rendered in the guide's view: SSIM over the guide's foreground (higher is closer) and the earth mover's "
    "distance between Lab colour histograms (lower is closer). Guided is plain conditional sampling (`guidance` "
    "0). The picture: per shape, the guide, the guided results, then the unguided ones.",
    "fig-19": "Seed colour distance: mean distance between each other part's mean opaque RGB and the seed part's "
    "(0 = the same colour). * TextureVAE features, this project only.",
    "fig-21": "Seed colour distance: mean distance between each other part's mean opaque RGB and the seed part's "
    "(0 = the same colour). * TextureVAE features, this project only.",
}


def _table(header: list[str], rows: list[list[Any]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]


def paper_rows(table: str, paper: dict, category: str) -> list[str]:
    """The paper's numbers of a table as Markdown lines (nothing for the figures)."""
    rows = paper["rows"]
    if not rows:
        return ["The paper reports no numbers for this figure."]
    if table == "table-4":
        return _table(
            ["method", "fooling rate", "LPIPS"],
            [[m, f"{v['fooling_rate']:.1%}", f"{v['lpips']:.3f}"] for m, v in rows.items()],
        )
    if table == "table-5":
        ((method, values),) = rows.items()
        return _table(["l", *map(str, values)], [[method, *(f"{v:.3f}" for v in values.values())]])
    cats = ("car", "chair", "plane", "table")
    lines = _table(["method", *cats], [[m, *(_num(v.get(c)) for c in cats)] for m, v in rows.items()])
    return lines + ["", f"This data set's category: {category}."]


def markdown(report: dict[str, Any]) -> str:
    """The Markdown page of a reproduce report (WORKDIR/TABLE.json)."""
    table, paper = report["table"], report["paper"]
    columns = COLUMNS[table]
    lines = [
        f"# {paper['title']}",
        "",
        f"`tmnet reproduce {table} --scale {report['scale']}` on {report['data']} ({report['category']}).",
        "",
        "## This run",
        "",
    ]
    header = ["variant", *([] if table != "table-5" else ["l"]), *(c for c, _ in columns), "train min (wall / CPU)",
              "eval min (wall / CPU)"]  # fmt: skip
    rows = [
        [r["label"], *([] if table != "table-5" else [r["l"]]), *(f(r["metrics"]) for _, f in columns),
         _minutes(r.get("train_seconds")), _minutes(r.get("eval_seconds"))]
        for r in report["rows"]
    ]  # fmt: skip
    lines += _table(header, rows) + ["", NOTES[table]]
    for r in report["rows"]:
        if "study" in r["metrics"]:
            lines += ["", f"Study page ({r['label']}): `{r['metrics']['study']}`."]
        if "previews" in r["metrics"]:
            lines += ["", f"{r['label']}, generated shapes: ![{r['label']}]({table}/{r['metrics']['previews']})"]
    lines += ["", "## The paper", ""] + paper_rows(table, paper, report["category"])
    weights = ", ".join(f"{k}: {v or 'none'}" for k, v in report["weights"].items())
    return "\n".join(lines + ["", f"Weights: {weights}.", ""])
