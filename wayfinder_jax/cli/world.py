"""`wayfinder maps` (`--stats`: difficulty figures), `wayfinder cache build | verify`,
`wayfinder paths`."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("maps", help="list the reference maps (or regenerate them, or print "
                                    "their difficulty figures)")
    p.add_argument("--json", action="store_true",
                   help="print the manifest (with --stats: the figures) as JSON")
    p.add_argument("--generate", action="store_true",
                   help="regenerate reference_maps/*.npz, manifest.json and docs/maps/*.png")
    p.add_argument("--stats", action="store_true",
                   help="policy-free difficulty figures per map: free fraction, dead-end "
                        "share, clearance, free run, route / Manhattan, greedy success")
    p.add_argument("--map", action="append",
                   help="with --stats: a reference map name or a .npz (repeatable; default: "
                        "every reference map)")
    p.add_argument("--paths", help="with --stats: a path-set .npz for the path figures of "
                                   "the one --map (default: a reference map's test set)")
    p.set_defaults(run=_maps)

    p = sub.add_parser("cache", help="build or inspect grid caches (depth images + transitions)")
    cache_sub = p.add_subparsers(dest="cache_command", required=True)
    b = cache_sub.add_parser("build", help="render every free (cell, heading) state once")
    b.add_argument("--map", required=True, help="reference map name or path of a .npz")
    b.add_argument("--preset", default="cpu", choices=["cpu", "paper"])
    b.add_argument("--region", nargs=4, type=int, metavar=("X0", "Y0", "X1", "Y1"),
                   help="build only the states inside this world box (inclusive)")
    b.set_defaults(run=_cache_build)
    v = cache_sub.add_parser("verify", help="recompute every cache file's CRC-32 against the "
                                            "one recorded at its build (a load checks only "
                                            "sizes and times)")
    v.add_argument("--map", help="only the caches of this reference map or .npz (default: "
                                 "every cache in the cache directory)")
    v.set_defaults(run=_cache_verify)

    p = sub.add_parser("paths", help="optimal-path sets: summarize committed ones or make new")
    p.add_argument("--map", help="map name or .npz (default: neighborhood; with "
                                 "--write-reference: every map with committed sets)")
    p.add_argument("--split", choices=["train", "val", "test", "all", "val_cross"],
                   help="make a new set of this split (default: summarize committed sets)")
    p.add_argument("--per-level", type=int, default=74, help="paths per difficulty level")
    p.add_argument("--per-goal-level", type=int, default=4,
                   help="starts one goal contributes per level")
    p.add_argument("--max-per-goal", type=int,
                   help="paths one goal contributes in all (the committed test layout: 5)")
    p.add_argument("--land-only", action="store_true",
                   help="goals and starts on land or shore only (not over open water)")
    p.add_argument("--levels", nargs=2, type=int, default=(2, 16), metavar=("MIN", "MAX"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="write the new set here (.npz); default: the cache dir")
    p.add_argument("--write-reference", action="store_true",
                   help="regenerate the committed sets in reference_maps/paths/")
    p.set_defaults(run=_paths)


def _map_stats(args) -> int:
    from wayfinder_jax.experiments.map_difficulty import map_stats, stats_table
    from wayfinder_jax.world.maps import reference_names

    names = args.map or reference_names()
    if args.paths and len(names) != 1:
        raise ValueError("--paths names one path set; give a single --map with it")
    paths = None
    if args.paths:
        from wayfinder_jax.paths.records import PathRecords

        paths = PathRecords.load(args.paths)
    rows = []
    for name in names:
        rows.append(map_stats(name, paths))
        if args.json:
            print(json.dumps(rows[-1]), flush=True)
    if not args.json:
        print(stats_table(rows))
        print("dead-end: share of free cells closed within 20 m in >= 3 of 4 axis directions; "
              "clear: distance to the nearest blocking cell; run: free cells ahead per "
              "(cell, heading); route/manh: shortest 4-connected route over Manhattan "
              "distance; greedy: greedy low level, 8 x optimal steps")
    return 0


def _maps(args) -> int:
    from wayfinder_jax.world.maps import MANIFEST, REFERENCE_DIR

    if args.stats and args.generate:
        raise ValueError("--stats and --generate do not go together; run them one at a time")
    if (args.map or args.paths) and not args.stats:
        raise ValueError("--map and --paths go with --stats")
    if args.stats:
        return _map_stats(args)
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


def _cache_verify(args) -> int:
    from wayfinder_jax.base.cachedir import cache_dir
    from wayfinder_jax.base.progress import Progress
    from wayfinder_jax.world.grid import cache_bytes, grid_caches, verify_cache
    from wayfinder_jax.world.maps import load_map

    caches = grid_caches(cache_dir() / "grids")
    if args.map:
        sha = load_map(args.map).sha256()
        caches = [c for c in caches if _meta_field(c, "map_sha256") == sha]
    if not caches:
        print(f"no grid caches{f' of {args.map}' if args.map else ''} in "
              f"{cache_dir() / 'grids'}")
        return 0
    bad, read = [], [0]  # read: bytes not yet on the bar, which counts whole MiB
    total = -(-sum(map(cache_bytes, caches)) >> 20)  # rounded up
    with Progress(total, "verify grid caches", unit="MiB") as bar:
        def advance(n: int) -> None:
            read[0] += n
            bar.update(read[0] >> 20)
            read[0] &= (1 << 20) - 1

        for cache in caches:
            bad += verify_cache(cache, advance)
        bar.update(total)  # the last part of a MiB
    if bad:
        raise ValueError(f"{len(bad)} grid cache file(s) failed the full check: "
                         f"{'; '.join(bad)}; the next command that loads a bad cache rebuilds it")
    print(f"{len(caches)} grid cache(s) intact (every file's CRC-32 as recorded at its build)")
    return 0


def _meta_field(cache, key: str):
    """A field of a grid cache's meta.json; None when it is unreadable."""
    try:
        return json.loads((cache / "meta.json").read_text()).get(key)
    except (OSError, ValueError, AttributeError):
        return None


def _paths(args) -> int:
    from pathlib import Path

    from wayfinder_jax.base.cachedir import cache_dir
    from wayfinder_jax.paths.committed import PATHS_DIR, write_committed_sets
    from wayfinder_jax.paths.generate import make_paths
    from wayfinder_jax.paths.records import PathRecords
    from wayfinder_jax.world.maps import path_slug

    if args.write_reference:
        for f in write_committed_sets(None if args.map is None else [args.map]):
            print(f"wrote {f}")
        return 0
    args.map = args.map or "neighborhood"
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
    if not 1 <= lo <= hi:
        raise ValueError(f"--levels {lo} {hi}: need 1 <= MIN <= MAX")
    records = make_paths(args.map, args.split, args.per_level, levels=range(lo, hi + 1),
                         seed=args.seed, per_goal_level=args.per_goal_level,
                         max_per_goal=args.max_per_goal, land_only=args.land_only)
    out = Path(args.out) if args.out else (
        cache_dir() / "paths" / f"{path_slug(records.meta['map'])}-"
                                f"{records.meta['map_sha256'][:12]}-{args.split}-seed{args.seed}.npz")
    out.parent.mkdir(parents=True, exist_ok=True)
    records.save(out)
    print(f"{len(records)} {args.split} paths on {records.meta['map']} -> {out}  "
          f"buckets {records.bucket_counts()}")
    return 0
