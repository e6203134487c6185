"""A small progress reporter with rate and ETA, writing to stderr; a context manager.

On a terminal it redraws one line per bar (one bar per stage or long loop). Elsewhere (a pipe, a
log file, CI) it stays quiet until the bar ends and then prints its final line (count, time, rate),
unless TMNET_PROGRESS=lines asks for a line per update there too (at most every `min_interval`
seconds: for following a long job's log with `tail -f`).
"""

from __future__ import annotations

import os
import sys
import time

LINES = "lines"  # TMNET_PROGRESS=lines: periodic lines when the output is not a terminal


def _format_seconds(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Progress:
    """Progress over `total` items: `with Progress(total, label) as bar: ... bar.update(n=1, **info)`
    (or call `close()` when done)."""

    def __init__(
        self,
        total: int,
        label: str = "",
        stream=None,
        min_interval: float = 1.0,
        enabled: bool = True,
        initial: int = 0,
    ):
        self.total = max(int(total), 0)
        self.initial = int(initial)  # items done before this process started (a resumed job)
        self.label = label
        self.stream = stream or sys.stderr
        self.min_interval = min_interval
        self.enabled = enabled
        self.done = self.initial
        self.start = time.perf_counter()
        self._last = 0.0
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._lines = self._tty or os.environ.get("TMNET_PROGRESS", "").strip().lower() == LINES
        self._info: dict = {}
        self._closed = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def elapsed(self) -> float:
        """Seconds since this reporter started."""
        return time.perf_counter() - self.start

    @property
    def rate(self) -> float:
        """Items per second done by this process."""
        elapsed = self.elapsed
        return (self.done - self.initial) / elapsed if elapsed > 0 else 0.0

    def line(self, info: dict | None = None) -> str:
        elapsed, rate = self.elapsed, self.rate
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        width = 24
        filled = int(width * self.done / self.total) if self.total else width
        bar = "#" * filled + "-" * (width - filled)
        extra = " ".join(f"{k}={v}" for k, v in (info or {}).items())
        eta_text = _format_seconds(eta) if eta == eta else "--:--"
        return (
            f"{self.label} [{bar}] {self.done}/{self.total} "
            f"{_format_seconds(elapsed)}<{eta_text} {rate:.2f}/s {extra}".rstrip()
        )

    def update(self, n: int = 1, **info) -> None:
        """Count `n` more items done; `info` (key=value) is shown after the rate."""
        self.done += n
        self._info = info
        if not self.enabled or not self._lines:
            return
        now = time.perf_counter()
        if self.done < self.total and now - self._last < self.min_interval:
            return
        self._last = now
        text = self.line(info)
        if self._tty:
            self.stream.write("\r" + text + "\x1b[K")
            if self.done >= self.total:
                self.stream.write("\n")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the bar: on a terminal a new line after an unfinished bar; elsewhere (quiet) its final line."""
        if self._closed or not self.enabled:
            self._closed = True
            return
        self._closed = True
        if self._tty:
            if self.done < self.total:
                self.stream.write("\n")
        elif not self._lines or self.done < self.total or self._last == 0.0:
            self.stream.write(self.line(self._info) + "\n")
        self.stream.flush()
