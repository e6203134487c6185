"""A small progress reporter with rate and ETA, writing to stderr.

On a terminal it redraws one line; elsewhere (CI, log files) it prints a line
per update, at most every `min_interval` seconds, plus the final one.
"""

from __future__ import annotations

import sys
import time


def _format_seconds(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Progress:
    """Progress over `total` items: call `update(n=1, **info)`, then `close()`."""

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
        self.done += n
        if not self.enabled:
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
        if self.enabled and self._tty and self.done < self.total:
            self.stream.write("\n")
            self.stream.flush()
