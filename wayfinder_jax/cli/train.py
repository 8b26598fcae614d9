"""`wayfinder train`: the low-level DQN policy (evaluation: `cli.eval`). Parse, call
`experiments.training.run_training`, print."""

from __future__ import annotations

import argparse
import json
import textwrap

from wayfinder_jax.cli.arg_types import positive_float, positive_int, seed_value
from wayfinder_jax.experiments.training import (
    DEFAULT_MAP,
    DEFAULT_PRESET,
    PRESETS,
    PROFILES,
    TrainReporter,
)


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
    p.add_argument("--map", help=f"map to train on (default {DEFAULT_MAP})")
    p.add_argument("--preset", choices=PRESETS,
                   help=f"sensor preset (default {DEFAULT_PRESET})")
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
    p.add_argument("--profile", choices=PROFILES,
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


class PrintingReporter(TrainReporter):
    """Prints each seed's end: where it stopped, its best validation accuracy and files."""

    def seed_done(self, result) -> None:
        from wayfinder_jax.agent.checkpoint import CURVE_FILE, METRICS_FILE, POLICY_FILE

        state = result.state
        print(f"seed {result.seed}: stopped ({result.stopped}) at "
              f"{int(state.env_steps):,} env steps, {int(state.learner.step):,} updates; "
              f"best validation accuracy {result.best_accuracy:.3f}; run directory "
              f"{result.run_dir} ({POLICY_FILE}, {METRICS_FILE}, {CURVE_FILE})")


def _train(args) -> int:
    from wayfinder_jax.experiments.training import TrainOptions, run_training

    result = run_training(TrainOptions.from_args(args), PrintingReporter())
    if result.interrupted:
        print(f"interrupted: every seed is checkpointed; continue with "
              f"`{result.resume_command}`")
        return 130
    return 0
