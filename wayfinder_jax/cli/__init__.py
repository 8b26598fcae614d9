"""The `wayfinder` command: one module per area (`cli/<area>.py`), each with `register(sub)`
adding its subcommands; a subcommand parses, calls the library and prints, nothing more."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wayfinder", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    from wayfinder_jax.cli import demo, llm, report, results, show, train, world
    from wayfinder_jax.cli import eval as evaluate
    from wayfinder_jax.cli.arg_types import positive_int

    for area in (demo, train, evaluate, world, llm, show, report, results):
        area.register(sub)
    for command in sub.choices.values():
        command.add_argument("--devices", type=positive_int, default=None, metavar="N",
                             help="CPU devices to split batched work over (default: one "
                                  "per core; GPUs are used as they are)")
    for name in ("train", "eval"):
        add_process_arguments(sub.choices[name])
    return parser


def add_process_arguments(command: argparse.ArgumentParser) -> None:
    """`--coordinator`, `--num-processes`, `--process-id`: this command as one of several
    `jax.distributed` processes (docs/scaling.md); unset, the `JAX_*` variables or a SLURM
    allocation are read, and with none of them it is one process."""
    from wayfinder_jax.cli.arg_types import non_negative_int, positive_int

    group = command.add_argument_group("several processes (jax.distributed)")
    group.add_argument("--coordinator", metavar="HOST:PORT",
                       help="the address process 0 listens on ($JAX_COORDINATOR_ADDRESS)")
    group.add_argument("--num-processes", type=positive_int, metavar="N",
                       help="how many processes take part ($JAX_NUM_PROCESSES)")
    group.add_argument("--process-id", type=non_negative_int, metavar="I",
                       help="this process's index, 0..N-1 ($JAX_PROCESS_ID)")


def join_processes(args) -> None:
    """Start `jax.distributed` when the command line or the environment says so."""
    from wayfinder_jax.base.distributed import ProcessSettings, initialize

    if hasattr(args, "coordinator"):
        initialize(ProcessSettings.from_environment(args.coordinator, args.num_processes,
                                                    args.process_id))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)  # --help ends here, before JAX is set up
    from wayfinder_jax.base.cachedir import use_compilation_cache
    from wayfinder_jax.base.devices import use_cpu_devices

    use_cpu_devices(args.devices)
    try:
        join_processes(args)
        use_compilation_cache()
    except ValueError as err:  # an unusable cache directory: said where it is first needed
        print(f"wayfinder: compiled programs are not kept ({err})", file=sys.stderr)
    try:
        return int(args.run(args) or 0)
    except ValueError as err:
        print(f"wayfinder: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nwayfinder: interrupted; what was already written is kept (an eval run keeps "
              "every finished episode: rerun the same command to go on; a training run "
              "continues from its last checkpoint with `wayfinder train --resume DIR`)",
              file=sys.stderr)
        return 130

