"""One writer per run directory: `run.lock`, held with `flock` for the life of the process.

    lock_run_dir(Path("runs/x"))   # ValueError naming the holder when another process has it
    write_atomic(file, data)       # a run directory's whole files: written, then renamed
    refuse_other_run(Path("runs/x"), "eval")   # ValueError when it holds a training run

Eval (`closedloop.eval_dir.RunLog`) and training (`experiments.runner.TrainingRun`) directories take
the same lock. The kernel drops it when the process dies (kill -9 included), so a stale
file never blocks; a second writer is refused with the first one's pid and command.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

LOCK_FILE = "run.lock"
CONFIG_FILE = "config.json"
"""What the run is: an eval's settings (`closedloop.eval_dir`) or a training's `TrainConfig`."""

STATE_FILE = "state.msgpack"
"""The checkpoint: state, progress, best parameters and config in one atomic file; the one
file a resume reads."""
POLICY_FILE = "policy.msgpack"
"""The best parameters as a policy file (`agent.policy`), for `wayfinder eval`."""
METRICS_FILE = "metrics.jsonl"
"""One JSON line per chunk (`agent.learning_curve.read_metrics`)."""
PROGRESS_FILE = "progress.json"
"""The checkpoint's host progress, for people."""

EPISODES_FILE = "episodes.jsonl"
"""One `EpisodeRecord` JSON line per finished WayFinder episode."""
LOW_LEVEL_FILE = "low_level_episodes.jsonl"
"""One low-level `EpisodeRecord` (queries empty) per path considered."""
OLD_LOW_LEVEL_FILE = "low_level.json"
"""The low level's successes (path -> bool) in the run directories of older versions:
refused (`closedloop.eval_dir.refuse_old_low_level`), as they hold no steps or trajectories."""
SUMMARY_FILE = "summary.json"
"""The run's `closedloop.metrics.RunSummary`."""

KIND_FILES = {"eval": (EPISODES_FILE, LOW_LEVEL_FILE, OLD_LOW_LEVEL_FILE, SUMMARY_FILE),
              "training": (STATE_FILE, METRICS_FILE, POLICY_FILE, PROGRESS_FILE)}
"""Files only one kind of run directory holds (both hold a `CONFIG_FILE`). Every run
directory file name is written here, the lowest floor that needs them: `agent.checkpoint` and
`closedloop.eval_dir` import them."""
_held_locks: dict[Path, int] = {}  # run dirs this process holds: path -> open lock fd


def lock_run_dir(directory: Path) -> None:
    """Hold `directory/run.lock` for the rest of this process; ValueError naming the
    process that holds it. Without `fcntl` (Windows) nothing is locked."""
    try:
        import fcntl
    except ImportError:
        return
    key = directory.resolve()
    if key in _held_locks:
        return
    fd = os.open(directory / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.read(fd, 4096).decode("utf-8", "replace").strip() or "another process"
        os.close(fd)
        raise ValueError(f"{directory} is being written by {holder}; wait for it to finish "
                         f"or pass another --out") from None
    os.ftruncate(fd, 0)
    os.write(fd, f"pid {os.getpid()} ({redact_command(' '.join(sys.argv))[:300]})\n".encode())
    _held_locks[key] = fd


def refuse_other_run(directory: Path, kind: str) -> None:
    """ValueError when `directory` holds files only another kind of run than `kind`
    (`KIND_FILES`) writes: neither kind writes into (or replaces the config.json of) the
    other's directory."""
    if kind not in KIND_FILES:
        raise ValueError(f"unknown run kind {kind!r} (one of {', '.join(KIND_FILES)})")
    for other, names in KIND_FILES.items():
        found = [name for name in names if (directory / name).exists()]
        if other != kind and found:
            article = "an" if other[0] in "aeiou" else "a"
            raise ValueError(f"{directory} holds {article} {other} run's files "
                             f"({', '.join(found)}); {'an' if kind[0] in 'aeiou' else 'a'} "
                             f"{kind} run never writes into it: pass another --out")


def usable_run_dir(directory: Path) -> Path:
    """`directory`, created if missing; ValueError (naming `--out`) when it is a file, cannot
    be created or is not writable."""
    if directory.exists() and not directory.is_dir():
        raise ValueError(f"--out {directory} is a file, not a directory")
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"--out {directory}: cannot create it ({err.strerror})") from err
    if not os.access(directory, os.W_OK | os.X_OK):
        raise ValueError(f"--out {directory}: not writable")
    return directory


def write_atomic(file: Path, data: bytes) -> None:
    """Write `file` through a temporary file and a rename (readers never see half a file;
    the temporary is this process's own, so two processes writing one file never mix)."""
    tmp = file.with_name(f".{file.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    tmp.replace(file)


def redact_command(command: str) -> str:
    """`command` with the secret of every URL in it replaced by `***`: the password of a
    `user:password@`, the whole userinfo of a `token@` (the lock file is read by other
    processes and printed in their refusal)."""
    command = re.sub(r"(://[^/\s:@]*):[^/\s@]*@", r"\1:***@", command)
    return re.sub(r"://[^/\s:@]+@", "://***@", command)

