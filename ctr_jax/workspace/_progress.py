"""The progress bar of a long run (tqdm)."""

from __future__ import annotations

import sys

from tqdm import tqdm


class Progress:
    """A progress bar of samples with samples per second and time remaining, drawn by
    `tqdm` on `stream`; updated as chunks finish (on any executor: the count is of
    chunks stored, cluster-wide).

    **Arguments:**

    - `total`: samples in the run; `done`: already finished (a resumed run).
    - `enabled`: `None` draws only when `stream` is a terminal.
    - `stream`: default `sys.stderr`.
    - `label`: the text before the bar.
    """

    def __init__(self, total: int, done: int = 0, *, enabled: bool | None = None,
                 stream=None, label: str = "workspace"):
        self.stream = sys.stderr if stream is None else stream
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled, self.total, self.done = enabled, total, done
        self._bar = tqdm(total=total, initial=done, desc=label, unit=" samples",
                         unit_scale=False, file=self.stream, disable=not enabled,
                         dynamic_ncols=True, mininterval=0.1,
                         bar_format="{desc} {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                         "[{elapsed}, ETA {remaining}, {rate_fmt}]{postfix}")
        if done < total:
            self._bar.set_postfix_str("compiling...", refresh=True)
        self._compiling = done < total

    def update(self, n: int) -> None:
        self.done += n
        if self._compiling:
            self._compiling = False
            self._bar.set_postfix_str("", refresh=False)
        self._bar.update(n)

    def close(self) -> None:
        self._bar.close()
