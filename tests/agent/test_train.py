import json

import jax
import numpy as np
import pytest

from wayfinder_jax.agent.policy import load_policy
from wayfinder_jax.agent.train import TrainConfig, make_train


def leaves_equal(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(a),
                                                    jax.tree_util.tree_leaves(b), strict=True))


@pytest.fixture(scope="module")
def full_run(small_trainer, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run-full")
    return small_trainer(jax.random.key(0), run_dir=run_dir, show_progress=False), run_dir


def test_same_seed_identical_different_seed_differs(small_trainer, full_run):
    first, _ = full_run
    again = small_trainer(jax.random.key(0), show_progress=False)
    other = small_trainer(jax.random.key(1), show_progress=False)
    assert int(first["state"].updates) > 0
    assert leaves_equal(first["state"].params, again["state"].params)
    assert leaves_equal(first["state"].buffer, again["state"].buffer)
    assert not leaves_equal(first["state"].params, other["state"].params)


def test_run_dir_artifacts_and_curve(full_run, small_config):
    result, run_dir = full_run
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 3 and rows[-1]["env_steps"] == small_config.total_timesteps
    assert any("val_accuracy" in r for r in rows)
    assert {"loss", "epsilon", "success_per_level", "level"} <= set(rows[-1])
    assert (run_dir / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = TrainConfig.from_json(json.loads((run_dir / "config.json").read_text()))
    assert saved == small_config
    policy = load_policy(run_dir / "policy.msgpack")
    assert policy.config["map"] == "mini"
    assert leaves_equal(policy.params, result["best_params"])


def test_resume_continues_the_same_curve(small_trainer, full_run, tmp_path):
    full, full_dir = full_run
    small_trainer(jax.random.key(0), run_dir=tmp_path, max_chunks=1, show_progress=False)
    resumed = small_trainer(jax.random.key(0), resume=tmp_path, show_progress=False)
    assert leaves_equal(full["state"], resumed["state"])
    a = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    b = [json.loads(x) for x in (full_dir / "metrics.jsonl").read_text().splitlines()]
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
    assert strip(a) == strip(b)


def test_resume_rejects_another_config(small_config, mini_grid, full_run):
    _, run_dir = full_run
    other = make_train(TrainConfig(**{**small_config.to_json(), "hidden": (64, 64, 64),
                                      "region": None}), grid=mini_grid)
    with pytest.raises(ValueError, match="hidden"):
        other(jax.random.key(0), resume=run_dir, show_progress=False)


def test_train_cli_runs_and_resumes(small_config, tmp_path, capsys):
    import argparse

    from wayfinder_jax.agent import cli_agent

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command", required=True)
    cli_agent.register(sub)
    sets = [f"--set={k}={json.dumps(v)}" for k, v in small_config.to_json().items()
            if k not in ("map", "preset", "region")]
    args = parser.parse_args(["train", "--map", "mini", "--preset", "cpu", "--quiet",
                              "--out", str(tmp_path), *sets])
    assert args.run(args) == 0
    assert "stopped (total_timesteps)" in capsys.readouterr().out
    assert load_policy(tmp_path / "policy.msgpack").config == small_config.to_json() | {
        "hidden": list(small_config.hidden)}
    args = parser.parse_args(["train", "--resume", str(tmp_path), "--quiet"])
    assert args.run(args) == 0


@pytest.mark.parametrize("options", [
    {"n_step": 3, "final_learning_rate": 1e-5},
    {"goal_frame": "body", "mirror_prob": 0.5}])
def test_training_options_run_deterministically(small_config, mini_grid, options):
    """n-step returns with a decaying step size; body-frame vector features with mirrored
    transitions (the shipped profile's options)."""
    config = TrainConfig(**{**small_config.to_json(), "region": None,
                            "hidden": tuple(small_config.hidden), **options})
    trainer = make_train(config, grid=mini_grid)
    first = trainer(jax.random.key(0), max_chunks=2, show_progress=False)["state"]
    again = trainer(jax.random.key(0), max_chunks=2, show_progress=False)["state"]
    assert int(first.updates) > 0 and leaves_equal(first, again)
    plain = make_train(small_config, grid=mini_grid)(jax.random.key(0), max_chunks=2,
                                                     show_progress=False)["state"]
    assert not leaves_equal(first.params, plain.params)
    with pytest.raises(ValueError, match="n_step"):
        TrainConfig(map="mini", n_step=0)
    with pytest.raises(ValueError, match="mirror_prob"):
        TrainConfig(map="mini", mirror_prob=1.5)
    with pytest.raises(ValueError, match="goal_frame"):
        TrainConfig(map="mini", goal_frame="egocentric")


def test_removed_options_load_only_at_their_old_defaults():
    """Configs of older runs and policies still load when they hold a removed field at its
    old default; any other value is refused, naming the field."""
    from wayfinder_jax.agent.train import REMOVED_FIELDS

    old = {**TrainConfig(map="mini").to_json(), **REMOVED_FIELDS}
    assert TrainConfig.from_json(old) == TrainConfig(map="mini")
    with pytest.raises(ValueError, match="field 'average_decay' = 0.9998 was removed"):
        TrainConfig.from_json({**old, "average_decay": 0.9998})
    with pytest.raises(ValueError, match="field 'target_actions' = 4 was removed"):
        TrainConfig.from_json({**old, "target_actions": 4})

