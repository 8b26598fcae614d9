"""argparse value types that check a command-line value before any work starts.

A bad value ends the command with argparse's one-line `wayfinder <cmd>: error: argument
--flag: ...` and exit code 2, never a traceback or a failure after minutes of work.
"""

from __future__ import annotations

import argparse
import math
from urllib.parse import urlsplit


def _number(text: str, kind: type):
    try:
        value = kind(text)
    except ValueError:
        what = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _at_least(kind: type, low: float, strict: bool, high: float | None = None):
    """An argparse type: a `kind` number >= `low` (> `low` when `strict`), and at most
    `high` when given (a value that would size a loop or a wait)."""
    def parse(text: str):
        value = _number(text, kind)
        if value < low or (strict and value == low):
            raise argparse.ArgumentTypeError(f"{value:g} is not {'>' if strict else '>='} "
                                             f"{low:g}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"{value:g} is more than {high:g}")
        return value

    return parse


positive_int = _at_least(int, 1, strict=False)
non_negative_int = _at_least(int, 0, strict=False)
positive_float = _at_least(float, 0.0, strict=True)
non_negative_float = _at_least(float, 0.0, strict=False)
seconds = _at_least(float, 0.0, strict=True, high=86_400.0)
"""A wait in seconds: > 0 and at most a day."""
small_count = _at_least(int, 1, strict=False, high=10_000)
"""A count that sizes per-episode work (a window, queries): 1 to 10,000."""
seed_value = _at_least(int, 0, strict=False, high=2 ** 32 - 1)
"""A random seed: 0 to 2^32 - 1 (a PRNG key's range)."""


def http_url(text: str) -> str:
    """An `http://` or `https://` URL with a host (and a valid port, if any)."""
    from wayfinder_jax.highlevel.http_common import redact_url

    try:
        parts = urlsplit(text)
        parts.port  # noqa: B018  (raises ValueError for a bad port)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{redact_url(text)!r} is not a URL ({err})") from None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise argparse.ArgumentTypeError(f"{redact_url(text)!r} is not an http:// or https:// "
                                         f"URL with a host")
    return text
