"""`wayfinder demo`: WayFinder end to end on a crop of `neighborhood`, no LLM server needed.

Builds (or loads) the `cpu` grid cache of a 100 x 100 m crop, labels a fixed set of test
paths in it (the test split's rule, seed 0), flies them all with the shipped low-level
policy alone and with WayFinder + `PlannerClient` (the classical stand-in for the MLLM,
answering in the MLLM's format from the ray-traced map), and prints the accuracy and
recovery table, every rate with its goal-clustered 95% interval. It is an ordinary `wayfinder eval`
run (`experiment.run_eval`) on the demo's path set, so its directory holds what any run's
does (`closedloop.eval_dir`): `summary.json`, `episodes.jsonl`, the tables, the
trajectories with their triggers and waypoints and a state map exactly as a model would
receive it (`figures/`), plus depth images.
"""

from __future__ import annotations

from pathlib import Path

DEMO_REGION = (-120, -40, -21, 59)  # a 100 x 100 m crop with cul-de-sacs and fenced yards
LIVE_HINT = ("Point the same run at a live model: `ollama pull gemma3:27b`, then\n"
             "  wayfinder eval --map neighborhood --high-level ollama --model gemma3:27b "
             "--limit 100\n"
             "(or --high-level openai --url http://HOST:8000 for vLLM); see README.")


def run_demo(out: Path, region=DEMO_REGION, per_level: int = 8, seed: int = 0,
             max_level: int = 16, policy_path: Path | None = None,
             show_progress: bool = True):
    """Run the demo into the run directory `out` and return its `experiment.RunResult`
    (the run's `summary.json`, `episodes.jsonl`, tables and figures, plus the demo's path
    set `paths.npz` and `depth_examples.png`)."""
    import numpy as np

    from wayfinder_jax.base.rundir import usable_run_dir
    from wayfinder_jax.experiments.eval_options import EvalOptions
    from wayfinder_jax.experiments.evaluation import run_eval
    from wayfinder_jax.paths.generate import make_paths
    from wayfinder_jax.world.grid import Region
    from wayfinder_jax.world.maps import load_map
    from wayfinder_jax.world.topview import depth_strip

    usable_run_dir(out)
    paths_file = out / "paths.npz"
    records = make_paths(load_map("neighborhood"), "test", per_level,
                         levels=range(2, max_level + 1), seed=seed, region=Region(*region),
                         show_progress=False)
    records.save(paths_file)
    options = EvalOptions(maps=("neighborhood",), high_level="planner", paths=str(paths_file),
                          policies=(str(policy_path),) if policy_path else (), out=str(out),
                          quiet=not show_progress)
    options.check()
    result = run_eval(options)
    split = result.maps["neighborhood"].split
    grid = split.grid
    sample = [int(s) for s in grid.states_of(records.start_x, records.start_y,
                                             records.start_heading)[::max(1, len(records)
                                                                          // 6)][:6]]
    depth_strip(np.stack([np.asarray(grid.depth[s]) for s in sample])).save(
        out / "depth_examples.png")
    return result
