"""The `wayfinder` command. Each area registers its subcommands here."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wayfinder", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    from wayfinder_jax import demo
    from wayfinder_jax.agent import cli_agent
    from wayfinder_jax.closedloop import cli_eval, cli_show
    from wayfinder_jax.highlevel import llm_cli
    from wayfinder_jax.world import cli_world

    demo.register(sub)
    cli_agent.register(sub)
    cli_eval.register(sub)
    cli_eval.register_tables(sub)
    cli_eval.register_ablations(sub)
    cli_world.register(sub)
    llm_cli.register(sub)
    cli_show.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)  # --help ends here, before JAX is set up
    from wayfinder_jax.devices import use_all_cpu_cores

    use_all_cpu_cores()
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


if __name__ == "__main__":
    sys.exit(main())
