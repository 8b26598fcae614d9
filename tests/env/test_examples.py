"""examples/ run briefly on `mini`, each as its `main` (issue 43): they train, report the
success rate, and pass the env params to the jit as arguments (no closure warning even
with the warning's size bar at 0; a closed-over cache would be in the lowered program)."""

from __future__ import annotations

import importlib.util
import sys
import warnings
from pathlib import Path

import gymnax
import jax
import numpy as np
import pytest

import wayfinder_jax.envs.env as env_module

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def example(name: str):
    """The module of examples/<name>.py (in sys.modules: flax's dataclasses look it up)."""
    spec = importlib.util.spec_from_file_location(f"examples_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def closure_warnings(monkeypatch):
    """The closure warnings a block raises, with every cache counted as large."""
    monkeypatch.setattr(env_module, "LARGE_CACHE_BYTES", 0)
    monkeypatch.setattr(env_module, "_closure_warned", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield caught
    assert not [w for w in caught if "closed over WayFinder env params" in str(w.message)]


@pytest.mark.slow  # 10-25 s on 2 loaded cores, nearly all of it compiling
def test_purejaxrl_ppo_trains_with_params_as_arguments(mini_grid, closure_warnings):
    ppo = example("purejaxrl_ppo")
    out = ppo.main(["--map", "mini", "--timesteps", "512", "--envs", "4", "--steps", "32"])
    assert len(out["updates"]) == 4 and out["compile_s"] > 0
    returns, success = np.array(out["updates"]).T
    assert np.isfinite(returns).any() and (returns[np.isfinite(returns)] < 0).all()
    assert ((0 <= success) & (success <= 1)).all()
    env, params = gymnax.make("WayFinder-mini")
    config = {**ppo.CONFIG, "TOTAL_TIMESTEPS": 128, "NUM_STEPS": 32}
    lowered = jax.jit(ppo.make_train(config, env)).lower(jax.random.PRNGKey(0), params)
    assert len(lowered.as_text()) < params.depth.nbytes / 10  # the cache is no constant


@pytest.mark.slow  # 10-25 s on 2 loaded cores, nearly all of it compiling
def test_purejaxrl_dqn_learns_with_params_as_arguments(mini_grid, closure_warnings):
    dqn = example("purejaxrl_dqn")
    out = dqn.main(["--map", "mini", "--timesteps", "2000", "--learning-starts", "400"])
    metrics = out["metrics"]
    assert len(metrics["loss"]) == 200 and int(metrics["timesteps"][-1]) == 2000
    learned = metrics["timesteps"] > 400
    assert (metrics["loss"][learned] > 0).any() and (metrics["loss"][~learned] == 0).all()
    assert metrics["episodes"].sum() > 0
    assert 0 <= metrics["successes"].sum() <= metrics["episodes"].sum()


@pytest.mark.slow  # 8-17 s on 2 loaded cores: the env's and the update's compiles
def test_cleanrl_dqn_learns_and_reads_the_success_rate(mini_grid, closure_warnings):
    cleanrl = example("cleanrl_dqn")
    out = cleanrl.main(["--map", "mini", "--total-timesteps", "120", "--learning-starts",
                        "40", "--num-envs", "4", "--train-frequency", "5"])
    episodes = out["episodes"]
    assert len(episodes) > 5
    for ret, length, success in episodes:
        assert ret < 0 and 1 <= length <= 64 and isinstance(success, bool)
    assert int(out["q_state"].step) > 0  # updates ran


def test_sb3_dqn_logs_a_success_rate(mini_grid):
    pytest.importorskip("stable_baselines3", reason="SB3 is the [sb3] extra (with a torch)")
    model = example("sb3_dqn").main(["--map", "mini", "--timesteps", "200", "--envs", "2",
                                     "--buffer-size", "1000", "--learning-starts", "50"])
    assert len(model.ep_success_buffer) > 0  # SB3's rollout/success_rate
    assert set(model.ep_success_buffer) <= {0.0, 1.0}
