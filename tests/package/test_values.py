import argparse

import pytest

from wayfinder_jax.base.values import POSITIVE_INT, SECONDS, SEED, Bounds
from wayfinder_jax.cli.arg_types import http_url, seconds, seed_value
from wayfinder_jax.highlevel.http_common import check_http_url


def test_bounds_take_the_edges_they_name():
    assert SEED.check(0) == 0 and SEED.check(2 ** 32 - 1) == 2 ** 32 - 1
    assert SECONDS.check(86_400.0) == 86_400.0 and SECONDS.check(3) == 3
    assert Bounds(float, 1.0).check(1.0) == 1.0  # not strict: the low edge is in


@pytest.mark.parametrize("bounds, value, message", [
    (SEED, -1, "-1 is not >= 0"), (SEED, 2 ** 32, "4.29497e+09 is more than 4.29497e+09"),
    (SECONDS, 0.0, "0 is not > 0"), (SECONDS, 86_401.0, "86401 is more than 86400"),
    (SECONDS, float("inf"), "inf is not a finite number"), (POSITIVE_INT, 1.5,
                                                            "1.5 is not an integer"),
    (POSITIVE_INT, True, "True is not an integer"), (SECONDS, "3", "'3' is not a number")])
def test_bounds_refuse_with_the_reason(bounds, value, message):
    with pytest.raises(ValueError) as err:
        bounds.check(value)
    assert str(err.value) == message


def test_argparse_types_parse_then_apply_the_same_bounds():
    assert seed_value("7") == 7 and seconds("0.5") == 0.5
    with pytest.raises(argparse.ArgumentTypeError, match="^-1 is not >= 0$"):
        seed_value("-1")
    with pytest.raises(argparse.ArgumentTypeError, match="^'x' is not an integer$"):
        seed_value("x")
    with pytest.raises(argparse.ArgumentTypeError, match="^'nan' is not a finite number$"):
        seconds("nan")


def test_urls_are_checked_below_the_cli_with_their_secret_hidden():
    assert check_http_url("https://u:pw@host:8000/v1") == "https://u:pw@host:8000/v1"
    with pytest.raises(ValueError, match=r"^'ftp://u:\*\*\*@host' is not an http:// or "
                                         r"https:// URL with a host$"):
        check_http_url("ftp://u:pw@host")
    with pytest.raises(ValueError, match=r"^'http://host:99999' is not a URL \(Port out of "
                                         r"range 0-65535\)$"):
        check_http_url("http://host:99999")
    with pytest.raises(argparse.ArgumentTypeError, match="is not an http:// or https://"):
        http_url("localhost:8000")
