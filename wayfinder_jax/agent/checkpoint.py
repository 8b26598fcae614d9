"""A training run's directory: the files it holds, the checkpoint format, and the checks a
resume makes (`TrainingRun` writes and reads it; `wayfinder train` asks it what a directory
holds).
"""

from __future__ import annotations

import json
from pathlib import Path

from flax import serialization

from wayfinder_jax.agent.learning_curve import read_metrics
from wayfinder_jax.agent.train_config import TrainConfig
from wayfinder_jax.base.rundir import (
    CONFIG_FILE,
    METRICS_FILE,
    POLICY_FILE,
    PROGRESS_FILE,
    STATE_FILE,
    lock_run_dir,
    refuse_other_run,
    usable_run_dir,
    write_atomic,
)

CHECKPOINT_FORMAT = 5
"""3: the checkpoint holds the config it was trained with, which a resume must match; 4:
`average_params` removed with the `average_decay` option; 5: `RunnerState` (the learner a
flax `TrainState`), the host progress and the best parameters inside the one atomic file.
Earlier run directories cannot be resumed."""
RESUMABLE_FORMATS = (5,)


CURVE_FILE = "learning_curve.png"
"""The learning curve drawn from the metrics."""
RUN_FILES = (STATE_FILE, METRICS_FILE, POLICY_FILE, PROGRESS_FILE, CONFIG_FILE, CURVE_FILE)
"""What a training run directory holds (besides `run.lock`): `--overwrite` removes these."""


def holds_run(run_dir: Path) -> bool:
    """Whether `run_dir` holds (part of) a training run: a checkpoint, a policy or metrics."""
    metrics = run_dir / METRICS_FILE
    return ((run_dir / STATE_FILE).exists() or (run_dir / POLICY_FILE).exists()
            or (metrics.exists() and metrics.stat().st_size > 0))


def check_new_run_dir(run_dir: Path, overwrite: bool) -> None:
    """ValueError when a new run may not start in `run_dir`: it is a file, holds another
    kind of run (`rundir.refuse_other_run`) or a config.json without a checkpoint (not a
    training run's), or holds a training run and not `overwrite` (naming `--resume` and
    `--overwrite`)."""
    if run_dir.exists() and not run_dir.is_dir():
        raise ValueError(f"--out {run_dir} is a file, not a directory")
    refuse_other_run(run_dir, "training")
    if (run_dir / CONFIG_FILE).exists() and not (run_dir / STATE_FILE).exists():
        raise ValueError(f"{run_dir} holds a {CONFIG_FILE} but no training checkpoint: it is "
                         f"not a training run's, and a training run never replaces it: pass "
                         f"another --out")
    if holds_run(run_dir) and not overwrite:
        raise ValueError(f"{run_dir} holds a training run ({describe_run(run_dir)}); "
                         f"continue it with `wayfinder train --resume {run_dir}`, or pass "
                         f"--overwrite to replace it")
    if holds_run(run_dir):
        _check_replaceable(run_dir)


def _check_replaceable(run_dir: Path) -> None:
    """ValueError unless the run files of `run_dir` are provably a training run's, which
    `--overwrite` removes: a checkpoint (of any format), or before the first one no file
    but metrics.jsonl (and its curve)."""
    state = run_dir / STATE_FILE
    if state.exists():
        try:
            _restore(state)
            return
        except ValueError as err:
            problem = str(err)
    else:
        found = [n for n in (POLICY_FILE, PROGRESS_FILE) if (run_dir / n).exists()]
        if not found:
            return
        problem = f"{run_dir} holds {', '.join(found)} but no checkpoint"
    raise ValueError(f"--overwrite replaces only a training run: {problem}; it is left as it "
                     f"is: delete it yourself or pass another --out")


def start_run_dir(run_dir: Path, overwrite: bool) -> None:
    """Make and lock a new run's directory (`check_new_run_dir`), with an empty
    `metrics.jsonl`; `overwrite` removes a training run's files first."""
    lock_run_dir(usable_run_dir(run_dir))
    check_new_run_dir(run_dir, overwrite)
    for name in RUN_FILES:
        (run_dir / name).unlink(missing_ok=True)
    (run_dir / METRICS_FILE).write_text("")


def describe_run(run_dir: Path) -> str:
    """'12 chunks, 48,000 env steps' from a run's metrics, or what it holds."""
    rows = read_metrics(run_dir / METRICS_FILE)
    if rows:
        return f"{len(rows)} chunks, {rows[-1].get('env_steps', 0):,} env steps"
    return "a checkpoint" if (run_dir / STATE_FILE).exists() else "a policy file"


def keep_metrics_until(file: Path, chunks: int) -> None:
    """Cut a metrics file back to its lines of chunks 1..`chunks` (a checkpoint's chunk):
    a run killed after its last checkpoint wrote lines that its resume trains again."""
    if not file.exists():
        return
    kept = [row for row in read_metrics(file) if row["chunk"] <= chunks]
    text = "".join(json.dumps(row) + "\n" for row in kept)
    if text.encode() != file.read_bytes():
        write_atomic(file, text.encode())


def _restore(file: Path) -> dict:
    """The raw checkpoint `file`, of any format; ValueError when it is missing or not
    one (not msgpack, or no `format`)."""
    try:
        raw = serialization.msgpack_restore(file.read_bytes())
    except Exception as err:  # msgpack raises several unrelated types on garbage
        raise ValueError(f"{file} is not a readable checkpoint ({type(err).__name__}: "
                         f"{err})") from err
    if not isinstance(raw, dict) or "format" not in raw:
        raise ValueError(f"{file} is not a readable checkpoint (msgpack without a format)")
    return raw


def read_checkpoint(run_dir: Path) -> dict:
    """The raw checkpoint of a run directory; ValueError when it is missing, unreadable or
    of a format this version cannot resume."""
    try:
        raw = _restore(Path(run_dir) / STATE_FILE)
    except ValueError as err:
        raise ValueError(f"{err}; start a new run") from err
    fmt = raw["format"]
    if fmt not in RESUMABLE_FORMATS:
        raise ValueError(f"{run_dir}: checkpoint format {fmt!r} cannot be resumed by this "
                         f"version (formats {RESUMABLE_FORMATS}); start a new run")
    return raw


def check_resume(run_dir: Path, config: TrainConfig, raw: dict | None = None) -> None:
    """ValueError naming every field (but `total_timesteps`, which may grow) in which
    `config` differs from the config the checkpoint of `run_dir` was trained with."""
    raw = read_checkpoint(run_dir) if raw is None else raw
    trained = TrainConfig.from_json(json.loads(raw["config"]), f"{run_dir}/{STATE_FILE}")
    diff = {k: (v, getattr(config, k)) for k, v in trained.to_json().items()
            if getattr(config, k) != getattr(trained, k) and k != "total_timesteps"}
    if diff:
        raise ValueError(f"{run_dir}: this run's config differs from the one its checkpoint "
                         f"was trained with (field: (trained, now)): {diff}; undo the change "
                         f"or start a new run")
