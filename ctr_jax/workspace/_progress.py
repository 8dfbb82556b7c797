"""The progress line of a long run."""

from __future__ import annotations

import math
import sys
import time

# --- progress -----------------------------------------------------------------------------


class Progress:
    """A one-line progress bar with samples per second and time remaining.

    **Arguments:**

    - `total`: samples in the run; `done`: already finished (a resumed run).
    - `enabled`: `None` draws only when `stream` is a terminal.
    - `stream`: default `sys.stderr`.
    """

    def __init__(self, total: int, done: int = 0, *, enabled: bool | None = None,
                 stream=None, label: str = "workspace", width: int = 28):
        self.stream = sys.stderr if stream is None else stream
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled, self.total, self.done, self.label = enabled, total, done, label
        self.width, self.start_done = width, done
        self.start = time.perf_counter()
        self._last_draw = 0.0
        self._draw(force=True)

    def rate(self) -> float:
        elapsed = time.perf_counter() - self.start
        return (self.done - self.start_done) / elapsed if elapsed > 0 else 0.0

    def update(self, n: int) -> None:
        self.done += n
        self._draw(force=self.done >= self.total)

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        filled = int(round(frac * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        rate = self.rate()
        if self.done == self.start_done:
            tail = "compiling..."
        else:
            remaining = (self.total - self.done) / rate if rate > 0 else float("inf")
            tail = f"{rate:,.0f} samples/s  ETA {_clock(remaining)}"
        return (f"{self.label} [{bar}] {self.done:,}/{self.total:,} {100 * frac:3.0f}%  "
                f"{tail}")

    def _draw(self, force=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last_draw < 0.1:
            return
        self._last_draw = now
        self.stream.write("\r" + self.line() + "\033[K")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"
