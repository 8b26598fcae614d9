"""The closed loop's settings are stated once: flags, options and the device loop agree."""

from __future__ import annotations

import argparse

import pytest

from wayfinder_jax.cli.eval import register
from wayfinder_jax.closedloop.rollout import LoopStatics
from wayfinder_jax.closedloop.settings import DEFAULTS, WayFinderConfig
from wayfinder_jax.experiments.eval_options import EvalOptions


def parse(*argv):
    sub = argparse.ArgumentParser().add_subparsers()
    register(sub)
    return EvalOptions.from_args(sub.choices["eval"].parse_args(
        ["--map", "mini", "--high-level", "planner", *argv]))


def test_flag_defaults_are_the_config_defaults():
    assert parse().wayfinder == DEFAULTS == WayFinderConfig()
    assert EvalOptions(maps=("mini",)).wayfinder == DEFAULTS


def test_each_flag_lands_in_its_config_field():
    got = parse("--window", "5", "--epsilon", "2.5", "--max-queries", "3", "--retry", "reask",
                "--allow-unknown", "--no-reject-repeats", "--slots", "7", "--query-batch",
                "2", "--max-in-flight", "9", "--observed", "full", "--ablation", "vi").wayfinder
    assert got == WayFinderConfig(window=5, epsilon_m=2.5, max_queries=3, retry="reask",
                                  allow_unknown=True, reject_repeats=False, slots=7,
                                  query_batch=2, max_in_flight=9, observed="full",
                                  ablation="VI")
    changed = {name for name in WayFinderConfig.field_names()
               if getattr(got, name) != getattr(DEFAULTS, name)}
    assert changed == set(WayFinderConfig.field_names()) - {"multiplier", "image_size"}


def test_loop_statics_come_from_the_config(mini_grid):
    config = WayFinderConfig(window=5, epsilon_m=2.5, max_queries=3, query_batch=2)
    statics = LoopStatics.of(config, mini_grid)
    assert (statics.window, statics.epsilon_m) == (5, 2.5)
    assert (statics.max_queries, statics.query_batch) == (3, 2)
    assert statics.map_origin == (-20, -20) and statics.map_shape == (41, 41)
    assert LoopStatics.of(WayFinderConfig(ablation="VIII"), mini_grid).map_shape is None
    assert LoopStatics.of(WayFinderConfig(observed="full"), mini_grid).map_shape is None


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="--ablation IX: choose one of I, II"):
        parse("--ablation", "IX")
    with pytest.raises(ValueError, match="retry must be one of"):
        WayFinderConfig(retry="never")
    with pytest.raises(ValueError, match="window, slots and query_batch must be >= 1"):
        WayFinderConfig(window=0)
