"""`tmnet study`: the fooling-rate page in a real headless Chromium, and scoring its CSV."""

import html
import json
import re

import numpy as np
import pytest
from browser import dump_dom, need_chromium

from tmnet_jax.cli import main
from tmnet_jax.geometry.png import save_png
from tmnet_jax.pipeline.study import CSV_COLUMNS, StudyError, make_pairs, score


def _images(folder, names, value):
    folder.mkdir(parents=True)
    for k, name in enumerate(names):
        image = np.full((32, 40, 3), value, np.uint8)
        image[: 4 + k] = 255 - value  # a different picture per file
        save_png(folder / f"{name}.png", image)


def _write_csv(path, rows):
    lines = [",".join(CSV_COLUMNS)] + [",".join(str(r[c]) for c in CSV_COLUMNS) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def test_large_images_are_scaled_to_the_study_size(tmp_path):
    import cv2

    from tmnet_jax.pipeline.study import study_images

    save_png(tmp_path / "big.png", np.full((600, 300, 3), 90, np.uint8))
    save_png(tmp_path / "small.png", np.full((20, 40, 3), 90, np.uint8))
    images, skipped = study_images(tmp_path, size=100)
    shapes = {n: cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED).shape[:2] for n, b in images.items()}
    assert shapes == {"big": (100, 50), "small": (20, 40)} and not skipped


def test_pairs_use_every_generated_image_once_and_balance_the_real_ones():
    pairs = make_pairs(["r0", "r1"], [f"g{k}" for k in range(6)], seed=3)
    assert sorted(p["generated"] for p in pairs) == [f"g{k}" for k in range(6)]
    assert sorted(p["real"] for p in pairs) == ["r0"] * 3 + ["r1"] * 3
    assert {p["generated_side"] for p in pairs} == {"left", "right"}
    assert make_pairs(["r0", "r1"], [f"g{k}" for k in range(6)], seed=3) == pairs
    assert len(make_pairs(["r0"], ["g0", "g1", "g2"], seed=0, count=2)) == 2


def test_score_is_the_share_of_generated_images_taken_for_real(tmp_path):
    rows = [
        {"study": "s", "trial": k, "pair": f"p{k}", "left": "a", "right": "b", "generated_side": side,
         "answer": answer, "fooled": int(side == answer), "response_ms": 300}
        for k, (side, answer) in enumerate([("left", "left"), ("left", "right"), ("right", "right"), ("right", "left")])
    ]  # fmt: skip
    _write_csv(tmp_path / "a.csv", rows)
    _write_csv(tmp_path / "b.csv", rows[:1])
    result = score([tmp_path / "a.csv", tmp_path / "b.csv"])
    assert result["answers"] == 5 and result["fooled"] == 3 and result["fooling_rate"] == pytest.approx(0.6)
    assert result["stderr"] == pytest.approx(np.sqrt(0.6 * 0.4 / 5))
    _write_csv(tmp_path / "other.csv", [rows[0] | {"study": "t"}])
    with pytest.raises(StudyError, match="2 different studies"):
        score([tmp_path / "a.csv", tmp_path / "other.csv"])
    (tmp_path / "bad.csv").write_text("trial,answer\n1,left\n")
    with pytest.raises(StudyError, match="bad.csv: not a tmnet study answers file"):
        score([tmp_path / "bad.csv"])
    _write_csv(tmp_path / "worse.csv", [rows[0] | {"answer": "up"}])
    with pytest.raises(StudyError, match="worse.csv: line 2: answer"):
        score([tmp_path / "worse.csv"])


def _run_page(page, auto, profile):
    dom = dump_dom(f"file://{page}#auto={auto}", profile)
    match = re.search(r'<pre id="csv"[^>]*>(.*?)</pre>', dom, re.S)
    assert match, dom[-2000:]
    return html.unescape(match.group(1))


def test_the_study_page_runs_in_chromium_and_its_csv_scores(tmp_path, capsys):
    need_chromium()
    real, fake, kit = tmp_path / "real", tmp_path / "fake", tmp_path / "kit"
    _images(real, ["r0", "r1", "r2"], 40)
    _images(fake, ["g0", "g1", "g2", "g3", 'g,"4'], 200)  # a name that needs CSV quoting
    (fake / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    args = ["study", "--real", str(real), "--fake", str(fake), "--out", str(kit), "--seconds", "0.05", "--seed", "1"]
    assert main(args) == 0
    assert "tmnet: skipped" in capsys.readouterr().err
    study = json.loads((kit / "study.json").read_text())
    assert len(study["pairs"]) == 5 and [s["path"] for s in study["skipped"]] == [str(fake / "broken.png")]
    page = (kit / "index.html").read_text()
    assert "http://" not in page and "https://" not in page  # self-contained: nothing to fetch
    sides = [p["generated_side"] for p in study["pairs"]]
    for auto, expected in (("generated", 1.0), ("left", sides.count("left") / 5)):
        answers = tmp_path / f"{auto}.csv"
        answers.write_text(_run_page(kit / "index.html", auto, tmp_path / f"profile_{auto}"))
        assert main(["study", "--score", str(answers), "--json", str(tmp_path / f"{auto}.json")]) == 0
        result = json.loads((tmp_path / f"{auto}.json").read_text())
        assert result["answers"] == 5 and result["fooling_rate"] == pytest.approx(expected)
        assert result["participants"][0]["study"] == study["study"]
    assert 'g,"4' in (tmp_path / "left.csv").read_text().replace('""', '"')


def test_study_errors_are_one_line(tmp_path, capsys):
    assert main(["study", "--real", str(tmp_path / "none"), "--fake", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert main(["study", "--score", str(tmp_path / "missing.csv")]) == 2
    assert main(["study", "--real", str(tmp_path)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 3 and "none: not a folder" in lines[0] and "no such answers file" in lines[1]
    assert "--real R --fake F --out DIR" in lines[2]
