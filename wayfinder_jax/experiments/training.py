"""A training run, start to end: what `wayfinder train` runs (its evaluation counterpart is
`experiments.evaluation.run_eval`). The CLI parses, calls `run_training` and prints.

    small = {"num_envs": 4, "chunk_iterations": 8, "total_timesteps": 384, "max_level": 6,
             "train_paths_per_level": 8, "val_paths_per_level": 3, "buffer_size": 256,
             "learning_starts": 20, "target_update_interval": 64, "batch_size": 8,
             "burn_in_episodes": 4, "episodes_per_level": 4, "eval_interval_episodes": 6}
    options = TrainOptions(map="mini", seeds=(0, 1), out="runs/mini", overrides=small)
    result = run_training(options)            # runs/mini/seed0 and seed1, 3 chunks each
    again = run_training(TrainOptions(resume=("runs/mini",)))   # finished: stays so

`TrainOptions` is one command, checked when it is made (before any work); `run_training`
resolves it to a config and run directories, refuses what a run may not do there
(`agent.checkpoint.check_new_run_dir`, `check_resume`: before any cache is loaded or
built), trains (`experiments.runner.TrainingRun`) and returns a `TrainResult`. A `TrainReporter`
hears of the run as it starts and of each seed as it ends (the CLI prints; the default is
silent).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from wayfinder_jax.base.values import POSITIVE_FLOAT, POSITIVE_INT, SEED

if TYPE_CHECKING:  # the runner imports JAX; `wayfinder --help` reads this module's defaults
    from wayfinder_jax.agent.train_config import TrainConfig
    from wayfinder_jax.experiments.runner import SeedResult

DEFAULT_MAP = "neighborhood"
DEFAULT_PRESET = "cpu"
DEFAULT_SEEDS = (0,)
PRESETS = ("cpu", "paper")
PROFILES = ("released", "cpu-hour")
"""released: the SB3 defaults; cpu-hour: the one-hour CPU config (`train_config.CPU_HOUR`)."""
NEW_RUN_OPTIONS = ("map", "preset", "out", "region", "seeds", "profile", "layouts",
                   "overwrite")
"""Options of a new run: a resume continues its checkpoint's run, and refuses them."""


@dataclass(frozen=True)
class TrainOptions:
    """One training command (`wayfinder train --help` for each option). A new run's
    options left out are None (their defaults above), so one given beside `resume` (which
    would ignore it) is refused even at its default value. `overrides`: TrainConfig fields
    (`--set FIELD=VALUE`); with `resume` only `total_timesteps`."""

    resume: tuple[str, ...] = ()
    map: str | None = None
    preset: str | None = None
    out: str | None = None
    region: tuple[int, int, int, int] | None = None
    seeds: tuple[int, ...] | None = None
    profile: str | None = None
    layouts: int | None = None
    overrides: Mapping[str, object] = field(default_factory=dict)
    minutes: float | None = None
    overwrite: bool = False
    quiet: bool = False

    def __post_init__(self):
        self.check()

    @classmethod
    def from_args(cls, args) -> TrainOptions:
        """The options of a parsed `wayfinder train` command line; ValueError (one line)."""
        return cls(resume=tuple(args.resume or ()), map=args.map, preset=args.preset,
                   out=args.out, region=tuple(args.region) if args.region else None,
                   seeds=tuple(args.seeds) if args.seeds else None, profile=args.profile,
                   layouts=args.layouts, overrides=parse_overrides(args.set),
                   minutes=args.minutes, overwrite=args.overwrite, quiet=args.quiet)

    def check(self) -> None:
        """ValueError for a value out of range or an option a resume would ignore."""
        if self.resume:
            for name in NEW_RUN_OPTIONS:
                if getattr(self, name) not in (None, False):
                    raise ValueError(f"--resume ignores --{name}: a resume continues each run "
                                     f"as its checkpoint holds it (its map, preset, seed and "
                                     f"directory); drop --{name}, or start a new run without "
                                     f"--resume")
        for flag, value, bounds in (("--minutes", self.minutes, POSITIVE_FLOAT),
                                    ("--layouts", self.layouts, POSITIVE_INT)):
            if value is not None:
                _checked(flag, value, bounds)
        for seed in self.seeds or ():
            _checked("--seeds", seed, SEED)
        if self.seeds is not None and (not self.seeds or len(set(self.seeds)) != len(
                self.seeds)):
            raise ValueError(f"--seeds must be distinct and at least one, got "
                             f"{list(self.seeds)}")
        for flag, value, choices in (("--preset", self.preset, PRESETS),
                                     ("--profile", self.profile, PROFILES)):
            if value is not None and value not in choices:
                raise ValueError(f"{flag} {value}: choose one of {', '.join(choices)}")
        if self.region is not None and len(self.region) != 4:
            raise ValueError(f"--region takes X0 Y0 X1 Y1, got {self.region}")


def _checked(flag: str, value, bounds) -> None:
    try:
        bounds.check(value)
    except ValueError as err:
        raise ValueError(f"{flag}: {err}") from None


class TrainReporter:
    """Hears of a training run's stages as they happen; each method does nothing here."""

    def run_started(self, config: TrainConfig, run_dirs: list[Path],
                    resumed: bool) -> None: ...

    def seed_done(self, result: SeedResult) -> None: ...


@dataclass(frozen=True)
class TrainResult:
    """A training command's result: the config trained, one `runner.SeedResult` per seed."""

    config: TrainConfig
    seeds: list[SeedResult]

    @property
    def interrupted(self) -> bool:
        """Whether a Ctrl-C stopped it (every seed is checkpointed)."""
        return any(r.stopped == "interrupted" for r in self.seeds)

    @property
    def resume_command(self) -> str:
        """The command that continues every seed's run directory."""
        return "wayfinder train --resume " + " ".join(str(r.run_dir) for r in self.seeds)


def run_training(options: TrainOptions, reporter: TrainReporter | None = None) -> TrainResult:
    """Train as `options` say (a new run, or `options.resume`'s runs continued); see the
    module docstring."""
    from wayfinder_jax.experiments.runner import TrainingRun

    reporter = reporter or TrainReporter()
    if options.resume:
        config, dirs = resume_plan(options)
        seeds = None
    else:
        config, seeds, dirs = new_run_plan(options)
    seeds, dirs = this_process_share(seeds, dirs)
    reporter.run_started(config, dirs, resumed=seeds is None)
    run = TrainingRun(config, show_progress=not options.quiet)
    common = {"minutes": options.minutes, "show_progress": not options.quiet}
    results = (run.resume(dirs, **common) if seeds is None else
               run(list(seeds), run_dirs=dirs, overwrite=options.overwrite, **common))
    for result in results:
        reporter.seed_done(result)
    return TrainResult(config, results)


def this_process_share(seeds: tuple[int, ...] | None,
                       dirs: list[Path]) -> tuple[tuple[int, ...] | None, list[Path]]:
    """The seeds (None for a resume) and run directories this process trains: all of them
    alone, its `distributed.process_block` of them as one of several `jax.distributed`
    processes, each seed's directory written by the one process that trains it. ValueError
    when there are fewer seeds than processes (a process would have nothing to do)."""
    import jax

    from wayfinder_jax.base.distributed import process_block

    count = jax.process_count()
    if count == 1:
        return seeds, dirs
    if len(dirs) < count:
        raise ValueError(f"{count} processes train whole seeds: give at least {count} "
                         f"(--seeds, or run directories to --resume), got {len(dirs)}")
    mine = process_block(len(dirs))
    return (None if seeds is None else tuple(seeds[mine])), dirs[mine]


def new_run_plan(options: TrainOptions) -> tuple[TrainConfig, tuple[int, ...], list[Path]]:
    """A new run's (config, seeds, run directories), every directory checked
    (`check_new_run_dir`); ValueError for a config or a directory that cannot be."""
    from wayfinder_jax.agent.checkpoint import check_new_run_dir
    from wayfinder_jax.agent.train_config import CPU_HOUR, TrainConfig

    map_name = options.map or DEFAULT_MAP
    config = TrainConfig.from_json({
        "map": map_name, "preset": options.preset or DEFAULT_PRESET, "region": options.region,
        **(CPU_HOUR if options.profile == "cpu-hour" else {}),
        **family_layouts(map_name, options.layouts), **options.overrides})
    seeds = options.seeds or DEFAULT_SEEDS
    dirs = default_run_dirs(config.map, seeds, options.out)
    for d in dirs:
        check_new_run_dir(d, options.overwrite)
    return config, seeds, dirs


def resume_plan(options: TrainOptions) -> tuple[TrainConfig, list[Path]]:
    """A resume's (config, run directories): their stored configs (with
    `options.overrides`), which must be one, each checkpoint checked against it
    (`check_resume`)."""
    from wayfinder_jax.agent.checkpoint import check_resume

    dirs = resume_dirs(options.resume)
    configs = [stored_config(d, options.overrides) for d in dirs]
    if any(cfg != configs[0] for cfg in configs):
        raise ValueError(f"--resume: the runs {[str(d) for d in dirs]} hold different "
                         f"configs; resume them one at a time")
    for d in dirs:
        check_resume(d, configs[0])
    return configs[0], dirs


def default_run_dirs(map_name: str, seeds: Sequence[int], out: str | None) -> list[Path]:
    """One run directory per seed: `out` (one seed) or `out/seed<S>`; without `out`
    `runs/<map>-seed<S>`."""
    from wayfinder_jax.world.maps import path_slug

    stem = path_slug(Path(map_name).stem)
    if out is not None:
        return [Path(out)] if len(seeds) == 1 else [Path(out) / f"seed{s}" for s in seeds]
    return [Path(f"runs/{stem}-seed{s}") for s in seeds]


def parse_overrides(items: Sequence[str]) -> dict:
    """`--set FIELD=VALUE` items as {field: value}: VALUE as JSON, else the text itself."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set expects FIELD=VALUE, got {item!r}")
        try:
            out[name] = json.loads(value)
        except ValueError:
            out[name] = value
    return out


def family_layouts(map_name: str, k: int | None) -> dict:
    """The `layouts` / `val_layouts` fields of `--layouts K` on `map_name` ({} for K None or
    1); ValueError when its family has fewer than K-1 training layouts."""
    from wayfinder_jax.world.maps import layout_family

    if k is None or k == 1:
        return {}
    training, validation = layout_family(map_name)
    if len(training) < k - 1:
        raise ValueError(f"--layouts {k}: {map_name!r} has {len(training)} training layouts "
                         f"in reference_maps/manifest.json ({training or 'none'}), so at "
                         f"most --layouts {len(training) + 1}; other layouts: --set "
                         f"layouts='[\"a.npz\", ...]'")
    return {"layouts": training[:k - 1], "val_layouts": validation}


def resume_dirs(given: Sequence[str]) -> list[Path]:
    """The run directories of `--resume`, canonical (`Path.resolve`) and each once: each
    given directory, or the seed* directories inside a several-seed `--out` directory."""
    from wayfinder_jax.agent.checkpoint import STATE_FILE

    dirs = []
    for d in (Path(g).resolve() for g in given):
        inside = sorted(d.glob(f"seed*/{STATE_FILE}"))
        if not (d / STATE_FILE).exists() and inside:
            dirs += [p.parent for p in inside]
        else:
            dirs.append(d)
    return list(dict.fromkeys(dirs))


def stored_config(run_dir: Path, overrides: Mapping[str, object]) -> TrainConfig:
    """The `TrainConfig` a run directory's config file holds, with `overrides`; the
    checkpoint's own when a kill came between its two first writes (`STATE_FILE`, then
    `CONFIG_FILE`: `TrainingRun.save`) and left no config file."""
    from wayfinder_jax.agent.checkpoint import CONFIG_FILE, STATE_FILE, read_checkpoint
    from wayfinder_jax.agent.train_config import TrainConfig

    source = CONFIG_FILE
    if not (run_dir / CONFIG_FILE).exists() and (run_dir / STATE_FILE).exists():
        source, stored = STATE_FILE, json.loads(read_checkpoint(run_dir)["config"])
    else:
        try:
            stored = json.loads((run_dir / CONFIG_FILE).read_text())
        except (OSError, ValueError) as err:
            raise ValueError(f"--resume {run_dir}: {CONFIG_FILE} is missing or not JSON "
                             f"({err})") from err
    if not isinstance(stored, dict):
        raise ValueError(f"--resume {run_dir}: {source} holds a "
                         f"{type(stored).__name__}, not a TrainConfig object")
    return TrainConfig.from_json({**stored, **overrides}, f"{run_dir}/{source}")
