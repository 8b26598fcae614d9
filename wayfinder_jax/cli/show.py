"""`wayfinder show RUN EPISODE [--query K]`: draw one closed-loop episode of a run.

    wayfinder show runs/mini 3               # runs/mini/episode_3.png
    wayfinder show runs/mini/episodes.jsonl --query 0 --out figs -- "-10,12,0->0,6"

Writes `episode_<index>.png` (the episode over the map's top view, triggers labelled with
their steps) and, with `--query K`, `episode_<index>_query<K>.png`: the state map the
model was sent with the K-th query (0-based), rebuilt exactly from the record. A path key
that starts with "-" goes after "--" (argparse would read it as an option).
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path


def episodes_file(run: str | Path) -> Path:
    """The JSONL of a run: `RUN/episodes.jsonl`, or `RUN` itself when it is a file."""
    from wayfinder_jax.closedloop.eval_dir import EPISODES_FILE

    file = Path(run)
    if file.is_dir():
        file = file / EPISODES_FILE
    if not file.is_file():
        raise ValueError(f"no episode records at {file} (pass a run directory holding "
                         f"{EPISODES_FILE}, or a .jsonl file)")
    return file


def find_episode(records: list, episode: str):
    """The `EpisodeRecord` whose `index` (an integer) or `path` key (anything else) matches;
    ValueError when none does or several maps' records do."""
    if re.fullmatch(r"-?\d+", episode.strip()):
        found = [r for r in records if r.index == int(episode)]
    else:
        found = [r for r in records if r.path == episode.strip()]
    if len({r.map for r in found}) > 1:
        raise ValueError(f"episode {episode!r} is in several maps' records "
                         f"({sorted(r.map for r in found)}); pass --map")
    if not found:
        indices = sorted(r.index for r in records)
        span = f"indices {indices[0]}..{indices[-1]}" if indices else "no indices"
        raise ValueError(f"episode {episode!r} is not in the records ({len(records)} records, "
                         f"{span}; give an index or a path key 'sx,sy,heading->gx,gy')")
    return found[0]


def summary_line(record) -> str:
    """One line: outcome, steps, queries and their decisions."""
    from wayfinder_jax.closedloop.records import DECISIONS

    counts = Counter(q.decision for q in record.queries)
    decisions = ", ".join(f"{counts[d]} {d}" for d in DECISIONS if counts[d])
    triggers = sum(kind == "trigger" for _, kind in record.events)
    return (f"episode {record.index} {record.path} (optimal {record.optimal}): "
            f"{'success' if record.success else 'failure'} in {record.steps} steps, "
            f"{triggers} triggers, {len(record.queries)} queries"
            + (f" ({decisions})" if decisions else ""))


def main(args) -> int:
    from wayfinder_jax.closedloop.eval_dir import load_episodes
    from wayfinder_jax.closedloop.figures import episode_figure, query_image
    from wayfinder_jax.world.grid import load_grid
    from wayfinder_jax.world.maps import load_map

    file = episodes_file(args.run_path)
    records = load_episodes(file)
    if args.map is not None:
        records = [r for r in records if r.map in (args.map, Path(args.map).stem)]
    record = find_episode(records, args.episode)
    world = load_map(args.map or record.map)
    grid = load_grid(world, args.preset, region=record.region)
    figure = episode_figure(grid, world, record)
    query_png = None if args.query is None else query_image(grid, world, record, args.query)
    out = Path(args.out) if args.out is not None else file.parent
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory")
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"episode_{record.index}"
    figure.save(f"{stem}.png")
    print(f"wrote {stem}.png")
    if query_png is not None:
        Path(f"{stem}_query{args.query}.png").write_bytes(query_png)
        print(f"wrote {stem}_query{args.query}.png")
    print(summary_line(record))
    return 0


def register(sub) -> None:
    p = sub.add_parser("show", help="draw one closed-loop episode (and a query's state map)")
    p.add_argument("run_path", metavar="RUN",
                   help="run directory holding episodes.jsonl, or a .jsonl file")
    p.add_argument("episode", metavar="EPISODE",
                   help="record index, or path key 'sx,sy,heading->gx,gy' (after -- when "
                        "it starts with -)")
    p.add_argument("--query", type=int, metavar="K", default=None,
                   help="also write the state map sent with the K-th query (0-based)")
    p.add_argument("--out", default=None, help="output directory (default: the run's)")
    p.add_argument("--preset", default="cpu", help="grid preset the run used (default: cpu)")
    p.add_argument("--map", default=None,
                   help="map name or .npz path (default: the record's map field)")
    p.set_defaults(run=main)
