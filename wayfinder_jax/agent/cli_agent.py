"""`wayfinder train`: the low-level DQN policy (evaluation lives in `closedloop.cli_eval`)."""

from __future__ import annotations

import json
from pathlib import Path

from wayfinder_jax.cli_types import non_negative_int, positive_float


def register(sub) -> None:
    p = sub.add_parser("train", help="train the low-level DQN policy (fused JAX loop)")
    p.add_argument("--map", default="neighborhood", help="map to train on")
    p.add_argument("--preset", default="cpu", choices=["cpu", "paper"])
    p.add_argument("--minutes", type=positive_float,
                   help="stop (and checkpoint) after this wall time (default: no limit)")
    p.add_argument("--resume", metavar="DIR", help="continue the run saved in DIR")
    p.add_argument("--out", metavar="DIR", help="run directory (default runs/<map>-seed<S>)")
    p.add_argument("--region", nargs=4, type=int, metavar=("X0", "Y0", "X1", "Y1"),
                   help="train inside this world box only (a smaller cache)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--profile", choices=["released", "cpu-hour"], default="released",
                   help="released: the SB3 defaults; cpu-hour: the one-hour CPU config "
                        "(docs/policy.md and docs/fidelity.md)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a TrainConfig field (JSON value), e.g. --set num_envs=16; "
                        "with --resume only total_timesteps may change")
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


def _train(args) -> int:
    import jax

    from wayfinder_jax.agent.train import CPU_HOUR, TrainConfig, check_resume, make_train
    from wayfinder_jax.world.maps import path_slug

    if args.resume:
        run_dir = Path(args.resume)
        try:
            stored = json.loads((run_dir / "config.json").read_text())
        except (OSError, ValueError) as err:
            raise ValueError(f"--resume {run_dir}: config.json is missing or not JSON "
                             f"({err})") from err
        if not isinstance(stored, dict):
            raise ValueError(f"--resume {run_dir}: config.json holds a "
                             f"{type(stored).__name__}, not a TrainConfig object")
        config = TrainConfig.from_json({**stored, **parse_overrides(args.set)},
                                       f"{run_dir}/config.json")
        check_resume(run_dir, config)  # before any cache is loaded or built
    else:
        fields = {"map": args.map, "preset": args.preset,
                  "region": tuple(args.region) if args.region else None,
                  **(CPU_HOUR if args.profile == "cpu-hour" else {}),
                  **parse_overrides(args.set)}
        config = TrainConfig.from_json(fields)
        run_dir = Path(args.out or f"runs/{path_slug(Path(config.map).stem)}-seed{args.seed}")
    train = make_train(config)
    result = train(jax.random.key(args.seed), run_dir=None if args.resume else run_dir,
                   resume=args.resume, minutes=args.minutes, show_progress=not args.quiet)
    last = result["metrics"][-1] if result["metrics"] else {}
    print(f"stopped ({result['stopped']}) at {last.get('env_steps', 0):,} env steps, "
          f"{last.get('updates', 0):,} updates; best validation accuracy "
          f"{result['best_accuracy']:.3f}; run directory {run_dir} (policy.msgpack, "
          f"metrics.jsonl, learning_curve.png)")
    return 0
