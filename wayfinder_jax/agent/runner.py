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
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from wayfinder_jax.agent.checkpoint import (
    CHECKPOINT_FORMAT,
    check_resume,
    keep_metrics_until,
    read_checkpoint,
    start_run_dir,
)
from wayfinder_jax.agent.curriculum import BestKeeper, Curriculum, advance_on_validation
from wayfinder_jax.agent.evaluate import fly_episodes
from wayfinder_jax.agent.learning_curve import plot_curve
from wayfinder_jax.agent.policy import Policy, policy_bytes
from wayfinder_jax.agent.train import RunnerState, TrainFunctions, make_train
from wayfinder_jax.agent.train_config import TrainConfig
from wayfinder_jax.config import EVAL_MULTIPLIER
from wayfinder_jax.env import EnvParams, WayFinderEnv
from wayfinder_jax.layouts import stack_layouts
from wayfinder_jax.paths.committed import committed_path_file, load_paths, training_paths
from wayfinder_jax.paths.pathset import step_limit
from wayfinder_jax.paths.records import PathRecords, subset_per_level
from wayfinder_jax.progress import Progress
from wayfinder_jax.rundir import lock_run_dir, write_atomic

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
    return (functions, jax.jit(functions.init),
            jax.jit(functions.chunk, donate_argnums=(1,)))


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


class TrainingRun:
    """The grid, training and validation paths and compiled chunk of one config; calling it
    trains seeds (see the module docstring)."""

    def __init__(self, config: TrainConfig, grid=None, show_progress: bool = False):
        """`show_progress`: a progress bar for each grid cache that has to be built first
        (about 2 minutes per whole map)."""
        from wayfinder_jax.world.grid import load_grid

        check_trainable(config)
        if config.selection_split != "val" and (config.region is not None or config.layouts):
            raise ValueError(f"selection_split {config.selection_split!r} is a committed set of "
                             f"the whole map: a run with a region or layouts chooses on `val`")
        self.config = config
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
            self.layouts = stack_layouts(grids, pathsets, **constants)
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
                              seed=c.paths_seed, whole_map=c.region is None)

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
    def save(self, run_dir: Path, state: RunnerState, host: dict, best: BestKeeper) -> None:
        """One seed's checkpoint: `state.msgpack` (state, progress, best parameters, config)
        is the one file a resume reads; config.json, progress.json and policy.msgpack are
        written beside it for people and `wayfinder eval`. Every file is replaced atomically."""
        run_dir.mkdir(parents=True, exist_ok=True)
        host = {**host, "best_accuracy": best.best if math.isfinite(best.best) else None,
                "since_best": best.since_best}
        config = self.config.to_json()
        blob = {"format": CHECKPOINT_FORMAT, "config": json.dumps(config),
                "host": json.dumps(host),
                "state": serialization.to_state_dict(jax.device_get(state))}
        if best.params is not None:
            blob["best_params"] = serialization.to_state_dict(best.params)
        write_atomic(run_dir / "state.msgpack", serialization.msgpack_serialize(blob))
        write_atomic(run_dir / "config.json", json.dumps(config, indent=2).encode())
        write_atomic(run_dir / "progress.json", json.dumps(host, indent=2).encode())
        if best.params is not None:
            write_atomic(run_dir / "policy.msgpack", policy_bytes(best.params, config))

    def load(self, run_dir: Path) -> tuple[RunnerState, dict, BestKeeper]:
        """One seed's checkpoint; ValueError when it is unreadable or was trained with another
        config than this run's (`check_resume`)."""
        raw = read_checkpoint(run_dir)
        check_resume(run_dir, self.config, raw)
        template = jax.eval_shape(self.functions.init, jax.random.key(0), self.env_params)
        try:
            state = serialization.from_state_dict(template, raw["state"])
            host = json.loads(raw["host"])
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
        return jax.device_get(state), host, best

    # -- the host loop --------------------------------------------------------------------
    def resume(self, run_dirs: Sequence[str | Path], **kwargs) -> list[dict]:
        """Continue the runs saved in `run_dirs` (one seed each, saved at the same chunk)."""
        return self(None, resume=run_dirs, **kwargs)

    def __call__(self, seeds: Sequence[int] | None, *,
                 run_dirs: Sequence[str | Path | None] | None = None,
                 resume: Sequence[str | Path] | None = None, minutes: float | None = None,
                 max_chunks: int | None = None, show_progress: bool = True,
                 overwrite: bool = False) -> list[dict]:
        """Train `seeds` (or continue `resume`'s run directories) until `total_timesteps`,
        `minutes` of wall time, `max_chunks` chunks, every seed's patience or a Ctrl-C (which
        ends the current round of chunks, checkpoints every seed and stops with "interrupted";
        a second Ctrl-C aborts at once); one result per seed: {seed, state, best_params,
        best_accuracy, metrics, stopped, run_dir}. Each run directory is locked for the
        process (`rundir.lock_run_dir`); a new run refuses a directory that holds one unless
        `overwrite`; a resume first drops the metrics lines after its checkpoint's chunk
        (they are trained again, bit for bit), so no chunk is ever written twice."""
        c = self.config
        if minutes is not None and not (math.isfinite(minutes) and minutes > 0):
            raise ValueError(f"minutes must be a positive number (None: no limit), got "
                             f"{minutes!r}")
        if resume is not None:
            dirs = _distinct_dirs([Path(d) for d in resume])
            for d in dirs:
                lock_run_dir(d)
            loaded = [self.load(d) for d in dirs]
            if len({host["chunks"] for _, host, _ in loaded}) > 1:
                raise ValueError(f"the runs {[str(d) for d in dirs]} were saved at different "
                                 f"chunks; resume them one at a time")
            for d, (_, host, _) in zip(dirs, loaded, strict=True):
                keep_metrics_until(d / "metrics.jsonl", host["chunks"])
            states = [_distinct_buffers(s) for s, _, _ in loaded]
            hosts = [host for _, host, _ in loaded]
            bests = [best for _, _, best in loaded]
        else:
            seeds = list(seeds)
            if not seeds or len(set(seeds)) != len(seeds):
                raise ValueError(f"seeds must be distinct and at least one, got {seeds}")
            dirs = _distinct_dirs([Path(d) if d is not None else None for d in (
                run_dirs if run_dirs is not None else [None] * len(seeds))])
            if len(dirs) != len(seeds):
                raise ValueError(f"{len(seeds)} seeds but {len(dirs)} run directories")
            states = [self.init(s) for s in seeds]
            hosts = [{"seed": s, "chunks": 0, "wall_s": 0.0,
                      "next_eval": c.eval_interval_episodes} for s in seeds]
            bests = [BestKeeper(c.patience) for _ in seeds]
            for d in dirs:
                if d is not None:
                    start_run_dir(d, overwrite)
        n = len(hosts)
        deadline = time.perf_counter() + 60 * minutes if minutes is not None else math.inf
        history: list[list[dict]] = [[] for _ in range(n)]
        finished: list[str | None] = [None] * n
        per_chunk = c.chunk_iterations * c.env_steps_per_iteration
        total_chunks = math.ceil(c.total_timesteps / per_chunk)
        chunks, done_chunks, stopped = hosts[0]["chunks"], 0, "total_timesteps"
        label = "train" if n == 1 else f"train x{n} seeds"
        with Progress(total_chunks * per_chunk * n, label, unit="steps",
                      enabled=show_progress) as bar, _deferred_interrupt() as interrupted:
            bar.update(chunks * per_chunk * n)
            while chunks < total_chunks and any(f is None for f in finished):
                if interrupted.is_set():
                    stopped = "interrupted"
                    break
                if max_chunks is not None and done_chunks >= max_chunks:
                    stopped = "max_chunks"
                    break
                if time.perf_counter() >= deadline:
                    stopped = "minutes"
                    break
                chunks += 1
                done_chunks += 1
                for i in range(n):
                    if finished[i] is not None:
                        continue  # stopped by its patience: kept as it was then
                    t0 = time.perf_counter()
                    states[i], metrics = self.chunk(states[i])
                    metrics = jax.device_get(metrics)
                    hosts[i]["chunks"] += 1
                    hosts[i]["wall_s"] += time.perf_counter() - t0
                    states[i] = self._after_chunk(states[i], metrics, hosts[i], bests[i],
                                                  dirs[i], history[i], total_chunks)
                    if bests[i].should_stop:
                        finished[i] = "patience"
                    bar.update(per_chunk)
        results = []
        for i in range(n):
            reason, state, best = finished[i] or stopped, states[i], bests[i]
            if best.params is None:
                best.params = jax.device_get(state.learner.params)
            if dirs[i] is not None:
                if finished[i] is None:
                    self.save(dirs[i], state, hosts[i], best)
                _plot(dirs[i])
            results.append({"seed": hosts[i].get("seed"), "state": state,
                            "best_params": best.params, "best_accuracy": best.best,
                            "metrics": history[i], "stopped": reason, "run_dir": dirs[i]})
        return results

    def _after_chunk(self, state: RunnerState, m: dict, host: dict, best: BestKeeper,
                     run_dir: Path | None, history: list[dict],
                     total_chunks: int) -> RunnerState:
        """A seed's host work after a chunk: when due its validation (curriculum level, best
        parameters), its metrics line, then when validated the checkpoint that covers that
        line (a kill between the two leaves a line past the checkpoint, which the resume
        drops and trains again; never a checkpoint past its line); returns its state."""
        c = self.config
        record = self._record(state, m, host)
        episodes = int(state.episodes)
        validated = self._val and (episodes >= host["next_eval"]
                                   or host["chunks"] == total_chunks)
        if validated:
            while host["next_eval"] <= episodes:
                host["next_eval"] += c.eval_interval_episodes
            val = self.validate(state.learner.params)
            record["val_accuracy"] = val["accuracy"]
            record["val_per_level"] = val["per_level"]
            if "per_layout" in val:
                record["val_per_layout"] = val["per_layout"]
            chosen_on = val["accuracy"]
            if self._selection:  # the kept checkpoint is chosen on another set than `val`
                chosen_on = self.validate(state.learner.params, self._selection)["accuracy"]
                record["selection_accuracy"] = chosen_on
            record["val_best"] = best.update(chosen_on, state.learner.params)
            if c.curriculum_mode in ("validation", "both"):
                level = int(state.level)
                acc = val["per_level"].get(level, val["accuracy"])
                state = state.replace(level=jnp.int32(advance_on_validation(
                    level, acc, self.curriculum)))
        history.append(record)
        if run_dir is not None:
            _append_metrics(run_dir, record)
            if validated:
                self.save(run_dir, state, host, best)
        return state

    def _record(self, state: RunnerState, m: dict, host: dict) -> dict:
        n = max(int(m["n_updates"]), 1)
        eps_lv, succ_lv = np.asarray(m["level_episodes"]), np.asarray(m["level_successes"])
        finished = int(eps_lv.sum())
        return {"chunk": host["chunks"], "env_steps": int(state.env_steps),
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
                "wall_s": round(host["wall_s"], 3)}


def _append_metrics(run_dir: Path, record: dict) -> None:
    """Append one chunk's metrics line to `run_dir/metrics.jsonl`."""
    with open(run_dir / "metrics.jsonl", "a") as f:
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
    from wayfinder_jax.layouts import map_sha256, reference_of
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
        plot_curve(run_dir / "metrics.jsonl", run_dir / "learning_curve.png")
    except ValueError:
        pass  # no rows yet


