"""A small dependency-free progress bar for long host-side loops (stderr, throttled)."""

from __future__ import annotations

import sys
import time


class Progress:
    """`with Progress(total, "cache") as bar: bar.update(n)`; prints rate and ETA.

    `initial`: units done before this process (a resume's): the bar and count start there,
    the rate and ETA count only the units done since."""

    def __init__(self, total: int, label: str, *, unit: str = "it", stream=None,
                 min_interval_s: float = 0.5, enabled: bool = True, initial: int = 0):
        self.total, self.label, self.unit = max(int(total), 1), label, unit
        self.stream = stream if stream is not None else sys.stderr
        self.min_interval_s = min_interval_s
        self.initial = self.done = min(int(initial), self.total)
        self.enabled = enabled
        self._start = self._last = time.perf_counter()

    def __enter__(self) -> Progress:
        self._draw()
        return self

    def __exit__(self, *exc) -> None:
        self._draw(final=True)

    def update(self, n: int = 1) -> None:
        self.done = min(self.done + int(n), self.total)
        now = time.perf_counter()
        if now - self._last >= self.min_interval_s or self.done == self.total:
            self._last = now
            self._draw()

    def _draw(self, final: bool = False) -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self._start
        frac = self.done / self.total
        rate = (self.done - self.initial) / elapsed if elapsed > 0 else 0.0
        eta = f"{(self.total - self.done) / rate:5.1f}s" if rate > 0 else "    -"
        filled = int(30 * frac)
        bar = "#" * filled + "-" * (30 - filled)
        line = (f"\r{self.label} [{bar}] {self.done}/{self.total} {self.unit} "
                f"{rate:,.0f}/s elapsed {elapsed:5.1f}s eta {eta}")
        self.stream.write(line + ("\n" if final else ""))
        self.stream.flush()
