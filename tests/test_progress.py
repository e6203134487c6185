"""The progress reporter: one redrawn line per bar on a terminal, quiet elsewhere until the bar ends."""

from __future__ import annotations

import io

import pytest

from tmnet_jax.progress import Progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_pipe_gets_one_final_line_per_bar(monkeypatch):
    monkeypatch.delenv("TMNET_PROGRESS", raising=False)
    out = io.StringIO()
    with Progress(3, "encode", stream=out, min_interval=0.0) as bar:
        for name in ("a", "b", "c"):
            bar.update(shape=name)
            assert out.getvalue() == ""  # quiet while it runs
    (line,) = out.getvalue().splitlines()
    assert line.startswith("encode [########################] 3/3 ") and "/s" in line and line.endswith("shape=c")


def test_lines_on_request_for_following_a_log(monkeypatch):
    monkeypatch.setenv("TMNET_PROGRESS", "lines")
    out = io.StringIO()
    with Progress(3, "train", stream=out, min_interval=0.0) as bar:
        for _ in range(3):
            bar.update()
    lines = out.getvalue().splitlines()
    assert [line.split("] ")[1].split()[0] for line in lines] == ["1/3", "2/3", "3/3"]  # the last one once


def test_a_terminal_redraws_one_line_and_ends_it():
    out = _Terminal()
    bar = Progress(4, "generate", stream=out, min_interval=0.0)
    bar.update(2)
    assert out.getvalue().startswith("\r") and "2/4" in out.getvalue() and "\n" not in out.getvalue()
    bar.close()  # unfinished: the next output starts on a new line
    assert out.getvalue().endswith("\n") and out.getvalue().count("\n") == 1
    bar.close()
    assert out.getvalue().count("\n") == 1  # closing twice writes nothing more


def test_the_bar_ends_when_the_work_fails_and_disabled_bars_are_silent(monkeypatch):
    monkeypatch.delenv("TMNET_PROGRESS", raising=False)
    out = io.StringIO()
    with pytest.raises(RuntimeError):
        with Progress(5, "prepare", stream=out) as bar:
            bar.update()
            raise RuntimeError("boom")
    assert "1/5" in out.getvalue()  # where it stopped
    silent = io.StringIO()
    with Progress(2, "x", stream=silent, enabled=False) as bar:
        bar.update(2)
    assert silent.getvalue() == ""
