"""World maps: 1 m cells, each holding up to K vertical obstacle intervals.

Schema of a map `.npz` (loaded with `allow_pickle=False`):

- `lo`, `hi`: float32 `(NX, NY, K)`, bottom and top of each obstacle interval in metres
  above the ground plane; a slot with `hi <= lo` is empty.
- `terrain`: uint8 `(NX, NY)`, surface class for drawing only (see `TERRAIN_COLOURS`).
- `origin`: int64 `(2,)`, world `(x, y)` of cell `[0, 0]`; the cell `[ix, iy]` is centred at
  `(x_min + ix, y_min + iy)`.
- `name`: a 0-d unicode array.

The ground (and water) plane at 0 m is always rendered; a cell blocks flight when one of
its intervals overlaps `FLIGHT_BAND_M` (open intervals: touching the band does not block).
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wayfinder_jax.base.config import FLIGHT_BAND_M
from wayfinder_jax.base.npzfile import npz_headers, values

MANIFEST = "manifest.json"
PACKAGE_DIR = Path(__file__).resolve().parents[1]
"""The installed `wayfinder_jax/` folder."""
PACKAGED_REFERENCE = "_reference_maps"
"""Where a wheel carries `reference_maps/` inside the package (setup.py copies it at build)."""


def resolve_reference_dir(package_dir: str | Path = PACKAGE_DIR) -> tuple[Path, bool]:
    """`(folder, read_only)` of the reference maps for the package folder `package_dir`.

    In a checkout (the package sits beside `pyproject.toml` and `reference_maps/`, as in an
    editable install) it is the repository's `reference_maps/`, the files git tracks and
    `wayfinder maps --generate` / `wayfinder paths --write-reference` rewrite. Otherwise (a
    wheel or any non-editable install) it is the read-only copy packed into
    `wayfinder_jax/_reference_maps/` at build time.
    """
    package_dir = Path(package_dir)
    root = package_dir.parent
    if (root / "pyproject.toml").is_file() and (root / "reference_maps").is_dir():
        return root / "reference_maps", False
    return package_dir / PACKAGED_REFERENCE, True


REFERENCE_DIR, REFERENCE_READ_ONLY = resolve_reference_dir()


def check_writable(target: str | Path, command: str, *, reference_dir: str | Path | None = None,
                   read_only: bool | None = None) -> None:
    """Raise ValueError when `target` lies in the installed package's read-only copy of the
    reference maps (`reference_dir`/`read_only` default to this install's)."""
    reference_dir = Path(REFERENCE_DIR if reference_dir is None else reference_dir)
    read_only = REFERENCE_READ_ONLY if read_only is None else read_only
    if read_only and Path(target).resolve().is_relative_to(reference_dir.resolve()):
        raise ValueError(
            f"`{command}` would write into {reference_dir}, the read-only copy of the "
            "reference maps installed with the package; it regenerates the files git tracks "
            "in reference_maps/, so run it from a checkout of the repository "
            "(`pip install -e .`)")

MAX_MAP_SIDE = 4096
"""Largest map side in cells that a map file may have (checked before it is inflated)."""
MAX_MAP_VALUES = 1 << 26
"""Largest NX x NY x K (obstacle slots) per array of a map file (256 MB as float32)."""
MAX_NAME_LENGTH = 200
MAX_COORDINATE_M = 1 << 20
"""How far from (0, 0) a cell may lie: world positions are float32 on the device, where
whole metres (and the sub-metre reach and distance arithmetic) stay exact far beyond it."""


def check_map_name(name: str, source: str) -> str:
    """`name` unless it is empty, longer than 200 characters or holds control characters
    (ValueError naming `source`). A valid name may still hold `/` or `..`: every file name
    made from it goes through `path_slug`."""
    if not name or len(name) > MAX_NAME_LENGTH or any(ord(c) < 32 or ord(c) == 127
                                                       for c in name):
        shown = repr(name[:60]) + ("..." if len(name) > 60 else "")
        raise ValueError(f"{source}: the map name {shown} ({len(name)} characters) must be "
                         f"1-{MAX_NAME_LENGTH} printable characters")
    return name


def path_slug(name: str) -> str:
    """A file-name-safe form of a map name: runs of anything but letters, digits, `_` and
    `-` become one `-`, at most 40 characters, never empty; the cache and run directories
    add the map's content hash, so two maps whose slugs meet still get their own files."""
    return re.sub(r"[^A-Za-z0-9_-]+", "-", name).strip("-")[:40] or "map"


TERRAIN_GROUND, TERRAIN_ROAD, TERRAIN_WATER, TERRAIN_GRASS, TERRAIN_SAND = range(5)
TERRAIN_COLOURS = {
    TERRAIN_GROUND: (150, 140, 120),
    TERRAIN_ROAD: (90, 90, 95),
    TERRAIN_WATER: (60, 110, 190),
    TERRAIN_GRASS: (110, 160, 90),
    TERRAIN_SAND: (215, 200, 150),
}


@dataclass(frozen=True, eq=False)
class Map:
    """A world map; arrays are NumPy, indexed `[ix, iy]`."""

    name: str
    lo: np.ndarray  # (NX, NY, K) float32
    hi: np.ndarray  # (NX, NY, K) float32
    terrain: np.ndarray  # (NX, NY) uint8
    origin: tuple[int, int]  # world (x, y) of cell [0, 0]

    @property
    def shape(self) -> tuple[int, int]:
        return self.lo.shape[0], self.lo.shape[1]

    @property
    def bounds(self) -> tuple[int, int, int, int]:
        """Inclusive world bounds `(x_min, y_min, x_max, y_max)` of the cell centres."""
        x0, y0 = self.origin
        return x0, y0, x0 + self.shape[0] - 1, y0 + self.shape[1] - 1

    def blocked(self) -> np.ndarray:
        """Cells that block flight at the 4 m altitude, bool `(NX, NY)`."""
        return blocked_cells(self.lo, self.hi)

    def free_fraction(self) -> float:
        return float(1.0 - self.blocked().mean())

    def height_top(self) -> np.ndarray:
        """Top of the highest obstacle in each cell (0 where empty), float32 `(NX, NY)`."""
        return np.where(self.hi > self.lo, self.hi, 0.0).max(axis=-1).astype(np.float32)

    def sha256(self) -> str:
        """Content hash over the arrays and origin (not the file bytes)."""
        h = hashlib.sha256()
        for arr in (self.lo, self.hi, self.terrain, np.asarray(self.origin, np.int64)):
            h.update(np.ascontiguousarray(arr).tobytes())
            h.update(str(arr.shape).encode())
        return h.hexdigest()

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """Grid index of the world point, raising ValueError when it is off the map."""
        ix, iy = int(np.floor(x + 0.5)) - self.origin[0], int(np.floor(y + 0.5)) - self.origin[1]
        if not (0 <= ix < self.shape[0] and 0 <= iy < self.shape[1]):
            x0, y0, x1, y1 = self.bounds
            raise ValueError(
                f"position ({x}, {y}) is off the map {self.name!r} (x in [{x0}, {x1}], "
                f"y in [{y0}, {y1}])"
            )
        return ix, iy


def blocked_cells(lo: np.ndarray, hi: np.ndarray, band=FLIGHT_BAND_M) -> np.ndarray:
    """bool `(NX, NY)`: some non-empty interval overlaps the open height `band` (m; default
    the flight band, the cells that block flight)."""
    band_lo, band_hi = band
    overlap = (hi > lo) & (lo < band_hi) & (hi > band_lo)
    return overlap.any(axis=-1)


def validate_arrays(lo, hi, terrain, origin, source: str) -> None:
    """Raise ValueError naming what is wrong with a map's arrays."""
    if lo.ndim != 3 or hi.shape != lo.shape:
        raise ValueError(f"{source}: 'lo' and 'hi' must share a shape (NX, NY, K), got "
                         f"{lo.shape} and {hi.shape}")
    if terrain.shape != lo.shape[:2]:
        raise ValueError(f"{source}: 'terrain' shape {terrain.shape} != {lo.shape[:2]}")
    if min(lo.shape[:2]) < 3:
        raise ValueError(f"{source}: map of {lo.shape[:2]} cells is too small")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError(f"{source}: 'lo'/'hi' hold non-finite heights")
    if (lo < 0).any():
        raise ValueError(f"{source}: 'lo' holds heights below the ground plane")
    if np.asarray(origin).shape != (2,):
        raise ValueError(f"{source}: 'origin' must be two integers, got {origin!r}")
    far = max(abs(int(o)) + n for o, n in zip(origin, lo.shape[:2], strict=True))
    if far > MAX_COORDINATE_M:
        raise ValueError(f"{source}: origin {tuple(int(o) for o in origin)} puts cells "
                         f"{far:,} m from 0; positions are float32 on the device, exact only "
                         f"to {MAX_COORDINATE_M:,} m here: move the origin near (0, 0)")


def save_map(m: Map, file: str | Path) -> None:
    """Write `m` as a compressed `.npz` in the schema above."""
    np.savez_compressed(
        file,
        lo=m.lo.astype(np.float32),
        hi=m.hi.astype(np.float32),
        terrain=m.terrain.astype(np.uint8),
        origin=np.asarray(m.origin, np.int64),
        name=np.asarray(m.name),
    )


def _check_sizes(file: Path, headers: dict) -> None:
    """Every member of a map file from its header: numbers (a 'name' string), at most
    `MAX_MAP_VALUES` values, a side of at most `MAX_MAP_SIDE` cells."""
    for key, (shape, dtype) in headers.items():
        if key == "name":
            continue
        if dtype.hasobject:
            raise ValueError(f"{file}: '{key}' holds Python objects (dtype {dtype}); a map "
                             f"holds numbers only")
        if key in ("lo", "hi", "terrain") and len(shape) >= 2 and max(shape[:2]) > MAX_MAP_SIDE:
            raise ValueError(f"{file}: '{key}' has shape {shape}; a map side may be at most "
                             f"{MAX_MAP_SIDE} cells")
        if values(shape) > MAX_MAP_VALUES:
            raise ValueError(f"{file}: '{key}' has shape {shape}, more than {MAX_MAP_VALUES:,} "
                             f"values")
    if "name" in headers and (headers["name"][0] != () or headers["name"][1].kind not in "US"
                              or headers["name"][1].itemsize > 1 << 20):
        raise ValueError(f"{file}: 'name' must be one string (a 0-d unicode array), got "
                         f"shape {headers['name'][0]} of {headers['name'][1]}")


def read_map_file(file: str | Path, name: str | None = None) -> Map:
    """Load a map `.npz`; a malformed file raises ValueError naming the problem. Array
    shapes are checked from the `.npy` headers before anything is inflated."""
    file = Path(file)
    try:
        _check_sizes(file, npz_headers(file))
        with np.load(file, allow_pickle=False) as z:
            missing = {"lo", "hi"} - set(z.files)
            if missing:
                raise ValueError(f"{file}: missing array(s) {sorted(missing)}")
            lo = z["lo"].astype(np.float32)
            hi = z["hi"].astype(np.float32)
            terrain = z["terrain"].astype(np.uint8) if "terrain" in z.files else np.zeros(
                lo.shape[:2], np.uint8)
            origin = tuple(int(v) for v in z["origin"]) if "origin" in z.files else (
                -(lo.shape[0] // 2), -(lo.shape[1] // 2))
            stored_name = str(z["name"][()]) if "name" in z.files else file.stem
    except (ValueError, TypeError) as err:  # numpy's refusals do not name the file
        if str(file) in str(err):
            raise
        raise ValueError(f"{file}: not a valid .npz map ({err})") from err
    except Exception as err:  # a damaged archive raises zlib, zip, struct, EOF... errors
        raise ValueError(f"{file}: not a readable .npz map ({type(err).__name__}: "
                         f"{err})") from err
    validate_arrays(lo, hi, terrain, origin, str(file))
    return Map(check_map_name(name or stored_name, str(file)), lo, hi, terrain, origin)


def reference_names() -> list[str]:
    """Names of the committed reference maps, from the manifest."""
    manifest = REFERENCE_DIR / MANIFEST
    if not manifest.exists():
        return []
    return sorted(json.loads(manifest.read_text())["maps"])


REPORTING_ROLE = "reporting layout"


def reporting_layouts() -> list[str]:
    """Reference maps that are only ever flown to report (`role` in the manifest: e.g.
    `neighborhood-s24`, the training world's generator at another seed); no trainer takes
    them (docs/protocol.md)."""
    manifest = REFERENCE_DIR / MANIFEST
    if not manifest.exists():
        return []
    maps = json.loads(manifest.read_text())["maps"]
    return sorted(n for n, e in maps.items() if e.get("role") == REPORTING_ROLE)


TRAINING_ROLE, VALIDATION_ROLE = "training layout", "validation layout"


def layout_family(map_name: str) -> tuple[list[str], list[str]]:
    """`(training, validation)`: the reference maps the manifest marks as training and as
    validation layouts of `map_name`'s generator (issue 29: e.g. `neighborhood-s101`), in name
    order; both empty for a map without a family."""
    manifest = REFERENCE_DIR / MANIFEST
    maps = json.loads(manifest.read_text())["maps"] if manifest.exists() else {}
    family = {n: e for n, e in maps.items() if e.get("generator") == map_name}
    return ([n for n in sorted(family) if family[n].get("role") == TRAINING_ROLE],
            [n for n in sorted(family) if family[n].get("role") == VALIDATION_ROLE])


def load_map(name_or_path: str | Path) -> Map:
    """A reference map by name (`wayfinder maps` lists them) or a user's `.npz` by path.

    Reference maps are checked against the sha256 in `reference_maps/manifest.json`.
    """
    candidate = Path(name_or_path)
    if candidate.suffix == ".npz" or candidate.is_file():  # a ./mini folder is not a map
        if not candidate.is_file():
            what = "is a directory, not a map file" if candidate.is_dir() else "does not exist"
            raise ValueError(f"map file {candidate} {what}")
        return read_map_file(candidate)
    name = str(name_or_path)
    if not (REFERENCE_DIR / MANIFEST).is_file():
        where = "the read-only copy installed with the package" if REFERENCE_READ_ONLY else (
            "the checkout's reference_maps/")
        raise ValueError(f"no reference maps: {REFERENCE_DIR / MANIFEST} ({where}) is missing; "
                         "reinstall the package, or regenerate a checkout's maps with "
                         "`wayfinder maps --generate`")
    names = reference_names()
    if name not in names:
        raise ValueError(f"unknown map {name!r}; reference maps are {names} "
                         "(or pass the path of your own .npz)")
    entry = json.loads((REFERENCE_DIR / MANIFEST).read_text())["maps"][name]
    m = read_map_file(REFERENCE_DIR / entry["file"], name=name)
    if m.sha256() != entry["sha256"]:
        raise ValueError(f"reference map {name!r} does not match its manifest sha256; "
                         "regenerate it with `wayfinder maps --generate`")
    return m


def map_from_height_image(file: str | Path, *, metres_per_level: float = 0.5,
                          origin: tuple[int, int] | None = None, name: str | None = None) -> Map:
    """Convert a greyscale height image (one pixel per 1 m cell, row 0 = north) to a Map.

    Each pixel value v gives a solid obstacle from the ground to `v * metres_per_level`
    metres (0 = free ground); the image is flipped so that y points up.
    """
    from PIL import Image

    img = np.asarray(Image.open(file).convert("L"), dtype=np.float32)
    heights = img[::-1, :].T * metres_per_level  # rows are north-to-south -> [ix, iy]
    lo = np.zeros(heights.shape + (1,), np.float32)
    hi = heights[..., None].astype(np.float32)
    terrain = np.zeros(heights.shape, np.uint8)
    nx, ny = heights.shape
    origin = origin if origin is not None else (-(nx // 2), -(ny // 2))
    return Map(name or Path(file).stem, lo, hi, terrain, origin)
