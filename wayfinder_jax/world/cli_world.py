"""`wayfinder maps`, `wayfinder cache build`, `wayfinder paths`."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("maps", help="list the reference maps (or regenerate them)")
    p.add_argument("--json", action="store_true", help="print the manifest as JSON")
    p.add_argument("--generate", action="store_true",
                   help="regenerate reference_maps/*.npz, manifest.json and docs/maps/*.png")
    p.set_defaults(run=_maps)

    p = sub.add_parser("cache", help="build or inspect grid caches (depth images + transitions)")
    cache_sub = p.add_subparsers(dest="cache_command", required=True)
    b = cache_sub.add_parser("build", help="render every free (cell, heading) state once")
    b.add_argument("--map", required=True, help="reference map name or path of a .npz")
    b.add_argument("--preset", default="cpu", choices=["cpu", "paper"])
    b.add_argument("--region", nargs=4, type=int, metavar=("X0", "Y0", "X1", "Y1"),
                   help="build only the states inside this world box (inclusive)")
    b.set_defaults(run=_cache_build)

    p = sub.add_parser("paths", help="optimal-path sets: summarize committed ones or make new")
    p.add_argument("--map", default="neighborhood")
    p.add_argument("--split", choices=["train", "val", "test", "all"],
                   help="make a new set of this split (default: summarize committed sets)")
    p.add_argument("--per-level", type=int, default=74, help="paths per difficulty level")
    p.add_argument("--levels", nargs=2, type=int, default=(2, 16), metavar=("MIN", "MAX"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="write the new set here (.npz); default: the cache dir")
    p.add_argument("--write-reference", action="store_true",
                   help="regenerate the committed sets in reference_maps/paths/")
    p.set_defaults(run=_paths)


def _maps(args) -> int:
    from wayfinder_jax.world.maps import MANIFEST, REFERENCE_DIR

    if args.generate:
        from wayfinder_jax.world.generate import write_reference_maps

        write_reference_maps()
    manifest = REFERENCE_DIR / MANIFEST
    entries = json.loads(manifest.read_text())["maps"] if manifest.exists() else {}
    if args.json:
        print(json.dumps(entries, indent=2))
        return 0
    for name, e in sorted(entries.items()):
        print(f"{name:14s} {e['size'][0]}x{e['size'][1]} free {e['free_fraction']:.3f} "
              f"seed {e['seed']} sha256 {e['sha256'][:12]}")
    return 0


def _cache_build(args) -> int:
    from wayfinder_jax.world.grid import load_grid

    grid = load_grid(args.map, args.preset, region=args.region)
    size = grid.depth.nbytes / 2**20
    print(f"grid cache {grid.map_name}/{grid.preset.name}: {grid.num_states} states, "
          f"depth {size:,.1f} MiB at {grid.path}")
    return 0


def _paths(args) -> int:
    from pathlib import Path

    from wayfinder_jax.cachedir import cache_dir
    from wayfinder_jax.paths import PATHS_DIR, PathRecords, make_paths, write_committed_sets

    if args.write_reference:
        for f in write_committed_sets():
            print(f"wrote {f}")
        return 0
    if args.split is None:
        files = sorted(PATHS_DIR.glob(f"{args.map}-*.npz"))
        if not files:
            print(f"no committed path sets for {args.map!r} in {PATHS_DIR}")
        for f in files:
            r = PathRecords.load(f)
            print(f"{f.name:28s} {len(r):5d} paths  buckets {r.bucket_counts()}  "
                  f"levels {r.optimal.min()}-{r.optimal.max()}")
        return 0
    lo, hi = args.levels
    records = make_paths(args.map, args.split, args.per_level, levels=range(lo, hi + 1),
                         seed=args.seed)
    out = Path(args.out) if args.out else (
        cache_dir() / "paths" / f"{records.meta['map']}-{args.split}-seed{args.seed}.npz")
    out.parent.mkdir(parents=True, exist_ok=True)
    records.save(out)
    print(f"{len(records)} {args.split} paths on {records.meta['map']} -> {out}  "
          f"buckets {records.bucket_counts()}")
    return 0
