"""`wayfinder train`: the low-level DQN policy (evaluation: `cli.eval`)."""

from __future__ import annotations

import argparse
import json
import textwrap
from pathlib import Path

from wayfinder_jax.cli.arg_types import positive_float, positive_int, seed_value

DEFAULTS = {"map": "neighborhood", "preset": "cpu", "seeds": [0], "profile": "released"}
"""A new run's options left out; their parser default is None, so a `--resume` beside one
(which it would ignore) is seen even at this value."""
NEW_RUN_OPTIONS = ("map", "preset", "out", "region", "seeds", "profile", "layouts",
                   "overwrite")
"""Options of a new run: a resume continues its checkpoint's run, and refuses them."""


def fields_epilog() -> str:
    """`train --help`'s list of every TrainConfig field with its default and meaning."""
    from wayfinder_jax.agent.train_config import field_docs

    lines = textwrap.wrap("TrainConfig fields (--set FIELD=VALUE, a JSON value; defaults = "
                          "the released SB3 run, --profile cpu-hour changes some):", 88)
    for name, default, doc in field_docs():
        lines.append(f"  {name} = {json.dumps(default)}")
        lines += textwrap.wrap(doc, 88, initial_indent=" " * 6, subsequent_indent=" " * 6)
    return "\n".join(lines)


def register(sub) -> None:
    p = sub.add_parser("train", help="train the low-level DQN policy (fused JAX loop)",
                       epilog=fields_epilog(),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--map", help=f"map to train on (default {DEFAULTS['map']})")
    p.add_argument("--preset", choices=["cpu", "paper"],
                   help=f"sensor preset (default {DEFAULTS['preset']})")
    p.add_argument("--minutes", type=positive_float,
                   help="stop (and checkpoint) after this wall time (default: no limit)")
    p.add_argument("--resume", metavar="DIR", nargs="+",
                   help="continue the runs saved in these directories (one seed each, or the "
                        "--out directory of a several-seed run), as their checkpoints hold "
                        "them: with only --minutes, --quiet and --set total_timesteps=N")
    p.add_argument("--out", metavar="DIR",
                   help="run directory (default runs/<map>-seed<S>); with several seeds, "
                        "one subdirectory seed<S> per seed")
    p.add_argument("--region", nargs=4, type=int, metavar=("X0", "Y0", "X1", "Y1"),
                   help="train inside this world box only (a smaller cache)")
    p.add_argument("--seeds", "--seed", type=seed_value, nargs="+", metavar="S",
                   help="seeds to train together in one process, each bit-identical to a run "
                        "of it alone (default 0)")
    p.add_argument("--profile", choices=["released", "cpu-hour"],
                   help="released (the default): the SB3 defaults; cpu-hour: the one-hour "
                        "CPU config (docs/policy.md and docs/fidelity.md)")
    p.add_argument("--layouts", type=positive_int, metavar="K",
                   help="train on K layouts of --map's world: the map itself (its training "
                        "split) and the first K-1 training layouts of its family in "
                        "reference_maps/manifest.json, each whole; validation adds the "
                        "family's held-out validation layout (issue 29, docs/protocol.md; "
                        "about 1.7 GB of memory per whole-map cpu layout). Default 1: --map "
                        "alone")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a TrainConfig field (listed below), e.g. --set "
                        "num_envs=16; with --resume only total_timesteps may change")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run an --out directory holds (without it a directory "
                        "with a run is refused: continue it with --resume)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_train)


def parse_overrides(items: list[str]) -> dict:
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


def resume_dirs(given: list[str]) -> list[Path]:
    """The run directories of `--resume`, canonical (`Path.resolve`) and each once: each
    given directory, or the seed* directories inside a several-seed `--out` directory."""
    dirs = []
    for d in (Path(g).resolve() for g in given):
        inside = sorted(d.glob("seed*/state.msgpack"))
        if not (d / "state.msgpack").exists() and inside:
            dirs += [p.parent for p in inside]
        else:
            dirs.append(d)
    return list(dict.fromkeys(dirs))


def refuse_new_run_options(args) -> None:
    """ValueError naming the first option of a new run (`NEW_RUN_OPTIONS`) given beside
    `--resume`, which would ignore it."""
    for name in NEW_RUN_OPTIONS:
        if getattr(args, name) not in (None, False):
            raise ValueError(f"--resume ignores --{name}: a resume continues each run as its "
                             f"checkpoint holds it (its map, preset, seed and directory); "
                             f"drop --{name}, or start a new run without --resume")


def _stored_config(run_dir: Path, overrides: dict):
    from wayfinder_jax.agent.train_config import TrainConfig

    try:
        stored = json.loads((run_dir / "config.json").read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"--resume {run_dir}: config.json is missing or not JSON "
                         f"({err})") from err
    if not isinstance(stored, dict):
        raise ValueError(f"--resume {run_dir}: config.json holds a "
                         f"{type(stored).__name__}, not a TrainConfig object")
    return TrainConfig.from_json({**stored, **overrides}, f"{run_dir}/config.json")


def _train(args) -> int:
    from wayfinder_jax.agent.checkpoint import check_new_run_dir, check_resume
    from wayfinder_jax.agent.runner import TrainingRun
    from wayfinder_jax.agent.train_config import CPU_HOUR, TrainConfig
    from wayfinder_jax.world.maps import path_slug

    overrides = parse_overrides(args.set)
    if args.resume:
        refuse_new_run_options(args)
        dirs = resume_dirs(args.resume)
        configs = [_stored_config(d, overrides) for d in dirs]
        if any(cfg != configs[0] for cfg in configs):
            raise ValueError(f"--resume: the runs {[str(d) for d in dirs]} hold different "
                             f"configs; resume them one at a time")
        config = configs[0]
        for d in dirs:
            check_resume(d, config)  # before any cache is loaded or built
        run = TrainingRun(config, show_progress=not args.quiet)
        results = run.resume(dirs, minutes=args.minutes, show_progress=not args.quiet)
    else:
        map_name = args.map or DEFAULTS["map"]
        fields = {"map": map_name, "preset": args.preset or DEFAULTS["preset"],
                  "region": tuple(args.region) if args.region else None,
                  **(CPU_HOUR if args.profile == "cpu-hour" else {}),
                  **family_layouts(map_name, args.layouts), **overrides}
        config = TrainConfig.from_json(fields)
        seeds = args.seeds or DEFAULTS["seeds"]
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"--seeds must be distinct, got {seeds}")
        stem = path_slug(Path(config.map).stem)
        if len(seeds) == 1:
            dirs = [Path(args.out or f"runs/{stem}-seed{seeds[0]}")]
        else:
            dirs = [Path(args.out) / f"seed{s}" if args.out else Path(f"runs/{stem}-seed{s}")
                    for s in seeds]
        for d in dirs:  # before any cache is loaded or built
            check_new_run_dir(d, args.overwrite)
        run = TrainingRun(config, show_progress=not args.quiet)
        results = run(seeds, run_dirs=dirs, minutes=args.minutes, show_progress=not args.quiet,
                      overwrite=args.overwrite)
    for result in results:
        state = result["state"]
        print(f"seed {result['seed']}: stopped ({result['stopped']}) at "
              f"{int(state.env_steps):,} env steps, {int(state.learner.step):,} updates; "
              f"best validation accuracy {result['best_accuracy']:.3f}; run directory "
              f"{result['run_dir']} (policy.msgpack, metrics.jsonl, learning_curve.png)")
    if any(r["stopped"] == "interrupted" for r in results):
        dirs = " ".join(str(r["run_dir"]) for r in results)
        print(f"interrupted: every seed is checkpointed; continue with `wayfinder train "
              f"--resume {dirs}`")
        return 130
    return 0
