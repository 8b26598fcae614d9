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


def positive_int(text: str) -> int:
    value = _number(text, int)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not >= 1")
    return value


def non_negative_int(text: str) -> int:
    value = _number(text, int)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is not >= 0")
    return value


def positive_float(text: str) -> float:
    value = _number(text, float)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{value:g} is not > 0")
    return value


def non_negative_float(text: str) -> float:
    value = _number(text, float)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value:g} is not >= 0")
    return value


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
