"""The host side of training: data, validation, early stopping, checkpoints, the loop.

    run = TrainingRun(TrainConfig(map="mini", total_timesteps=20_000))
    results = run([0, 1, 2], run_dirs=["runs/s0", "runs/s1", "runs/s2"])  # one per seed
    results = run([0])                                                  # in memory
    results = run.resume(["runs/s0"])                                   # continue

Several seeds train together, each chunk of each seed in turn through the one compiled
`train.make_train(config).chunk`, so seed s ends bit-identical to a run of seed s alone
(`jax.vmap` over seeds batches their gradient reductions, which then round differently in
the last bits, and was only 6% faster on 2 cores; docs/fidelity.md). Between chunks the
host evaluates each seed on the validation paths, advances its curriculum on validation,
keeps its best parameters (`BestKeeper`; chosen on `config.selection_split` when that is
another committed set than `val`, so the curriculum and the choice read different paths),
stops it when its patience runs out (its state is kept as it was then), appends its metrics
line and then, at every evaluation and at the end, an atomic checkpoint into its run
directory (whose files and checkpoint format are
`agent.checkpoint`'s).

With `config.layouts` the env is `layouts.stack_layouts` of the map and those layouts (each
layout's training paths merged into one set); validation pools the map's validation paths
with each of `config.val_layouts`' (flown on that layout's own grid) and logs each set's
accuracy (`val_per_layout`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import signal
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from wayfinder_jax.agent.checkpoint import (
    CHECKPOINT_FORMAT,
    CONFIG_FILE,
    CURVE_FILE,
    METRICS_FILE,
    POLICY_FILE,
    PROGRESS_FILE,
    STATE_FILE,
    check_resume,
    keep_metrics_until,
    read_checkpoint,
    start_run_dir,
)
from wayfinder_jax.agent.curriculum import BestKeeper, Curriculum, advance_on_validation
from wayfinder_jax.agent.data_parallel import sharded_chunk, state_shardings
from wayfinder_jax.agent.learning_curve import plot_curve
from wayfinder_jax.agent.policy import Policy, policy_bytes
from wayfinder_jax.agent.train import RunnerState, TrainFunctions, make_train
from wayfinder_jax.agent.train_config import TrainConfig
from wayfinder_jax.base.config import EVAL_MULTIPLIER
from wayfinder_jax.base.progress import Progress
from wayfinder_jax.base.rundir import lock_run_dir, write_atomic
from wayfinder_jax.closedloop.evaluate import fly_episodes
from wayfinder_jax.envs.env import EnvParams, WayFinderEnv
from wayfinder_jax.envs.layouts import stack_layouts
from wayfinder_jax.paths.committed import committed_path_file, load_paths, training_paths
from wayfinder_jax.paths.pathset import step_limit
from wayfinder_jax.paths.records import PathRecords, subset_per_level

HOST_ONLY_FIELDS = {"patience": 0, "eval_interval_episodes": 1, "val_paths_per_level": 0,
                    "layouts": (), "val_layouts": (), "selection_split": "val"}
"""TrainConfig fields the chunk never reads: runs that differ only in them share its
compiled code."""


def compiled_train(config: TrainConfig) -> tuple[TrainFunctions, Callable, Callable]:
    """`make_train(config)`, its jitted `init(key, env_params)` and its jitted
    `chunk(env_params, state) -> (state, metrics)` (donating `state`), one triple per config
    but its host-only fields: the states' static parts (the network's `apply`, the optimizer)
    are then the same objects, so a later run of an equal config reuses the compiled code."""
    return _compiled_train(dataclasses.replace(config, **HOST_ONLY_FIELDS))


@functools.lru_cache(maxsize=8)
def _compiled_train(config: TrainConfig):
    functions = make_train(config)
    if config.data_devices == 1:
        return (functions, jax.jit(functions.init),
                jax.jit(functions.chunk, donate_argnums=(1,)))
    return (functions, jax.jit(functions.init, out_shardings=state_shardings(config)),
            jax.jit(sharded_chunk(config, functions.chunk), donate_argnums=(1,)))


def _distinct_buffers(tree):
    """A copy whose leaves are separate device buffers (the chunk donates its state)."""
    return jax.tree_util.tree_map(lambda x: jnp.array(x, copy=True), tree)


class ValidationSet(NamedTuple):
    """One validation set: its map or layout name, the env params it is flown on, the
    episodes' starts `(V,)`, goals `(V, 2)`, step limits `(V,)` and optimal counts `(V,)`
    (NumPy), sorted by optimal count."""

    name: str
    params: EnvParams
    start: jax.Array
    goal: jax.Array
    limit: jax.Array
    optimal: np.ndarray


def _validation_set(name: str, grid, params, records: PathRecords) -> ValidationSet:
    """`records` flown on `grid` / `params`, sorted by optimal (stable), with step limits."""
    pathset = records.to_pathset(grid)
    optimal = np.sort(records.optimal, kind="stable")
    return ValidationSet(name, params, jnp.asarray(pathset.start), jnp.asarray(pathset.goal),
                         jnp.asarray(step_limit(optimal, EVAL_MULTIPLIER)), optimal)


@dataclass
class SeedProgress:
    """One seed's host progress: its seed (None in a checkpoint without one), the chunks it
    trained, the wall seconds of its chunks and the episode count its next validation waits
    for. Checkpointed (with the best accuracy) as the checkpoint's `host` and `PROGRESS_FILE`."""

    seed: int | None
    chunks: int
    wall_s: float
    next_eval: int

    def to_json(self, best: BestKeeper) -> dict:
        """The checkpoint's `host` dict: these fields, then `best`'s accuracy (None before
        the first validation) and evaluations since it."""
        return {"seed": self.seed, "chunks": self.chunks, "wall_s": self.wall_s,
                "next_eval": self.next_eval,
                "best_accuracy": best.best if math.isfinite(best.best) else None,
                "since_best": best.since_best}

    @classmethod
    def from_json(cls, host: dict) -> SeedProgress:
        """The progress a checkpoint's `host` dict holds (`to_json`)."""
        return cls(host.get("seed"), host["chunks"], host["wall_s"], host["next_eval"])


@dataclass
class SeedRun:
    """One seed within a `TrainingRun` call: its state, progress, best parameters, run
    directory (None: in memory), this call's metrics lines and why its patience stopped it
    (None while it trains)."""

    state: RunnerState
    progress: SeedProgress
    best: BestKeeper
    run_dir: Path | None
    history: list[dict] = field(default_factory=list)
    finished: str | None = None


@dataclass(frozen=True)
class SeedResult:
    """One seed's result: its final state, best parameters and accuracy (-inf without
    validation), this call's metrics lines, why it stopped ("total_timesteps", "minutes",
    "max_chunks", "patience", "interrupted") and its run directory (None: in memory)."""

    seed: int | None
    state: RunnerState
    best_params: object
    best_accuracy: float
    metrics: list[dict]
    stopped: str
    run_dir: Path | None


class TrainingRun:
    """The grid, training and validation paths and compiled chunk of one config; calling it
    trains seeds (see the module docstring)."""

    def __init__(self, config: TrainConfig, grid=None, show_progress: bool = False):
        """`show_progress`: a progress bar for each grid cache that has to be built first
        (about 2 minutes per whole map), each path set generated (about a minute per whole
        layout, cached after) and the layouts' stack (minutes for 8 whole layouts when their
        caches are not in memory)."""
        from wayfinder_jax.world.grid import load_grid

        check_trainable(config)
        if config.selection_split != "val" and config.region is not None:
            raise ValueError(f"selection_split {config.selection_split!r} is a committed set of "
                             f"the whole map: a run with a region chooses on `val`")
        self.config = config
        self._show_progress = show_progress
        self.grid = grid if grid is not None else load_grid(config.map, config.preset,
                                                             region=config.region,
                                                             show_progress=show_progress)
        paths = self._paths(config.map, self.grid, "train",
                            config.train_paths_per_level).to_pathset(self.grid)
        constants = {"step_multiplier": config.step_multiplier}
        self.layouts = None
        if config.layouts:
            grids = [self.grid] + [load_grid(name, config.preset, show_progress=show_progress)
                                   for name in config.layouts]
            pathsets = [paths] + [
                self._paths(name, g, "all", config.train_paths_per_level).to_pathset(g)
                for name, g in zip(config.layouts, grids[1:], strict=True)]
            self.layouts = stack_layouts(grids, pathsets, show_progress=show_progress,
                                         **constants)
            self.env_params = self.layouts.params
        else:
            self.env_params = WayFinderEnv.make_params(self.grid, paths, **constants)
        self.functions, self._init, self._chunk = compiled_train(config)
        self.net = self.functions.network
        self.curriculum = Curriculum(**config.curriculum_kwargs())
        self._val: list[ValidationSet] = []
        if config.val_paths_per_level > 0:
            try:
                val = self._paths(config.map, self.grid, "val", config.val_paths_per_level)
            except ValueError:
                val = None  # a region without validation paths
            if val is not None:
                self._add_validation(config.map, self.grid, self.env_params, val)
            for name in config.val_layouts:
                g = load_grid(name, config.preset, show_progress=show_progress)
                split = "val" if committed_path_file(name, "val").exists() else "all"
                records = self._paths(name, g, split, config.val_paths_per_level)
                params = WayFinderEnv.make_params(g, records.to_pathset(g), **constants)
                self._add_validation(name, g, params, records)
        self._selection: list[ValidationSet] = []
        if config.selection_split != "val":
            records = load_paths(config.map, config.selection_split)
            self._selection.append(_validation_set(config.map, self.grid, self.env_params,
                                                   records))

    def _add_validation(self, name: str, grid, params, records: PathRecords) -> None:
        records = subset_per_level(records, self.config.val_paths_per_level)
        self._val.append(_validation_set(name, grid, params, records))

    def _paths(self, name: str, grid, split: str, per_level: int) -> PathRecords:
        """A split of the map or layout `name` on `grid` (layouts are whole maps: a config with
        layouts has no region)."""
        c = self.config
        return training_paths(name, split, per_level, grid, levels=(c.min_level, c.max_level),
                              seed=c.paths_seed, whole_map=c.region is None,
                              show_progress=self._show_progress)

    # -- the pure pieces -------------------------------------------------------------
    def init(self, seed: int) -> RunnerState:
        """The first state of a seed (key `jax.random.key(seed)`)."""
        return _distinct_buffers(self._init(jax.random.key(seed), self.env_params))

    def chunk(self, state: RunnerState):
        """`chunk_iterations` iterations of one seed: (state, metrics); donates `state`."""
        return self._chunk(self.env_params, state)

    def policy(self, params) -> Policy:
        """One seed's `params` as the `Policy` its file will hold: this run's network and
        config, so it observes in the goal frame the network is trained on."""
        return Policy(params=params, net=self.net,
                      config_json=json.dumps(self.config.to_json(), sort_keys=True))

    def validate(self, params, sets: list[ValidationSet] | None = None) -> dict | None:
        """Greedy success of one seed's `params` on the validation subsets (or `sets`),
        pooled over every set, overall and per level, with each layout's own accuracy under
        `per_layout` when there are several (None without validation paths)."""
        sets = self._val if sets is None else sets
        if not sets:
            return None
        successes, optimals, per_layout = [], [], {}
        for val in sets:
            out = fly_episodes(self.policy(params), val.params, val.start, val.goal, val.limit,
                               slots=min(256, len(val.optimal)))
            successes.append(np.asarray(out.success))
            optimals.append(val.optimal)
            per_layout[val.name] = float(successes[-1].mean())
        success, optimal = np.concatenate(successes), np.concatenate(optimals)
        per_level = {int(lv): float(success[optimal == lv].mean()) for lv in np.unique(optimal)}
        result = {"accuracy": float(success.mean()), "per_level": per_level}
        if len(sets) > 1:
            result["per_layout"] = per_layout
        return result

    # -- checkpoints ----------------------------------------------------------------------
    def save(self, seed: SeedRun) -> None:
        """One seed's checkpoint: `STATE_FILE` (state, progress, best parameters, config)
        is the one file a resume reads; the config, progress and policy files are written
        beside it for people and `wayfinder eval`. Every file is replaced atomically."""
        run_dir, best = seed.run_dir, seed.best
        run_dir.mkdir(parents=True, exist_ok=True)
        host = seed.progress.to_json(best)
        config = self.config.to_json()
        blob = {"format": CHECKPOINT_FORMAT, "config": json.dumps(config),
                "host": json.dumps(host),
                "state": serialization.to_state_dict(jax.device_get(seed.state))}
        if best.params is not None:
            blob["best_params"] = serialization.to_state_dict(best.params)
        write_atomic(run_dir / STATE_FILE, serialization.msgpack_serialize(blob))
        write_atomic(run_dir / CONFIG_FILE, json.dumps(config, indent=2).encode())
        write_atomic(run_dir / PROGRESS_FILE, json.dumps(host, indent=2).encode())
        if best.params is not None:
            write_atomic(run_dir / POLICY_FILE, policy_bytes(best.params, config))

    def load(self, run_dir: Path) -> SeedRun:
        """One seed's checkpoint; ValueError when it is unreadable or was trained with another
        config than this run's (`check_resume`)."""
        raw = read_checkpoint(run_dir)
        check_resume(run_dir, self.config, raw)
        template = jax.eval_shape(self.functions.init, jax.random.key(0), self.env_params)
        try:
            stored = raw["state"]
            if template.average is None and isinstance(stored, dict):
                stored.setdefault("average", None)  # written before the average existed
            state = serialization.from_state_dict(template, stored)
            host = json.loads(raw["host"])
            progress = SeedProgress.from_json(host)
            best_params = (serialization.from_state_dict(state.learner.params,
                                                         raw["best_params"])
                           if "best_params" in raw else None)
        except (ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{run_dir}: the checkpoint does not fit this config's training "
                             f"state ({err}); start a new run") from err
        best = BestKeeper(self.config.patience,
                          host["best_accuracy"] if host.get("best_accuracy") is not None
                          else -np.inf, host.get("since_best", 0))
        best.params = jax.device_get(best_params)
        state = jax.device_get(state)
        if self.config.data_devices > 1:  # laid out as the chunk's own output: no recompile
            state = jax.device_put(state, state_shardings(self.config))
        return SeedRun(state, progress, best, run_dir)

    # -- the host loop --------------------------------------------------------------------
    def resume(self, run_dirs: Sequence[str | Path], **kwargs) -> list[SeedResult]:
        """Continue the runs saved in `run_dirs` (one seed each, saved at the same chunk)."""
        return self(None, resume=run_dirs, **kwargs)

    def __call__(self, seeds: Sequence[int] | None, *,
                 run_dirs: Sequence[str | Path | None] | None = None,
                 resume: Sequence[str | Path] | None = None, minutes: float | None = None,
                 max_chunks: int | None = None, show_progress: bool = True,
                 overwrite: bool = False) -> list[SeedResult]:
        """Train `seeds` (or continue `resume`'s run directories) until `total_timesteps`,
        `minutes` of wall time, `max_chunks` chunks, every seed's patience or a Ctrl-C (which
        ends the current round of chunks, checkpoints every seed and stops with "interrupted";
        a second Ctrl-C aborts at once); one `SeedResult` per seed. Each run directory is
        locked for the process (`rundir.lock_run_dir`); a new run refuses a directory that
        holds one unless `overwrite`; a resume first drops the metrics lines after its
        checkpoint's chunk (they are trained again, bit for bit), so no chunk is ever written
        twice."""
        if minutes is not None and not (math.isfinite(minutes) and minutes > 0):
            raise ValueError(f"minutes must be a positive number (None: no limit), got "
                             f"{minutes!r}")
        runs = (self._continue(resume) if resume is not None
                else self._start(seeds, run_dirs, overwrite))
        deadline = time.perf_counter() + 60 * minutes if minutes is not None else math.inf
        stopped = self._train_rounds(runs, deadline, max_chunks, show_progress)
        return [self._finish(seed, stopped) for seed in runs]

    def _start(self, seeds: Sequence[int], run_dirs: Sequence[str | Path | None] | None,
               overwrite: bool) -> list[SeedRun]:
        """New seeds, each with its run directory made and locked (None: in memory)."""
        seeds = list(seeds)
        if not seeds or len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds must be distinct and at least one, got {seeds}")
        dirs = _distinct_dirs([Path(d) if d is not None else None for d in (
            run_dirs if run_dirs is not None else [None] * len(seeds))])
        if len(dirs) != len(seeds):
            raise ValueError(f"{len(seeds)} seeds but {len(dirs)} run directories")
        first_eval = self.config.eval_interval_episodes
        runs = [SeedRun(self.init(s), SeedProgress(s, 0, 0.0, first_eval),
                        BestKeeper(self.config.patience), d)
                for s, d in zip(seeds, dirs, strict=True)]
        for d in dirs:
            if d is not None:
                start_run_dir(d, overwrite)
        return runs

    def _continue(self, resume: Sequence[str | Path]) -> list[SeedRun]:
        """The checkpointed seeds of `resume`'s run directories, locked, their metrics cut
        back to their checkpoint's chunk (seeds saved at different chunks each go on from
        their own, as the processes of a several-process run leave them)."""
        dirs = _distinct_dirs([Path(d) for d in resume])
        for d in dirs:
            lock_run_dir(d)
        runs = [self.load(d) for d in dirs]
        for seed in runs:
            keep_metrics_until(seed.run_dir / METRICS_FILE, seed.progress.chunks)
            seed.state = _distinct_buffers(seed.state)
        return runs

    def _train_rounds(self, runs: list[SeedRun], deadline: float, max_chunks: int | None,
                      show_progress: bool) -> str:
        """Rounds of one chunk per seed still training until one of `__call__`'s stops;
        returns why the rounds ended (a seed its patience stops says so in `finished`)."""
        c, n = self.config, len(runs)
        per_chunk = c.chunk_iterations * c.env_steps_per_iteration
        total_chunks = math.ceil(c.total_timesteps / per_chunk)
        done_chunks = 0
        label = "train" if n == 1 else f"train x{n} seeds"

        def training(seed: SeedRun) -> bool:  # one its patience stopped is kept as it was
            return seed.finished is None and seed.progress.chunks < total_chunks

        with Progress(total_chunks * per_chunk * n, label, unit="steps", enabled=show_progress,
                      initial=sum(s.progress.chunks for s in runs) * per_chunk) as bar, \
                _deferred_interrupt() as interrupted:
            while any(training(seed) for seed in runs):
                if interrupted.is_set():
                    return "interrupted"
                if max_chunks is not None and done_chunks >= max_chunks:
                    return "max_chunks"
                if time.perf_counter() >= deadline:
                    return "minutes"
                done_chunks += 1
                for seed in [seed for seed in runs if training(seed)]:
                    self._train_chunk(seed, total_chunks)
                    bar.update(per_chunk)
        return "total_timesteps"

    def _train_chunk(self, seed: SeedRun, total_chunks: int) -> None:
        """One chunk of one seed, then its host work (`_after_chunk`)."""
        t0 = time.perf_counter()
        seed.state, metrics = self.chunk(seed.state)
        metrics = jax.device_get(metrics)
        seed.progress.chunks += 1
        seed.progress.wall_s += time.perf_counter() - t0
        self._after_chunk(seed, metrics, total_chunks)
        if seed.best.should_stop:
            seed.finished = "patience"

    def _finish(self, seed: SeedRun, stopped: str) -> SeedResult:
        """A seed's result; in its run directory the last checkpoint (unless its patience
        stopped it, checkpointed then) and the learning curve."""
        best = seed.best
        if best.params is None:
            best.params = jax.device_get(seed.state.kept_params())
        if seed.run_dir is not None:
            if seed.finished is None:
                self.save(seed)
            _plot(seed.run_dir)
        return SeedResult(seed=seed.progress.seed, state=seed.state, best_params=best.params,
                          best_accuracy=best.best, metrics=seed.history,
                          stopped=seed.finished or stopped, run_dir=seed.run_dir)

    def _after_chunk(self, seed: SeedRun, m: dict, total_chunks: int) -> None:
        """A seed's host work after a chunk: when due its validation (curriculum level, best
        parameters), its metrics line, then when validated the checkpoint that covers that
        line (a kill between the two leaves a line past the checkpoint, which the resume
        drops and trains again; never a checkpoint past its line)."""
        progress, state = seed.progress, seed.state
        record = self._record(state, m, progress)
        episodes = int(state.episodes)
        validated = self._val and (episodes >= progress.next_eval
                                   or progress.chunks == total_chunks)
        if validated:
            while progress.next_eval <= episodes:
                progress.next_eval += self.config.eval_interval_episodes
            seed.state = self._validate_into(record, state, seed.best)
        seed.history.append(record)
        if seed.run_dir is not None:
            _append_metrics(seed.run_dir, record)
            if validated:
                self.save(seed)

    def _validate_into(self, record: dict, state: RunnerState,
                       best: BestKeeper) -> RunnerState:
        """Validate `state`'s kept parameters (`RunnerState.kept_params`): the accuracies
        into `record`, the best parameters into `best`; returns `state` at the level
        validation advances it to."""
        kept = state.kept_params()
        val = self.validate(kept)
        record["val_accuracy"] = val["accuracy"]
        record["val_per_level"] = val["per_level"]
        if "per_layout" in val:
            record["val_per_layout"] = val["per_layout"]
        chosen_on = val["accuracy"]
        if self._selection:  # the kept checkpoint is chosen on another set than `val`
            chosen_on = self.validate(kept, self._selection)["accuracy"]
            record["selection_accuracy"] = chosen_on
        record["val_best"] = best.update(chosen_on, kept)
        if self.config.curriculum_mode in ("validation", "both"):
            level = int(state.level)
            acc = val["per_level"].get(level, val["accuracy"])
            state = state.replace(level=jnp.int32(advance_on_validation(
                level, acc, self.curriculum)))
        return state

    def _record(self, state: RunnerState, m: dict, progress: SeedProgress) -> dict:
        """One chunk's metrics line from its metric sums `m` (`train.empty_metrics`)."""
        n = max(int(m["n_updates"]), 1)
        eps_lv, succ_lv = np.asarray(m["level_episodes"]), np.asarray(m["level_successes"])
        finished = int(eps_lv.sum())
        return {"chunk": progress.chunks, "env_steps": int(state.env_steps),
                "updates": int(state.learner.step), "episodes": int(state.episodes),
                "level": int(state.level), "epsilon": float(m["epsilon"]),
                "loss": float(m["loss"]) / n if m["n_updates"] else None,
                "mean_abs_td": float(m["td"]) / n if m["n_updates"] else None,
                "mean_q": float(m["q"]) / n if m["n_updates"] else None,
                "chunk_episodes": finished,
                "success_rate": float(succ_lv.sum()) / finished if finished else None,
                "success_per_level": {int(lv): float(succ_lv[lv] / eps_lv[lv])
                                      for lv in np.flatnonzero(eps_lv)},
                "reward_per_step": float(m["reward"]) / (self.config.chunk_iterations
                                                         * self.config.env_steps_per_iteration),
                "wall_s": round(progress.wall_s, 3)}


def _append_metrics(run_dir: Path, record: dict) -> None:
    """Append one chunk's metrics line to the run's `METRICS_FILE`."""
    with open(run_dir / METRICS_FILE, "a") as f:
        f.write(json.dumps(record) + "\n")


def _distinct_dirs(dirs: list[Path | None]) -> list[Path | None]:
    """`dirs`; ValueError when two name one directory (`./D` and its absolute path too):
    its seed would be trained, and each chunk logged, twice."""
    seen: dict[Path, Path] = {}
    for d in dirs:
        if d is not None and seen.setdefault(d.resolve(), d) is not d:
            raise ValueError(f"the run directory {d.resolve()} is named twice "
                             f"({seen[d.resolve()]} and {d}); name each run directory once")
    return dirs


def check_trainable(config: TrainConfig) -> None:
    """ValueError when `config` would train or validate on what only reports (docs/protocol.md):
    a reporting layout anywhere, as a whole-map layout a map with a committed test split, or
    one map twice. Maps are compared by content (`layouts.reference_of`): a reference map by
    path or under another name is that reference map."""
    from wayfinder_jax.envs.layouts import map_sha256, reference_of
    from wayfinder_jax.world.maps import reporting_layouts

    names = (config.map, *config.layouts, *config.val_layouts)
    refs = {name: reference_of(name) for name in names}

    def shown(name) -> str:
        ref = refs[name]
        return str(name) if ref in (None, str(name)) else (
            f"{name} (the reference map {ref!r}, by its content sha256)")

    for name in names:
        if refs[name] in reporting_layouts():
            raise ValueError(f"{shown(name)} is a reporting layout: it is only flown to report, "
                             f"never trained or validated on (docs/protocol.md); train on "
                             f"neighborhood")
    tested = [n for n in names[1:] if refs[n] is not None
              and committed_path_file(refs[n], "test").exists()]
    if tested:
        raise ValueError(f"{[shown(n) for n in tested]}: a layout is used whole, and these "
                         f"maps' test splits lie on them; only `map` is trained on its training "
                         f"split (docs/protocol.md)")
    seen: dict[str, str] = {}
    for name in names:
        first = seen.setdefault(map_sha256(name), name)
        if first != name:
            raise ValueError(f"{name} holds the same map as {first} (one content sha256): map, "
                             f"layouts and val_layouts must be distinct maps")


@contextmanager
def _deferred_interrupt():
    """Within: the first Ctrl-C (SIGINT) only sets the yielded event, so the loop can end its
    round of chunks and checkpoint; a second one raises KeyboardInterrupt as usual. Outside
    the main thread (no signal handlers there) the event never fires."""
    event = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield event
        return

    def first(signum, frame):
        event.set()
        signal.signal(signal.SIGINT, previous)
        print("\nwayfinder train: interrupted; checkpointing after this round of chunks "
              "(Ctrl-C again to abort without it)", flush=True)

    previous = signal.signal(signal.SIGINT, first) or signal.default_int_handler
    try:
        yield event
    finally:
        signal.signal(signal.SIGINT, previous)


def _plot(run_dir: Path) -> None:
    try:
        plot_curve(run_dir / METRICS_FILE, run_dir / CURVE_FILE)
    except ValueError:
        pass  # no rows yet


