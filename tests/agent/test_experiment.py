"""`experiments.training`: the training command as options, run start to end."""

import json
import re
import textwrap
from pathlib import Path

import pytest

from wayfinder_jax.experiments import training
from wayfinder_jax.experiments.training import TrainOptions, TrainReporter, default_run_dirs


def docstring_example() -> str:
    """The indented example at the head of `experiments.training`'s docstring, as code."""
    block = re.search(r"\n\n((?:    .*\n)+)\n", training.__doc__)[1]
    return textwrap.dedent(block)


class Heard(TrainReporter):
    def __init__(self):
        self.events = []

    def run_started(self, config, run_dirs, resumed):
        self.events.append(("started", [d.name for d in run_dirs], resumed))

    def seed_done(self, result):
        self.events.append(("done", result.seed, result.stopped))


def test_the_documented_example_runs(small_run, tmp_path, monkeypatch):
    """The module docstring's calls as written: two seeds of three chunks (128 env steps
    each, each validated), then the resume of the finished runs trains nothing.
    Its config is `small_run`'s, so the session's compiled chunk serves it."""
    monkeypatch.chdir(tmp_path)
    heard = Heard()
    monkeypatch.setattr(training, "TrainReporter", lambda: heard)
    namespace = {"TrainOptions": TrainOptions, "run_training": training.run_training}
    exec(docstring_example(), namespace)
    result, again = namespace["result"], namespace["again"]
    assert result.config == small_run.config
    assert [r.seed for r in result.seeds] == [0, 1]
    assert [int(r.state.env_steps) for r in again.seeds] == [384, 384]
    assert [r.run_dir for r in again.seeds] == [tmp_path / "runs/mini/seed0",
                                               tmp_path / "runs/mini/seed1"]
    assert not again.interrupted and again.resume_command == (
        f"wayfinder train --resume {tmp_path}/runs/mini/seed0 {tmp_path}/runs/mini/seed1")
    for seed in (0, 1):
        rows = [json.loads(line) for line in
                (tmp_path / f"runs/mini/seed{seed}/metrics.jsonl").read_text().splitlines()]
        assert [r["chunk"] for r in rows] == [1, 2, 3]
        assert all("val_accuracy" in r for r in rows)  # 6 episodes end within each chunk
    assert heard.events == [("started", ["seed0", "seed1"], False),
                            ("done", 0, "total_timesteps"), ("done", 1, "total_timesteps"),
                            ("started", ["seed0", "seed1"], True),
                            ("done", 0, "total_timesteps"), ("done", 1, "total_timesteps")]


def test_a_new_run_is_refused_before_any_work(tmp_path):
    """A directory holding a run, without --overwrite: refused before the grid is loaded
    (no cache for this map exists to load)."""
    (tmp_path / "metrics.jsonl").write_text('{"chunk": 1, "env_steps": 128}\n')
    with pytest.raises(ValueError, match=r"holds a training run \(1 chunks, 128 env steps\)"):
        training.run_training(TrainOptions(map="mini", out=str(tmp_path), quiet=True))


@pytest.mark.parametrize("options, match", [
    ({"resume": ("runs/x",), "map": "mini"}, "--resume ignores --map"),
    ({"resume": ("runs/x",), "overwrite": True}, "--resume ignores --overwrite"),
    ({"seeds": (0, 0)}, r"--seeds must be distinct and at least one, got \[0, 0\]"),
    ({"seeds": ()}, r"--seeds must be distinct and at least one, got \[\]"),
    ({"seeds": (2 ** 32,)}, "--seeds: 4.29497e[+]09 is more than 4.29497e[+]09"),
    ({"minutes": 0.0}, "--minutes: 0 is not > 0"),
    ({"minutes": float("nan")}, "--minutes: nan is not a finite number"),
    ({"layouts": 0}, "--layouts: 0 is not >= 1"),
    ({"preset": "fast"}, "--preset fast: choose one of cpu, paper"),
    ({"profile": "fast"}, "--profile fast: choose one of released, cpu-hour"),
    ({"region": (0, 0, 9)}, r"--region takes X0 Y0 X1 Y1, got \(0, 0, 9\)")])
def test_options_are_checked_when_made(options, match):
    with pytest.raises(ValueError, match=match):
        TrainOptions(**options)


def test_run_directories_by_default_and_under_out():
    assert default_run_dirs("mini", (3,), None) == [Path("runs/mini-seed3")]
    assert default_run_dirs("maps/My Map.npz", (0, 1), None) == [
        Path("runs/My-Map-seed0"), Path("runs/My-Map-seed1")]
    assert default_run_dirs("mini", (3,), "out") == [Path("out")]
    assert default_run_dirs("mini", (0, 1), "out") == [Path("out/seed0"), Path("out/seed1")]
