"""`wayfinder train` and `wayfinder eval` as two localhost `jax.distributed` processes
(issue 39). Training: each process trains its block of the seeds and writes only their run
directories, which equal those of the same seeds trained in one process. Evaluation: each
process flies its block of the paths, process 0 alone writes the run directory, and it
holds the records of one process's run, one per path."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest
from flax.serialization import msgpack_restore
from localhost_processes import TIMEOUT_S, coordinator_address, finished_output

from wayfinder_jax.base.distributed import HEARTBEAT_VARIABLE
from wayfinder_jax.experiments.eval_options import EvalOptions
from wayfinder_jax.experiments.evaluation import run_eval
from wayfinder_jax.experiments.training import TrainOptions, run_training

TINY = {"max_level": 6, "train_paths_per_level": 8, "val_paths_per_level": 3, "num_envs": 4,
        "chunk_iterations": 8, "total_timesteps": 3200, "buffer_size": 256,
        "learning_starts": 20, "target_update_interval": 64, "burn_in_episodes": 4,
        "episodes_per_level": 4, "eval_interval_episodes": 6, "batch_size": 8}
"""A training of 25 chunks of a few milliseconds on `mini` (the agent tests' `small_config`,
longer)."""

TIMED = ("wall_s", "steps_per_s", "elapsed_s")


def _train_process(out, coordinator: str, index: int) -> subprocess.Popen:
    sets = [f"--set={k}={v}" for k, v in TINY.items()]
    argv = [sys.executable, "-m", "wayfinder_jax.cli", "train", "--map", "mini", "--seeds",
            "0", "1", "2", "--out", str(out), "--quiet", "--devices", "1", *sets,
            "--coordinator", coordinator, "--num-processes", "2", "--process-id", str(index)]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", HEARTBEAT_VARIABLE: "6"}  # (default 20)
    return subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _eval_process(paths, out, store, coordinator: str, index: int) -> subprocess.Popen:
    argv = [sys.executable, "-m", "wayfinder_jax.cli", "eval", "--map", "mini", "--split", "all",
            "--paths", str(paths), "--high-level", "planner", "--out", str(out), "--store",
            str(store), "--quiet", "--no-report", "--devices", "1", "--coordinator", coordinator,
            "--num-processes", "2", "--process-id", str(index)]
    return subprocess.Popen(argv, env={**os.environ, "JAX_PLATFORMS": "cpu"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _untimed(value):
    """A record's JSON without its measured times (`*_s` keys: latencies, overheads)."""
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if not k.endswith("_s")}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def _records(path) -> dict[str, dict]:
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    by_key = {line["path"]: _untimed(line) for line in lines}
    assert len(by_key) == len(lines)  # one record per path
    return by_key


def _metrics(run_dir) -> list[dict]:
    lines = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in line.items() if k not in TIMED} for line in lines]


@pytest.mark.slow
def test_two_processes_train_the_seeds_of_one_and_a_kill_resumes(mini_grid, tmp_path):
    """Process 0 trains seeds 0 and 1 (`process_block`: the first takes the extra), process
    1 seed 2; process 1 is killed after its first checkpoint, which stops process 0 too (jax's
    heartbeat); `--resume` in one process then finishes all three, each equal to the seed
    trained in one process without a stop, no chunk written twice."""
    coordinator = coordinator_address()
    workers = [_train_process(tmp_path / "two", coordinator, i) for i in range(2)]
    seed2 = tmp_path / "two" / "seed2"
    deadline = time.monotonic() + TIMEOUT_S
    while not (seed2 / "state.msgpack").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    workers[1].kill()
    if not (seed2 / "state.msgpack").exists():
        workers[0].kill()
        ends = [w.communicate()[1][-1500:] for w in workers]
        pytest.fail(f"no checkpoint of seed 2 within {TIMEOUT_S} s; the processes' stderr:\n"
                    + "\n---\n".join(ends))
    saved = json.loads(msgpack_restore((seed2 / "state.msgpack").read_bytes())["host"])["chunks"]
    for worker in workers:
        worker.communicate(timeout=TIMEOUT_S)
    assert workers[1].returncode != 0
    locks = {s: (tmp_path / "two" / f"seed{s}" / "run.lock").read_text() for s in (0, 1, 2)}
    assert [f"pid {workers[i].pid} " in locks[s] for s, i in ((0, 0), (1, 0), (2, 1))] == [True] * 3
    resumed = run_training(TrainOptions(resume=(str(tmp_path / "two"),), quiet=True))
    one = run_training(TrainOptions(map="mini", seeds=(0, 1, 2), out=str(tmp_path / "one"),
                                    overrides=TINY, quiet=True))
    assert [r.seed for r in resumed.seeds] == [0, 1, 2] == [r.seed for r in one.seeds]
    for seed in (0, 1, 2):
        two, alone = tmp_path / "two" / f"seed{seed}", tmp_path / "one" / f"seed{seed}"
        assert (two / "policy.msgpack").read_bytes() == (alone / "policy.msgpack").read_bytes()
        chunks = [line["chunk"] for line in _metrics(two)]
        assert chunks == list(range(1, len(chunks) + 1))  # each chunk once
        assert _metrics(two) == _metrics(alone)
    assert 0 < saved < len(_metrics(tmp_path / "one" / "seed2"))  # seed 2 was killed mid-run
    policies = {(tmp_path / "one" / f"seed{s}" / "policy.msgpack").read_bytes() for s in (0, 1, 2)}
    assert len(policies) == 3  # the seeds differ


@pytest.mark.slow
def test_two_processes_evaluate_as_one_and_only_process_0_writes(mini_grid, tmp_path):
    from wayfinder_jax import make_paths

    paths = tmp_path / "mini_paths.npz"
    make_paths("mini", "all", 3, levels=(2, 3, 4), seed=5, show_progress=False).save(paths)
    coordinator = coordinator_address()
    workers = [_eval_process(paths, tmp_path / out, tmp_path / f"store{i}.jsonl", coordinator, i)
               for i, out in enumerate(("two", "never"))]
    one = run_eval(EvalOptions(maps=("mini",), split="all", paths=str(paths),
                               high_level="planner", out=str(tmp_path / "one"),
                               store=str(tmp_path / "store.jsonl"), quiet=True, no_report=True))
    printed = [finished_output(w, "an eval process") for w in workers]
    assert "process 0 writes the run directory" in printed[1]
    assert not (tmp_path / "never").exists() and not (tmp_path / "store1.jsonl").exists()
    two = tmp_path / "two"
    for name in ("episodes.jsonl", "low_level_episodes.jsonl"):
        assert _records(two / name) == _records(tmp_path / "one" / name)
    assert len(_records(two / "low_level_episodes.jsonl")) == 9
    files = [sorted(str(p.relative_to(d)) for p in d.rglob("*")) for d in (two, tmp_path / "one")]
    assert files[0] == files[1] and "figures/trajectories_mini.png" in files[0]
    summary = json.loads((two / "summary.json").read_text())
    assert _untimed(summary["rows"]) == _untimed(one.summary.to_json()["rows"])
    stored = [json.loads(line) for line in (tmp_path / "store0.jsonl").read_text().splitlines()]
    assert sorted(s["record"]["path"] for s in stored) == sorted(_records(two / "episodes.jsonl"))


def test_fewer_seeds_than_processes_is_refused(monkeypatch):
    import jax

    from wayfinder_jax.experiments.training import this_process_share

    assert this_process_share((4, 5), ["a", "b"]) == ((4, 5), ["a", "b"])  # one process
    monkeypatch.setattr(jax, "process_count", lambda: 3)
    monkeypatch.setattr(jax, "process_index", lambda: 2)
    assert this_process_share((4, 5, 6, 7), ["a", "b", "c", "d"]) == ((7,), ["d"])
    assert this_process_share(None, ["a", "b", "c"]) == (None, ["c"])  # a resume
    with pytest.raises(ValueError, match="3 processes train whole seeds: give at least 3"):
        this_process_share((4, 5), ["a", "b"])
