"""`wayfinder report RUN`: a static HTML report of an eval run directory, opened from disk.

    index = write_report("runs/mini")          # runs/mini/report/index.html
    print(report_size(index.parent))           # bytes on disk

The report is a folder: `index.html`, `report.js` and `report.css` (package data, copied
verbatim) and `data/`: `index.js` (the run's header, tables and each map's episode list),
`episodes_<map>_<k>.js` (the episodes' trajectories and queries, `CHUNK_EPISODES` a file,
inserted by the page when it opens one of them) and one `topview_<map>_<k>.png` per map and
region (the map seen from above at 1 px per metre; the page draws each trajectory over it
as SVG). Data files are scripts calling `WF.index(...)` / `WF.chunk(...)` because a page
opened from file:// may not fetch() its own JSON. The state maps are not copied: each query
points at `RUN/state_maps/<sha256>.png` by a relative link (the run's images, possibly tens
of thousands, stay where they are; a report moved away from its run loses only them).
Nothing is fetched from the network.

The folder is built beside its target and renamed into place, so a reader never meets a
half-written report. `wayfinder-report.json` lists every file the report wrote with its size
and sha256: an existing `--out` is replaced only when it is empty or holds exactly those
files, unchanged (anything else, an edited file or one more, is refused, never replaced).
Episodes eval sets aside (flown on another version of their map) are left out, as eval's
tables leave them (`eval_dir.other_map_versions`).
Cost: reading episodes.jsonl, plus one top view per map: about 3 s for a synthetic run of
4,440 episodes and 20,000 queries on 2 busy cores (bench/report.py), so `wayfinder eval`
can write it at the end of every run.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path, PurePosixPath
from urllib.parse import quote

from wayfinder_jax.closedloop.eval_dir import (
    CONFIG_FILE,
    EPISODES_FILE,
    STATE_MAPS_DIR,
    SUMMARY_FILE,
    load_episodes,
    other_map_versions,
    read_summary,
)
from wayfinder_jax.closedloop.records import EpisodeRecord
from wayfinder_jax.closedloop.tables import map_order
from wayfinder_jax.experiments import report_data

REPORT_DIR = "report"
ASSETS_DIR = Path(__file__).resolve().parent / "report_assets"
ASSETS = ("index.html", "report.js", "report.css")
INDEX_DATA = "data/index.js"
MANIFEST_FILE = "wayfinder-report.json"
"""Every file of a report with its size and sha256: `write_report` replaces only a folder
holding exactly these files."""
CHUNK_EPISODES = 100
"""Episodes per chunk file: at 4-5 queries an episode, a chunk is about 0.5 MB."""
REPORT_FORMAT = 1


def write_report(run_dir: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Write the report of the eval run `run_dir` into `out` (default `RUN/report/`) and
    return its `index.html`. ValueError naming the problem when `run_dir` is not a finished
    run (no config.json or summary.json, a malformed file) or `out` is a file or a folder
    holding something else than a report."""
    run = Path(run_dir)
    if not run.is_dir():
        raise ValueError(f"{run} is not a directory (pass the --out of a `wayfinder eval` run)")
    if not (run / CONFIG_FILE).is_file():
        raise ValueError(f"{run} is not an eval run directory: it holds no {CONFIG_FILE} "
                         f"(pass the --out of a `wayfinder eval` run)")
    config = _read_config(run / CONFIG_FILE)
    summary = read_summary(run)
    _finite(run / SUMMARY_FILE, {"config": summary.config})
    records = kept_records(run / EPISODES_FILE, load_episodes(run / EPISODES_FILE))
    _check_episodes(run / EPISODES_FILE, records)
    target = (Path(out) if out is not None else run / REPORT_DIR).resolve()
    _check_target(target)
    staging = None
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
        (staging / "data").mkdir()
        _write_site(run, staging, target, config, summary, records)
        _write_manifest(staging)
        _move_into_place(staging, target)
    except OSError as err:
        raise ValueError(f"the report could not be written to {target} ({err.strerror or err}); "
                         f"pass --out DIR somewhere writable") from err
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    return target / "index.html"


def kept_records(file: Path, records: list[EpisodeRecord]) -> list[EpisodeRecord]:
    """The records eval's tables count: of each map, those flown on the version (map sha256
    and region) of its last line, the one eval last flew (eval's own filter,
    `eval_dir.other_map_versions`), with a warning naming how many it leaves out."""
    for name, last in {r.map: r for r in records}.items():
        stale = other_map_versions(records, name, last.map_sha256, last.region)
        if stale:
            warnings.warn(f"{file}: {len(stale)} episodes of map {name!r} were flown on another "
                          f"version of it (map sha256 or region) than its last line; the report "
                          f"leaves them out, as eval's tables do", stacklevel=3)
            gone = {id(r) for r in stale}
            records = [r for r in records if id(r) not in gone]
    return records


def report_size(folder: str | os.PathLike) -> int:
    """Bytes on disk (allocated blocks, as `du`) of every file under `folder`."""
    total = 0
    for root, _, files in os.walk(folder):
        for name in files:
            info = os.stat(os.path.join(root, name))
            total += getattr(info, "st_blocks", 0) * 512 or info.st_size
    return total


def _read_config(file: Path) -> dict:
    try:
        config = json.loads(file.read_text())
    except ValueError as err:
        raise ValueError(f"{file} is not JSON ({err})") from err
    if not isinstance(config, dict):
        raise ValueError(f"{file} holds a {type(config).__name__}, not a run configuration")
    return _finite(file, config)


def _finite(file: Path, value: dict) -> dict:
    """`value` (read from `file`); ValueError naming its first NaN or infinity (eval never
    writes one: the file was edited)."""
    found = report_data.non_finite(value)
    if found:
        raise ValueError(f"{file}: {found} is not a finite number (the file was edited; rerun "
                         f"the run's command to rewrite it)")
    return value


def _check_episodes(file: Path, records: list[EpisodeRecord]) -> None:
    """ValueError naming the file, the episode and the first field of it the report cannot
    show (`report_data.check_episode`)."""
    for record in records:
        try:
            report_data.check_episode(record)
        except ValueError as err:
            raise ValueError(f"{file}: the episode of map {record.map!r}, path "
                             f"{record.path!r}: {err} (the file was edited or damaged)") from None


def _check_target(target: Path) -> None:
    """ValueError unless `target` is absent, an empty folder, or a report exactly as its
    manifest lists it."""
    if target.exists() and not target.is_dir():
        raise ValueError(f"--out {target} is a file, not a directory")
    if not target.exists() or not any(target.iterdir()):
        return
    problem = _not_a_report(target)
    if problem:
        raise ValueError(f"{target} holds files that are not a wayfinder report ({problem}); "
                         f"it is left as it is: pass --out a new or empty directory")


def _files_of(folder: Path) -> dict[str, dict]:
    """`{relative path: {"size", "sha256"}}` of every file under `folder` but the manifest."""
    files = {}
    for entry in sorted(folder.rglob("*")):
        if entry.is_file() and not entry.is_symlink() and entry.name != MANIFEST_FILE:
            data = entry.read_bytes()
            files[entry.relative_to(folder).as_posix()] = {
                "size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    return files


def _write_manifest(site: Path) -> None:
    manifest = {"format": REPORT_FORMAT, "files": _files_of(site)}
    (site / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")


def _not_a_report(folder: Path) -> str | None:
    """What keeps `folder` from being a report as written (None: nothing): no manifest, an
    entry it does not list (or a link), or a listed file changed or gone."""
    try:
        listed = json.loads((folder / MANIFEST_FILE).read_text())["files"]
    except (OSError, ValueError, TypeError, KeyError):
        listed = None
    if not isinstance(listed, dict):
        return f"no readable {MANIFEST_FILE}"
    folders = {str(p) for name in listed for p in PurePosixPath(name).parents}
    for entry in sorted(folder.rglob("*")):
        name = entry.relative_to(folder).as_posix()
        if entry.is_symlink() or not (name in listed or name in folders
                                     or name == MANIFEST_FILE):
            return f"{name} is not one of its files"
    found = _files_of(folder)
    changed = sorted(name for name, entry in listed.items() if found.get(name) != entry)
    return f"{changed[0]} was changed or removed since it was written" if changed else None


def _move_into_place(staging: Path, target: Path) -> None:
    """Rename the finished `staging` folder to `target`, replacing an earlier report."""
    if target.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
        os.replace(target, old / target.name)
        os.replace(staging, target)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(staging, target)


def _write_site(run: Path, site: Path, target: Path, config: dict, summary,
                records: list[EpisodeRecord]) -> None:
    for name in ASSETS:
        shutil.copyfile(ASSETS_DIR / name, site / name)
    state_maps = run / STATE_MAPS_DIR
    kept = {e.name[:-4] for e in os.scandir(state_maps) if e.name.endswith(".png")} \
        if state_maps.is_dir() else None
    frame = report_data.prompt_frame([q.prompt for r in records for q in r.queries])
    by_map: dict[str, list[EpisodeRecord]] = {}
    for record in records:
        by_map.setdefault(record.map, []).append(record)
    maps, slugs = [], set()
    for name in map_order(by_map):
        slug = _unique_slug(name, slugs)
        maps.append(_write_map(site / "data", slug, name, report_data.ordered(by_map[name]),
                               frame, kept))
    tables = [*report_data.result_tables(summary),
              *report_data.tables_of("Accounting", summary.accounting.to_json())]
    queries = sum(len(r.queries) for r in records)
    index = {
        "format": REPORT_FORMAT, "run": str(run.resolve()), "label": summary.label,
        "built": time.strftime("%Y-%m-%d %H:%M:%S"), "config": config,
        "counts": {"episodes": len(records), "successes": sum(r.success for r in records),
                   "queries": queries, "maps": len(maps)},
        "state_maps": None if kept is None else _link(state_maps, target),
        "prompt_head": frame[0], "prompt_tail": frame[1], "tables": tables,
        "outcomes": report_data.OUTCOMES, "buckets": [b for b, _, _ in report_data.BUCKETS],
        "maps": maps,
    }
    _write_js(site / INDEX_DATA, "index", index)


def _unique_slug(name: str, taken: set[str]) -> str:
    from wayfinder_jax.world.maps import path_slug

    slug, k = path_slug(name), 1
    while slug in taken:
        k += 1
        slug = f"{path_slug(name)}-{k}"
    taken.add(slug)
    return slug


def _write_map(data: Path, slug: str, name: str, records: list[EpisodeRecord],
               frame: tuple[str, str], kept: set[str] | None) -> dict:
    """One map's chunks and top views; its entry of the index."""
    regions = list(dict.fromkeys(tuple(r.region) for r in records))
    files = []
    for k, chunk in enumerate(report_data.chunks(records, CHUNK_EPISODES)):
        first = k * CHUNK_EPISODES
        episodes = [report_data.episode_entry(r, first + i, regions.index(tuple(r.region)),
                                              frame, kept) for i, r in enumerate(chunk)]
        files.append(f"data/episodes_{slug}_{k}.js")
        _write_js(data.parent / files[-1], "chunk", slug, k, episodes)
    return {"name": name, "slug": slug, "chunk_episodes": CHUNK_EPISODES, "chunks": files,
            "episodes": len(records), "successes": sum(r.success for r in records),
            "queries": sum(len(r.queries) for r in records),
            "regions": _top_views(data, slug, name, records, regions),
            "list": report_data.map_listing(records)}


def _top_views(data: Path, slug: str, name: str, records: list[EpisodeRecord],
               regions: list[tuple]) -> list[dict]:
    """Per region `{"region", "image", "note"}`: the map's top view cropped to it, or no
    image and why (the map cannot be loaded, has changed since the run, or does not hold
    the region): the page then draws on a blank background."""
    from wayfinder_jax.world.grid import Region
    from wayfinder_jax.world.maps import load_map
    from wayfinder_jax.world.topview import crop_top_view

    world, note = None, None
    try:
        world = load_map(name)
    except (ValueError, OSError) as err:
        note = f"map {name!r} could not be loaded ({err})"
    flown_on = {r.map_sha256 for r in records} - {None}
    if world is not None and flown_on and flown_on != {world.sha256()}:
        world, note = None, f"map {name!r} has changed since the run (another sha256)"
    views = []
    for k, region in enumerate(regions):
        entry = {"region": list(region), "image": None, "note": note}
        if world is not None:
            try:
                box = Region(*region).validate(world)
            except ValueError as err:
                entry["note"] = str(err)
            else:
                entry["image"] = f"data/topview_{slug}_{k}.png"
                crop_top_view(world, box, 1).save(data.parent / entry["image"])
        views.append(entry)
    return views


def _link(folder: Path, site: Path) -> str:
    """A URL relative to the report's folder, ending in `/`."""
    return quote(Path(os.path.relpath(folder.resolve(), site.resolve())).as_posix()) + "/"


def _write_js(file: Path, call: str, *args) -> None:
    text = ", ".join(json.dumps(a, separators=(",", ":"), allow_nan=False) for a in args)
    file.write_text(f"WF.{call}({text});\n")
