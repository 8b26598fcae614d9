"""Checked values every layer shares: a number's allowed range (`Bounds`) and the ranges
the options records and the command line both check.

    SEED.check(7)          # 7
    SECONDS.check(0.0)     # ValueError: 0 is not > 0

Each check raises ValueError with a one-line reason; `cli.arg_types` turns these into
argparse types (`wayfinder <cmd>: error: argument --flag: ...`), and the options records
(`experiments.eval_options`, `experiments.training`) check values given from code with them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Bounds:
    """A finite `kind` number >= `low` (> `low` when `strict`), at most `high` when given."""

    kind: type
    low: float
    strict: bool = False
    high: float | None = None

    def check(self, value):
        """`value` when it is in range; ValueError saying why not."""
        if isinstance(value, bool) or not isinstance(value, (int, float) if self.kind is float
                                                     else int):
            what = "an integer" if self.kind is int else "a number"
            raise ValueError(f"{value!r} is not {what}")
        if not math.isfinite(value):
            raise ValueError(f"{value!r} is not a finite number")
        if value < self.low or (self.strict and value == self.low):
            raise ValueError(f"{value:g} is not {'>' if self.strict else '>='} {self.low:g}")
        if self.high is not None and value > self.high:
            raise ValueError(f"{value:g} is more than {self.high:g}")
        return value


POSITIVE_INT = Bounds(int, 1)
NON_NEGATIVE_INT = Bounds(int, 0)
POSITIVE_FLOAT = Bounds(float, 0.0, strict=True)
NON_NEGATIVE_FLOAT = Bounds(float, 0.0)
SECONDS = Bounds(float, 0.0, strict=True, high=86_400.0)
"""A wait in seconds: > 0 and at most a day."""
SMALL_COUNT = Bounds(int, 1, high=10_000)
"""A count that sizes per-episode work (a window, queries): 1 to 10,000."""
SEED = Bounds(int, 0, high=2 ** 32 - 1)
"""A random seed: 0 to 2^32 - 1 (a PRNG key's range)."""
