"""`tmnet plot`: one figure per stage from the metrics the trainers log, the points exactly those metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tmnet_jax.cli import main
from tmnet_jax.pipeline.plots import plot_run, smoothed, stage_figure, stage_metrics
from tmnet_jax.runs.metrics import MetricsWriter


def _run(tmp_path):
    """A run folder with two stages' metrics, written by the trainers' own MetricsWriter, and one eval.json."""
    run = tmp_path / "run"
    rng = np.random.default_rng(0)
    for stage, steps in (("texture_vae", 40), ("part_vae/back", 12)):
        writer = MetricsWriter(run / stage, tensorboard=False)
        for step in range(1, steps + 1):
            loss = 10.0 * np.exp(-step / 5) + 0.01 * rng.random()
            writer.write(step * 10, {"loss": loss, "perplexity_top": 3.0 + step, "nan_metric": float("nan")})
        writer.close()
    (run / "texture_vae" / "eval.json").write_text(json.dumps({"psnr": 24.5, "split": "test", "seam": {"in": 0.1}}))
    return run


def test_one_figure_per_stage_with_the_logged_points(tmp_path):
    run = _run(tmp_path)
    pngs = plot_run(run)
    assert sorted(p.name for p in pngs) == ["part_vae-back.png", "texture_vae.png"]
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.with_suffix(".svg").read_text().startswith("<?xml")
    assert 'src="texture_vae.png"' in (run / "plots" / "index.html").read_text()
    records = stage_metrics(run)["texture_vae"]
    figure = stage_figure("texture_vae", records, {"psnr": 24.5})
    panels = {ax.get_title(): ax for ax in figure.axes if ax.get_title()}
    assert set(panels) == {"loss", "perplexity_top"}  # a metric that was never finite has no panel
    for key, ax in panels.items():
        raw, smooth = ax.lines[0].get_xydata(), ax.lines[1].get_xydata()
        np.testing.assert_array_equal(raw[:, 0], [r["step"] for r in records])
        np.testing.assert_array_equal(raw[:, 1], [r[key] for r in records])
        np.testing.assert_allclose(smooth[:, 1], smoothed(raw[:, 1]))
    assert panels["loss"].get_yscale() == "log" and panels["perplexity_top"].get_yscale() == "linear"
    texts = [t.get_text() for ax in figure.axes for t in ax.texts]
    assert any("psnr: 24.5" in t for t in texts)


def test_smoothing_is_a_bias_corrected_moving_average():
    values = np.array([4.0, 2.0, 6.0])
    w = 0.8
    expected = [4.0, (w * 0.2 * 4 + 0.2 * 2) / (1 - w**2), None]
    expected[2] = (w * (w * 0.2 * 4 + 0.2 * 2) + 0.2 * 6) / (1 - w**3)
    np.testing.assert_allclose(smoothed(values, w), expected)
    np.testing.assert_allclose(smoothed(np.full(5, 3.0)), 3.0)


def test_plot_cli_and_a_folder_without_metrics(tmp_path, capsys):
    run = _run(tmp_path)
    assert main(["plot", str(run), "--out", str(tmp_path / "figs")]) == 0
    assert "2 stage figures" in capsys.readouterr().out and (tmp_path / "figs" / "texture_vae.svg").is_file()
    (tmp_path / "empty").mkdir()
    assert main(["plot", str(tmp_path / "empty")]) == 2
    assert "no stage has logged metrics" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["plot"])
