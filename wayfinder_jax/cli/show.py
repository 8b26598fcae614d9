"""`wayfinder show RUN EPISODE [--query K]`: draw one closed-loop episode of a run.

    wayfinder show runs/mini 3               # runs/mini/episode_3.png
    wayfinder show runs/mini/episodes.jsonl --query 0 --out figs -- "-10,12,0->0,6"

Writes `episode_<index>.png` (the episode over the map's top view, triggers labelled with
their steps) and, with `--query K`, `episode_<index>_query<K>.png`: the state map the
model was sent with the K-th query (0-based), rebuilt exactly from the record. A path key
that starts with "-" goes after "--" (argparse would read it as an option).
"""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path

EPISODES_FILE = "episodes.jsonl"
DECISIONS = ("accepted", "rejected", "parse_error", "client_error")


def episodes_file(run: str | Path) -> Path:
    """The JSONL of a run: `RUN/episodes.jsonl`, or `RUN` itself when it is a file."""
    path = Path(run)
    if path.is_dir():
        path = path / EPISODES_FILE
    if not path.is_file():
        raise ValueError(f"no episode records at {path} (pass a run directory holding "
                         f"{EPISODES_FILE}, or a .jsonl file)")
    return path


SHOW_FIELDS = ("index", "path", "optimal", "success", "steps", "region", "trajectory",
               "events", "waypoints", "queries", "observed", "ablation")
"""What an episode record needs to be drawn (the driver writes all of them)."""


def read_records(path: Path) -> list[dict]:
    """Every record of a JSONL file (blank lines skipped); ValueError naming a line that is
    not a JSON object."""
    records = []
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        if line.strip():
            try:
                record = json.loads(line)
            except json.JSONDecodeError as err:
                raise ValueError(f"{path}:{number} is not JSON ({err})") from None
            if not isinstance(record, dict):
                raise ValueError(f"{path}:{number} is not an episode record (a JSON object)")
            records.append(record)
    return records


def find_episode(records: list[dict], episode: str) -> dict:
    """The first record whose `index` (an integer) or `path` key (anything else) matches."""
    if re.fullmatch(r"-?\d+", episode.strip()):
        found = [r for r in records if r.get("index") == int(episode)]
    else:
        found = [r for r in records if r.get("path") == episode.strip()]
    if len({r.get("map") for r in found}) > 1:
        raise ValueError(f"episode {episode!r} is in several maps' records "
                         f"({sorted(str(r.get('map')) for r in found)}); pass --map")
    if not found:
        indices = sorted(r["index"] for r in records if "index" in r)
        span = f"indices {indices[0]}..{indices[-1]}" if indices else "no indices"
        raise ValueError(f"episode {episode!r} is not in the records ({len(records)} records, "
                         f"{span}; give an index or a path key 'sx,sy,heading->gx,gy')")
    return found[0]


def summary_line(record: dict) -> str:
    """One line: outcome, steps, queries and their decisions."""
    counts = Counter(q["decision"] for q in record["queries"])
    decisions = ", ".join(f"{counts[d]} {d}" for d in DECISIONS if counts[d])
    triggers = sum(kind == "trigger" for _, kind in record["events"])
    return (f"episode {record['index']} {record['path']} (optimal {record['optimal']}): "
            f"{'success' if record['success'] else 'failure'} in {record['steps']} steps, "
            f"{triggers} triggers, {len(record['queries'])} queries"
            + (f" ({decisions})" if decisions else ""))


def main(args) -> int:
    from wayfinder_jax.closedloop.figures import episode_figure, query_image
    from wayfinder_jax.world.grid import load_grid
    from wayfinder_jax.world.maps import load_map

    path = episodes_file(args.run_path)
    records = read_records(path)
    if args.map is not None and any("map" in r for r in records):
        records = [r for r in records if r.get("map") in (args.map, Path(args.map).stem)]
    record = find_episode(records, args.episode)
    missing = [k for k in SHOW_FIELDS if k not in record]
    if missing:
        raise ValueError(f"episode {args.episode!r} in {path} lacks {', '.join(missing)}; "
                         f"it was not written by `wayfinder eval` (or was edited)")
    name = args.map or record.get("map")
    if name is None:
        raise ValueError(f"episode {record['index']} names no map; pass --map")
    world = load_map(name)
    grid = load_grid(world, args.preset, region=record["region"])
    figure = episode_figure(grid, world, record)
    query_png = None if args.query is None else query_image(grid, world, record, args.query)
    out = Path(args.out) if args.out is not None else path.parent
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory")
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"episode_{record['index']}"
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
                   help=f"run directory holding {EPISODES_FILE}, or a .jsonl file")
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
