"""argparse value types that check a command-line value before any work starts.

A bad value ends the command with argparse's one-line `wayfinder <cmd>: error: argument
--flag: ...` and exit code 2, never a traceback or a failure after minutes of work. The
rules are the library's (`values`, `highlevel.http_common.check_http_url`); this module
only parses the text and reports in argparse's terms.
"""

from __future__ import annotations

import argparse
import math

from wayfinder_jax.base import values


def _number(text: str, kind: type):
    try:
        value = kind(text)
    except ValueError:
        what = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _in(bounds: values.Bounds):
    """An argparse type: a number within `bounds`."""
    def parse(text: str):
        try:
            return bounds.check(_number(text, bounds.kind))
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None

    return parse


positive_int = _in(values.POSITIVE_INT)
non_negative_int = _in(values.NON_NEGATIVE_INT)
positive_float = _in(values.POSITIVE_FLOAT)
non_negative_float = _in(values.NON_NEGATIVE_FLOAT)
seconds = _in(values.SECONDS)
small_count = _in(values.SMALL_COUNT)
seed_value = _in(values.SEED)


def http_url(text: str) -> str:
    """An `http://` or `https://` URL with a host (and a valid port, if any)."""
    from wayfinder_jax.highlevel.http_common import check_http_url  # requests: not at --help

    try:
        return check_http_url(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
