import json
from pathlib import Path

import jax
import numpy as np
import pytest

from wayfinder_jax.agent.policy import load_policy
from wayfinder_jax.agent.train_config import TrainConfig
from wayfinder_jax.closedloop.evaluate import fly_episodes
from wayfinder_jax.experiments.runner import TrainingRun


def leaves_equal(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(a),
                                                    jax.tree_util.tree_leaves(b), strict=True))


@pytest.fixture(scope="module")
def full_run(small_run, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run-full")
    return small_run([0], run_dirs=[run_dir], show_progress=False)[0], run_dir


@pytest.fixture(scope="module")
def seed_one(small_run):
    return small_run([1], show_progress=False)[0]


def test_same_seed_identical_different_seed_differs(small_run, full_run, seed_one):
    first, _ = full_run
    again = small_run([0], show_progress=False)[0]
    assert int(first.state.learner.step) > 0
    assert leaves_equal(first.state.learner.params, again.state.learner.params)
    assert leaves_equal(first.state.buffer, again.state.buffer)
    assert not leaves_equal(first.state.learner.params, seed_one.state.learner.params)


@pytest.mark.slow
def test_two_seeds_in_one_call_equal_two_separate_calls(small_run, full_run, seed_one,
                                                        tmp_path):
    """`wayfinder train --seeds 0 1` gives each seed exactly what it gets alone: the whole
    state (parameters, target, Adam moments, buffer, envs, key), the best parameters and
    every metrics line (wall time aside)."""
    both = small_run([0, 1], run_dirs=[tmp_path / "s0", tmp_path / "s1"],
                     show_progress=False)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
    for got, alone in zip(both, [full_run[0], seed_one], strict=True):
        assert got.seed == alone.seed
        assert leaves_equal(got.state, alone.state)
        assert leaves_equal(got.best_params, alone.best_params)
        assert strip(got.metrics) == strip(alone.metrics) and got.metrics
        assert got.stopped == alone.stopped == "total_timesteps"
    assert not leaves_equal(both[0].state.learner.params, both[1].state.learner.params)
    rows = (tmp_path / "s1" / "metrics.jsonl").read_text().splitlines()
    assert strip([json.loads(r) for r in rows]) == strip(json.loads(json.dumps(
        seed_one.metrics)))
    with pytest.raises(ValueError, match="distinct"):
        small_run([3, 3], show_progress=False)


@pytest.mark.slow
def test_a_seed_stopped_by_its_patience_is_kept_as_it_was(small_config, mini_grid):
    """With patience 1 a seed stops at its second evaluation unless it improved; in a
    several-seed call it keeps the state, metrics and stop reason it has alone."""
    run = TrainingRun(TrainConfig(**{**small_config.to_json(), "region": None,
                                     "hidden": tuple(small_config.hidden), "patience": 1}),
                      grid=mini_grid)
    together = run([0, 1, 2], show_progress=False)
    for got in together:
        alone = run([got.seed], show_progress=False)[0]
        assert got.stopped == alone.stopped
        assert leaves_equal(got.state, alone.state)
        assert len(got.metrics) == len(alone.metrics)
    assert {r.stopped for r in together} == {"patience"}
    assert sorted(len(r.metrics) for r in together) == [2, 2, 3]  # two wait for one


def test_a_torn_metrics_line_still_draws_the_curve(full_run, tmp_path):
    from wayfinder_jax.agent.learning_curve import plot_curve

    _, run_dir = full_run
    torn = tmp_path / "metrics.jsonl"
    torn.write_bytes((run_dir / "metrics.jsonl").read_bytes() + b'{"chunk": 4, "env_st')
    with pytest.warns(UserWarning, match="skipping line 4"):
        plot_curve(torn, tmp_path / "curve.png")  # once: no curve at all, silently
    assert (tmp_path / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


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
    assert leaves_equal(policy.params, result.best_params)


def test_resume_continues_the_same_curve(small_run, full_run, tmp_path, monkeypatch):
    """... and its progress bar starts at the chunk resumed (128 of 384 env steps), which
    its rate and ETA do not count as done in this process."""
    from wayfinder_jax.experiments import runner

    bars = []

    class Recorded(runner.Progress):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            bars.append(self)

    full, full_dir = full_run
    small_run([0], run_dirs=[tmp_path], max_chunks=1, show_progress=False)
    monkeypatch.setattr(runner, "Progress", Recorded)
    resumed = small_run.resume([tmp_path], show_progress=False)[0]
    assert [(bar.initial, bar.done, bar.total) for bar in bars] == [(128, 384, 384)]
    assert leaves_equal(full.state, resumed.state)
    assert leaves_equal(full.best_params, resumed.best_params)
    a = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    b = [json.loads(x) for x in (full_dir / "metrics.jsonl").read_text().splitlines()]
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
    assert strip(a) == strip(b)


def metric_rows(run_dir):
    return [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]


def strip_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_a_new_run_refuses_a_directory_holding_one(small_run, full_run, tmp_path):
    _, run_dir = full_run
    before = (run_dir / "metrics.jsonl").read_bytes()
    with pytest.raises(ValueError, match=r"holds a training run \(3 chunks.*--resume.*"
                                         r"--overwrite"):
        small_run([0], run_dirs=[run_dir], show_progress=False)
    assert (run_dir / "metrics.jsonl").read_bytes() == before  # nothing truncated
    small_run([0], run_dirs=[tmp_path], max_chunks=1, show_progress=False)
    assert len(metric_rows(tmp_path)) == 1
    again = small_run([0], run_dirs=[tmp_path], overwrite=True, show_progress=False)[0]
    assert strip_wall(metric_rows(tmp_path)) == strip_wall(metric_rows(run_dir))
    assert again.stopped == "total_timesteps"


def test_a_resume_after_a_kill_writes_no_chunk_twice(small_run, full_run, tmp_path):
    """A run killed after its last checkpoint left metrics lines past it (and a torn one):
    the resume drops them before training those chunks again."""
    full, full_dir = full_run
    small_run([0], run_dirs=[tmp_path], max_chunks=1, show_progress=False)  # checkpoint: 1
    rows = metric_rows(full_dir)
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write(json.dumps(rows[1]) + "\n" + json.dumps(rows[2])[:40])  # as a kill leaves
    with pytest.warns(UserWarning, match="skipping line 3, not a whole metrics row"):
        resumed = small_run.resume([tmp_path], show_progress=False)[0]
    assert [r["chunk"] for r in metric_rows(tmp_path)] == [1, 2, 3]
    assert strip_wall(metric_rows(tmp_path)) == strip_wall(rows)
    assert leaves_equal(full.state, resumed.state)


def test_ctrl_c_checkpoints_and_the_resume_is_bit_identical(small_run, full_run, tmp_path,
                                                            monkeypatch, sigint_raises):
    import signal

    full, full_dir = full_run
    after_chunk = TrainingRun._after_chunk

    def interrupt_at_chunk_one(self, seed, *args):
        after_chunk(self, seed, *args)
        if seed.progress.chunks == 1:
            signal.raise_signal(signal.SIGINT)  # as a Ctrl-C during chunk 2's round

    monkeypatch.setattr(TrainingRun, "_after_chunk", interrupt_at_chunk_one)
    got = small_run([0], run_dirs=[tmp_path], show_progress=False)[0]
    monkeypatch.undo()
    assert got.stopped == "interrupted"
    assert [r["chunk"] for r in metric_rows(tmp_path)] == [1]
    assert json.loads((tmp_path / "progress.json").read_text())["chunks"] == 1
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
    resumed = small_run.resume([tmp_path], show_progress=False)[0]
    assert leaves_equal(full.state, resumed.state)
    assert strip_wall(metric_rows(tmp_path)) == strip_wall(metric_rows(full_dir))


def test_a_run_directory_has_one_writer(small_run, tmp_path):
    import subprocess
    import sys

    holder = subprocess.Popen(
        [sys.executable, "-c", "import time; from pathlib import Path; "
         "from wayfinder_jax.base.rundir import lock_run_dir; "
         f"lock_run_dir(Path({str(tmp_path)!r})); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ValueError, match=f"is being written by pid {holder.pid}"):
            small_run([0], run_dirs=[tmp_path], show_progress=False)
    finally:
        holder.kill()
        holder.wait()


@pytest.mark.parametrize("field", ["eval_interval_episodes", "chunk_iterations",
                                   "total_timesteps", "target_update_interval"])
def test_zero_intervals_and_sizes_are_refused(small_config, field):
    with pytest.raises(ValueError, match=f"{field} must be >= 1"):
        TrainConfig(**{**small_config.to_json(), "hidden": tuple(small_config.hidden),
                       "region": None, field: 0})


@pytest.mark.parametrize("change, match", [({"hidden": (10 ** 8,)}, "hidden widths must be"),
                                           ({"feature_dim": 10 ** 6}, "feature_dim"),
                                           ({"paths_seed": 2 ** 64}, "paths_seed")])
def test_absurd_sizes_and_seeds_are_refused(small_config, change, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig(**{**small_config.to_json(), "hidden": tuple(small_config.hidden),
                       "region": None, **change})


def test_a_seed_past_2_to_the_32_is_refused_by_the_cli(capsys):
    from wayfinder_jax.cli import main

    with pytest.raises(SystemExit):
        main(["train", "--map", "mini", "--seeds", str(2 ** 64)])
    assert "more than 4.29497e+09" in capsys.readouterr().err


def test_a_train_override_of_the_wrong_type_is_one_line(capsys):
    from wayfinder_jax.cli import main

    assert main(["train", "--map", "mini", "--set", 'num_envs="x"']) == 2
    assert "field 'num_envs' must be an integer, got 'x'" in capsys.readouterr().err


def _fake_run_dir(path, config: dict):
    from flax import serialization

    from wayfinder_jax.experiments.runner import CHECKPOINT_FORMAT

    path.mkdir()
    (path / "config.json").write_text(json.dumps(config))
    (path / "state.msgpack").write_bytes(serialization.msgpack_serialize(
        {"format": CHECKPOINT_FORMAT, "config": json.dumps(config), "state": {}}))
    return path


def test_resume_refuses_an_edited_config_before_any_work(tmp_path, capsys):
    from wayfinder_jax.cli import main

    trained = TrainConfig(map="mini").to_json()
    run = _fake_run_dir(tmp_path / "run", trained)
    (run / "config.json").write_text(json.dumps({**trained, "learning_rate": 0.1}))
    assert main(["train", "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert "differs from the one its checkpoint was trained with" in err
    assert "'learning_rate': (0.0001, 0.1)" in err
    (run / "config.json").write_text("[]")
    assert main(["train", "--resume", str(run)]) == 2
    assert "config.json holds a list, not a TrainConfig" in capsys.readouterr().err
    (run / "config.json").write_text(json.dumps(trained))
    (run / "state.msgpack").write_bytes(b"\x85truncated")
    assert main(["train", "--resume", str(run)]) == 2
    assert "is not a readable checkpoint" in capsys.readouterr().err


def test_a_kill_before_the_config_file_leaves_a_resumable_run(tmp_path):
    """A kill between a first checkpoint's `state.msgpack` and its `config.json` (issue 39's
    two-process kill test met it): `--resume` takes the checkpoint's own config."""
    from wayfinder_jax.experiments.training import TrainOptions, resume_plan

    trained = TrainConfig(map="mini", num_envs=4).to_json()
    run = _fake_run_dir(tmp_path / "run", trained)
    (run / "config.json").unlink()
    longer = {"total_timesteps": 2 * trained["total_timesteps"]}  # the one field that may grow
    config, dirs = resume_plan(TrainOptions(resume=(str(run),), overrides=longer))
    assert config == TrainConfig.from_json({**trained, **longer}) and dirs == [run]


def test_resume_rejects_another_config(small_config, mini_grid, full_run):
    _, run_dir = full_run
    other = TrainingRun(TrainConfig(**{**small_config.to_json(), "hidden": (64, 64, 64),
                                       "region": None}), grid=mini_grid)
    with pytest.raises(ValueError, match="hidden"):
        other.resume([run_dir], show_progress=False)


@pytest.mark.slow
def test_train_cli_runs_several_seeds_and_resumes(small_config, tmp_path, capsys):
    import argparse

    from wayfinder_jax.cli import train as cli_agent

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command", required=True)
    cli_agent.register(sub)
    sets = [f"--set={k}={json.dumps(v)}" for k, v in small_config.to_json().items()
            if k not in ("map", "preset", "region")]
    args = parser.parse_args(["train", "--map", "mini", "--preset", "cpu", "--quiet",
                              "--seeds", "0", "1", "--out", str(tmp_path), *sets])
    assert args.run(args) == 0
    out = capsys.readouterr().out
    assert "seed 0: stopped (total_timesteps)" in out and "seed 1: stopped" in out
    for seed in (0, 1):
        assert load_policy(tmp_path / f"seed{seed}" / "policy.msgpack").config == (
            small_config.to_json() | {"hidden": list(small_config.hidden), "layouts": [],
                                      "val_layouts": []})
    assert not (tmp_path / "seed0" / ".state.msgpack.tmp").exists()
    args = parser.parse_args(["train", "--resume", str(tmp_path), "--quiet"])
    assert args.run(args) == 0  # the parent directory resumes both seeds
    out = capsys.readouterr().out
    assert out.count("stopped (total_timesteps)") == 2  # a finished run stays finished
    assert f"at {small_config.total_timesteps:,} env steps" in out  # not "0 env steps"
    args = parser.parse_args(["train", "--map", "mini", "--preset", "cpu", "--quiet",
                              "--seeds", "0", "1", "--out", str(tmp_path), *sets])
    with pytest.raises(ValueError, match="--resume .*seed0.*--overwrite"):
        args.run(args)  # the same command again does not replace the runs


def test_train_help_lists_every_field_with_its_default(capsys):
    from wayfinder_jax.agent.train_config import field_docs
    from wayfinder_jax.cli import main

    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = capsys.readouterr().out
    for name, default, _ in field_docs():
        assert f"  {name} = {json.dumps(default)}\n" in text
    assert "  learning_rate = 0.0001\n      Adam step size." in text
    assert len(field_docs()) == 44


OPTIONS = {"n_step": 3, "final_learning_rate": 1e-5, "goal_frame": "body", "mirror_prob": 0.5,
           "average_decay": 0.75, "chunk_iterations": 1, "learning_starts": 0}
"""The shipped profile's options (n-step returns, a decaying step size, body-frame vector
features, mirrored transitions) and a Polyak average, one iteration a chunk: the options
test, the average's test and the validation test share its compiled chunk."""


def options_config(small_config) -> TrainConfig:
    return TrainConfig(**{**small_config.to_json(), "region": None,
                          "hidden": tuple(small_config.hidden), **OPTIONS})


@pytest.mark.slow
def test_training_options_run_deterministically(small_config, small_run, mini_grid):
    """The options of `OPTIONS` together: the same seed trains to the same state, and
    another state than the plain config's."""
    config = options_config(small_config)
    run = TrainingRun(config, grid=mini_grid)
    first = run([0], max_chunks=2, show_progress=False)[0].state
    again = run([0], max_chunks=2, show_progress=False)[0].state
    assert int(first.learner.step) > 0 and leaves_equal(first, again)
    plain = small_run([0], max_chunks=2, show_progress=False)[0].state
    assert not leaves_equal(first.learner.params, plain.learner.params)
    with pytest.raises(ValueError, match="n_step"):
        TrainConfig(map="mini", n_step=0)
    with pytest.raises(ValueError, match="mirror_prob"):
        TrainConfig(map="mini", mirror_prob=1.5)
    with pytest.raises(ValueError, match="goal_frame"):
        TrainConfig(map="mini", goal_frame="egocentric")


@pytest.mark.slow
def test_validation_flies_the_policy_its_file_holds(small_config, mini_grid, tmp_path):
    """Validation (the kept checkpoint, the curriculum) scores the network in the goal frame
    it is trained on, as `wayfinder eval` flies the saved file (issue 24: it once scored a
    body-frame network on world-frame features). With the other options of `OPTIONS` too
    (the average is what validation scores and the file keeps), whose compiled chunk this
    reuses; 12 one-iteration chunks end the episodes of a first validation."""
    run = TrainingRun(options_config(small_config), grid=mini_grid)
    best = run([0], run_dirs=[tmp_path], max_chunks=12, show_progress=False)[0].best_params
    saved = load_policy(tmp_path / "policy.msgpack")
    assert run.policy(best).goal_frame == "body" == saved.goal_frame
    assert run.policy(best).config == saved.config
    [(_, env_params, start, goal, limit, _)] = run._val
    flown = fly_episodes(saved, env_params, start, goal, limit)
    assert run.validate(best)["accuracy"] == float(np.mean(np.asarray(flown.success)))


def test_removed_options_load_only_at_their_old_defaults():
    """Configs of older runs and policies still load when they hold a removed field at its
    old default; any other value is refused, naming the field."""
    from wayfinder_jax.agent.train_config import REMOVED_FIELDS

    old = {**TrainConfig(map="mini").to_json(), **REMOVED_FIELDS}
    assert TrainConfig.from_json(old) == TrainConfig(map="mini")
    with pytest.raises(ValueError, match="field 'distance_weight' = 2.0 was removed"):
        TrainConfig.from_json({**old, "distance_weight": 2.0})
    with pytest.raises(ValueError, match="field 'target_actions' = 4 was removed"):
        TrainConfig.from_json({**old, "target_actions": 4})



def test_a_reporting_layout_is_never_trained_on(small_config):
    """neighborhood-s24 is only flown to report (docs/protocol.md): the trainer refuses it
    before building anything."""
    config = TrainConfig(**{**small_config.to_json(), "map": "neighborhood-s24",
                            "region": None, "hidden": tuple(small_config.hidden)})
    with pytest.raises(ValueError, match="neighborhood-s24 is a reporting layout"):
        TrainingRun(config)


@pytest.mark.parametrize("files, overwrite", [
    ({"config.json": '{"split": "test"}', "episodes.jsonl": "", "summary.json": "{}"}, False),
    ({"config.json": '{"split": "test"}', "low_level.json": "{}"}, True),  # an older eval
    ({"config.json": '{"split": "test"}', "low_level_episodes.jsonl": ""}, True),
    ({"config.json": '{"split": "test"}'}, False),  # an eval stopped before its low level
])
def test_train_refuses_an_eval_run_directory(tmp_path, capsys, files, overwrite):
    """`train --out` an eval run directory (`--overwrite` or not) is one line before any
    work, and the eval run keeps every file: it can still resume."""
    from wayfinder_jax.cli import main

    for name, text in files.items():
        (tmp_path / name).write_text(text)
    argv = ["train", "--map", "mini", "--out", str(tmp_path), "--minutes", "0.001", "--quiet",
            "--set", "num_envs=4", "--set", "chunk_iterations=8", "--set", "buffer_size=256"]
    assert main(argv + ["--overwrite"] * overwrite) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{tmp_path} holds " in err[0] and "pass another --out" in err[0]
    assert {p.name: p.read_text() for p in tmp_path.iterdir() if p.name in files} == files
    assert not (tmp_path / "metrics.jsonl").exists()


def test_resume_paths_are_canonical_and_counted_once(tmp_path, monkeypatch):
    """`--resume D D`, `D ./D/ /abs/D`, or a several-seed directory beside one of its seeds:
    each run directory once (else every chunk trained and logged twice)."""
    from wayfinder_jax.experiments.training import resume_dirs

    monkeypatch.chdir(tmp_path)
    for d in ("D", "M/seed0", "M/seed1"):
        (tmp_path / d).mkdir(parents=True)
        (tmp_path / d / "state.msgpack").write_bytes(b"")
    assert resume_dirs(["D", "D", "./D/", str(tmp_path / "D")]) == [tmp_path / "D"]
    assert resume_dirs(["M", "M/seed1", "D"]) == [tmp_path / "M" / "seed0",
                                                   tmp_path / "M" / "seed1", tmp_path / "D"]


def test_the_runner_refuses_one_directory_twice(small_run, tmp_path):
    with pytest.raises(ValueError, match="run directory .* is named twice"):
        small_run.resume([tmp_path, tmp_path / "." / ".." / tmp_path.name], show_progress=False)
    with pytest.raises(ValueError, match="run directory .* is named twice"):
        small_run([0, 1], run_dirs=[tmp_path, tmp_path], show_progress=False)
    assert not list(tmp_path.iterdir())  # refused before anything was written


@pytest.mark.parametrize("extra", [["--out", "elsewhere"], ["--map", "neighborhood"],
                                   ["--seeds", "0", "1"], ["--preset", "cpu"],
                                   ["--overwrite"], ["--profile", "released"],
                                   ["--layouts", "1"], ["--region", "0", "0", "9", "9"]])
def test_resume_refuses_the_options_it_would_ignore(tmp_path, capsys, extra):
    """A resume continues the run as its checkpoint holds it: an option it would ignore,
    even at its default value, is one line, before any work."""
    from wayfinder_jax.cli import main

    assert main(["train", "--resume", str(tmp_path), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--resume ignores {extra[0]}" in err[0], err


class Killed(BaseException):
    """A kill -9 at one write: nothing after it runs (no handler catches it)."""


def test_a_kill_at_any_write_drops_or_repeats_no_chunk(small_run, full_run, tmp_path,
                                                        monkeypatch):
    """Killed at each write of chunk 1's `_after_chunk` in turn (its metrics line, then the
    checkpoint's four files: it validates), or just after it, then resumed (or restarted,
    when killed before its first checkpoint) to chunk 2: the metrics lines are the
    uninterrupted run's, each chunk once."""
    from wayfinder_jax.experiments import runner

    expected = strip_wall(metric_rows(full_run[1]))
    writes = {"done": [], "kill_at": 0}

    def killing(write):
        def wrapped(path, *args):
            if len(writes["done"]) == writes["kill_at"]:
                raise Killed
            writes["done"].append(Path(path).name)
            return write(path, *args)
        return wrapped

    monkeypatch.setattr(runner, "write_atomic", killing(runner.write_atomic))
    monkeypatch.setattr(runner, "_append_metrics", killing(runner._append_metrics))
    for kill_at in range(6):
        run_dir = tmp_path / f"killed-at-write-{kill_at}"
        writes.update(done=[], kill_at=kill_at)
        with pytest.raises(Killed):
            small_run([0], run_dirs=[run_dir], show_progress=False)
        before_kill, writes["kill_at"] = list(writes["done"]), -1
        if (run_dir / "state.msgpack").exists():  # to chunk 2, the uninterrupted run's
            small_run.resume([run_dir], max_chunks=1, show_progress=False)
        else:
            small_run([0], run_dirs=[run_dir], overwrite=True, max_chunks=2,
                      show_progress=False)
        assert strip_wall(metric_rows(run_dir)) == expected[:2], kill_at
    assert before_kill == [run_dir.name, "state.msgpack", "config.json", "progress.json",
                           "policy.msgpack"]  # the last kill came after chunk 1's writes


@pytest.mark.parametrize("files", [{"policy.msgpack": "a policy of mine"},
                                   {"state.msgpack": "not a checkpoint", "notes": "mine"}])
def test_overwrite_replaces_only_a_training_run(tmp_path, capsys, files):
    """`--overwrite` removes a run's files only when the directory provably holds a training
    run (a checkpoint, or before the first one only metrics.jsonl): a policy file or a
    state.msgpack that is no checkpoint is kept."""
    from wayfinder_jax.cli import main

    for name, text in files.items():
        (tmp_path / name).write_text(text)
    assert main(["train", "--map", "mini", "--out", str(tmp_path), "--overwrite", "--quiet",
                 "--minutes", "0.001", "--set", "num_envs=4", "--set", "chunk_iterations=8",
                 "--set", "buffer_size=256"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--overwrite replaces only a training run" in err[0], err
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == files


@pytest.mark.slow  # trains on the whole map: a training chunk of its own
def test_the_kept_checkpoint_is_chosen_on_the_selection_set(small_config, mini_grid, tmp_path,
                                                             monkeypatch):
    """issue 38: with `selection_split` the kept parameters are those of the best accuracy on
    that committed set, flown whole, while the curriculum still reads `val`."""
    import wayfinder_jax.paths.committed as committed
    from wayfinder_jax.paths.generate import make_paths

    far = make_paths("mini", "val_cross", 2, levels=range(2, 7), seed=1, per_goal_level=1,
                     max_per_goal=1, show_progress=False)
    monkeypatch.setattr(committed, "PATHS_DIR", tmp_path)
    far.save(tmp_path / "mini-val-far.npz")
    config = TrainConfig(**{**small_config.to_json(), "region": None,
                            "hidden": tuple(small_config.hidden), "selection_split": "val-far"})
    run = TrainingRun(config, grid=mini_grid)
    out = tmp_path / "run"
    best = run([0], run_dirs=[out], max_chunks=3, show_progress=False)[0].best_params
    lines = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    validated = [r for r in lines if "val_accuracy" in r]
    assert validated and all("selection_accuracy" in r for r in validated)
    top = max(r["selection_accuracy"] for r in validated)
    assert json.loads((out / "progress.json").read_text())["best_accuracy"] == top
    [chosen] = run._selection
    assert len(chosen.optimal) == len(far) == 10  # flown whole, not cut to val_paths_per_level
    flown = fly_episodes(load_policy(out / "policy.msgpack"), *chosen[1:5])
    assert float(np.mean(np.asarray(flown.success))) == top
    assert run.validate(best, run._selection)["accuracy"] == top
    with pytest.raises(ValueError, match="committed set of the whole map"):
        TrainingRun(TrainConfig(**{**config.to_json(), "hidden": tuple(config.hidden),
                                   "region": (-10, -10, 10, 10)}))


@pytest.mark.slow  # the chunk of the options test's config
def test_the_polyak_average_takes_one_decay_step_per_update(small_config, small_run,
                                                            mini_grid):
    """`average_decay` (issue 38's C4): one chunk of one iteration makes one update, after
    which the average is `d * p0 + (1 - d) * p1` (p0 the initial, p1 the updated online
    parameters); validation and the policy keep the average, and without a decay the state
    holds none and keeps the online parameters."""
    run = TrainingRun(options_config(small_config), grid=mini_grid)
    first = run.init(3)
    p0 = jax.device_get(first.learner.params)  # (the chunk donates `first`)
    state, metrics = run.chunk(first)
    assert int(metrics["n_updates"]) == 1 == int(state.learner.step)
    p1 = state.learner.params
    assert not leaves_equal(p0, p1)
    expected = jax.tree.map(lambda a, b: 0.75 * np.asarray(a) + 0.25 * np.asarray(b), p0, p1)
    for got, want in zip(jax.tree_util.tree_leaves(state.average),
                         jax.tree_util.tree_leaves(expected), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    assert state.kept_params() is state.average
    plain = small_run.init(3)
    assert plain.average is None and plain.kept_params() is plain.learner.params


def test_a_checkpoint_from_before_the_average_resumes(small_run, full_run, tmp_path):
    """A checkpoint written before `RunnerState.average` existed (no such key) loads as a
    run without an average, equal to the one saved."""
    import shutil

    from flax import serialization

    run_dir = tmp_path / "old"
    shutil.copytree(full_run[1], run_dir)
    raw = serialization.msgpack_restore((run_dir / "state.msgpack").read_bytes())
    assert raw["state"].pop("average") is None
    (run_dir / "state.msgpack").write_bytes(serialization.msgpack_serialize(raw))
    seed = small_run.load(run_dir)
    assert seed.state.average is None
    assert leaves_equal(seed.state, full_run[0].state)
