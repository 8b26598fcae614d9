"""Reference maps: determinism, committed files, features, loader validation, converter."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from wayfinder_jax.world.generate import (
    GENERATOR_VERSION,
    REFERENCE_SPECS,
    generate_map,
    label_components,
    low_obstacle_cells,
    overhang_cells,
)
from wayfinder_jax.world.maps import (
    MANIFEST,
    REFERENCE_DIR,
    Map,
    load_map,
    map_from_height_image,
    read_map_file,
    save_map,
)

FREE_RANGES = {
    "mini": (0.75, 0.98),
    "blocks": (0.85, 0.92),
    "neighborhood": (0.70, 0.80),
    "city": (0.50, 0.65),
    "coastline": (0.90, 0.99),
}
NAMES = sorted(REFERENCE_SPECS)


def _arrays_equal(a: Map, b: Map) -> bool:
    return (np.array_equal(a.lo, b.lo) and np.array_equal(a.hi, b.hi)
            and np.array_equal(a.terrain, b.terrain) and a.origin == b.origin)


@pytest.fixture(scope="module")
def manifest():
    return json.loads((REFERENCE_DIR / MANIFEST).read_text())


@pytest.fixture(scope="module")
def maps():
    return {name: load_map(name) for name in NAMES}


def test_generation_is_deterministic():
    a, b = generate_map("mini"), generate_map("mini")
    assert _arrays_equal(a, b) and a.sha256() == b.sha256()
    c, d = generate_map("blocks", seed=5), generate_map("blocks", seed=5)
    assert _arrays_equal(c, d)


@pytest.mark.parametrize("name", [n for n in NAMES if n != "mini"])
def test_seed_changes_the_map_and_committed_file_matches(maps, name):
    """A fresh generation reproduces the committed map; another seed gives another map."""
    seed = REFERENCE_SPECS[name]["seed"]
    assert generate_map(name).sha256() == maps[name].sha256()
    other = generate_map(name, seed=seed + 1)
    assert other.sha256() != maps[name].sha256()
    assert not np.array_equal(other.blocked(), maps[name].blocked())


def test_committed_mini_matches_fresh_generation(manifest):
    fresh = generate_map("mini")
    committed = read_map_file(REFERENCE_DIR / "mini.npz")
    assert _arrays_equal(fresh, committed)
    assert manifest["maps"]["mini"]["sha256"] == fresh.sha256()


def test_manifest_covers_every_map(manifest, maps):
    assert manifest["generator_version"] == GENERATOR_VERSION
    assert sorted(manifest["maps"]) == NAMES
    for name, m in maps.items():
        e = manifest["maps"][name]
        assert e["sha256"] == m.sha256()
        assert e["generator_version"] == GENERATOR_VERSION
        assert e["seed"] == REFERENCE_SPECS[name]["seed"]
        assert e["size"] == list(m.shape) == list(REFERENCE_SPECS[name]["size"])
        assert e["origin"] == list(m.origin) == list(REFERENCE_SPECS[name]["origin"])
        assert e["free_fraction"] == pytest.approx(m.free_fraction(), abs=1e-4)
        assert (REFERENCE_DIR / e["file"]).stat().st_size < 20 * 2**20


def test_mini_size_and_full_extent(maps):
    nx, ny = maps["mini"].shape
    assert nx <= 65 and ny <= 65
    for name, m in maps.items():
        if name != "mini":
            assert m.shape == (481, 481) and m.bounds == (-240, -240, 240, 240)


@pytest.mark.parametrize("name", NAMES)
def test_features_free_fraction_and_connectivity(maps, name):
    m = maps[name]
    assert m.lo.shape[-1] == 2 and m.lo.dtype == np.float32 and m.terrain.dtype == np.uint8
    assert overhang_cells(m).sum() > 0, "no overhang (non-blocking interval above 6 m)"
    assert low_obstacle_cells(m).sum() > 0, "no low obstacle (non-blocking, below 2 m)"
    lo, hi = FREE_RANGES[name]
    assert lo <= m.free_fraction() <= hi
    labels = label_components(~m.blocked())
    assert labels.max() == 0, "free space is not one 4-connected component"


def test_mini_layout_is_asymmetric(maps):
    b = maps["mini"].blocked()
    assert not np.array_equal(b, b[::-1]) and not np.array_equal(b, b[:, ::-1])


def test_label_components_small_case():
    free = np.array([[1, 1, 0, 1], [0, 1, 0, 1], [1, 0, 0, 1]], bool)
    lab = label_components(free)
    assert lab.max() == 2 and (lab[~free] == -1).all()
    assert lab[0, 0] == lab[0, 1] == lab[1, 1]
    assert lab[0, 3] == lab[2, 3] != lab[0, 0] != lab[2, 0]


def test_unknown_map_names_it():
    with pytest.raises(ValueError, match="nope"):
        load_map("nope")


def _write(path, **arrays):
    np.savez(path, **arrays)
    return path


def test_malformed_user_maps_raise(tmp_path):
    lo = np.zeros((5, 6, 1), np.float32)
    hi = np.ones((5, 6, 1), np.float32)
    cases = {
        "missing_hi": dict(lo=lo),
        "shape_mismatch": dict(lo=lo, hi=np.ones((5, 7, 1), np.float32)),
        "not_3d": dict(lo=lo[..., 0], hi=hi[..., 0]),
        "terrain_shape": dict(lo=lo, hi=hi, terrain=np.zeros((6, 5), np.uint8)),
        "non_finite": dict(lo=lo, hi=np.where(hi > 0, np.inf, hi)),
        "nan": dict(lo=np.full_like(lo, np.nan), hi=hi),
        "pickle": dict(lo=np.array([{"a": 1}] * 30, dtype=object).reshape(5, 6, 1), hi=hi),
    }
    for case, arrays in cases.items():
        path = _write(tmp_path / f"{case}.npz", **arrays)
        with pytest.raises(ValueError, match=case):
            load_map(path)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="garbage"):
        load_map(garbage)
    with pytest.raises(ValueError, match="does not exist"):
        load_map(tmp_path / "absent.npz")


def test_user_map_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    lo = rng.uniform(0, 3, (7, 9, 2)).astype(np.float32)
    hi = (lo + rng.uniform(0, 5, lo.shape)).astype(np.float32)
    terrain = rng.integers(0, 5, (7, 9)).astype(np.uint8)
    m = Map("mine", lo, hi, terrain, (3, -4))
    save_map(m, tmp_path / "mine.npz")
    back = load_map(tmp_path / "mine.npz")
    assert back.name == "mine" and _arrays_equal(m, back) and back.sha256() == m.sha256()


def test_height_image_orientation(tmp_path):
    # 3 columns (x, west -> east) by 4 rows (row 0 = north = max y)
    pixels = np.zeros((4, 3), np.uint8)
    pixels[0, 2] = 10  # north-east corner
    pixels[3, 0] = 4  # south-west corner
    pixels[1, 1] = 2
    Image.fromarray(pixels, "L").save(tmp_path / "h.png")
    m = map_from_height_image(tmp_path / "h.png", metres_per_level=0.5, origin=(0, 0))
    assert m.shape == (3, 4)
    assert m.hi[2, 3, 0] == 5.0  # ix = 2 (east), iy = 3 (north)
    assert m.hi[0, 0, 0] == 2.0
    assert m.hi[1, 2, 0] == 1.0
    assert (m.lo == 0).all() and m.hi.sum() == 8.0
    assert m.blocked().tolist() == [[False] * 4, [False] * 4, [False, False, False, True]]


@pytest.mark.parametrize("name", NAMES)
def test_slot_layout(maps, name):
    """Slot 0 is solid from the ground; slot 1 is empty or floats above slot 0."""
    m = maps[name]
    assert (m.lo[..., 0] == 0).all()
    slot1 = m.hi[..., 1] > m.lo[..., 1]
    assert (m.lo[..., 1][slot1] > m.hi[..., 0][slot1]).all()
    assert ((m.lo[..., 1] == 0) & (m.hi[..., 1] == 0))[~slot1].all()


def test_write_reference_maps_to_a_folder(tmp_path):
    from wayfinder_jax.world.generate import write_reference_maps

    manifest = write_reference_maps(tmp_path / "maps", tmp_path / "png", names=["mini"])
    entry = manifest["maps"]["mini"]
    assert entry["file"] == "mini.npz" and entry["size"] == [41, 41]
    assert json.loads((tmp_path / "maps" / MANIFEST).read_text()) == manifest
    assert _arrays_equal(read_map_file(tmp_path / "maps" / "mini.npz"), load_map("mini"))
    png = Image.open(tmp_path / "png" / "mini.png")
    assert png.mode == "RGB" and (tmp_path / "png" / "mini.png").stat().st_size < 2**20


def test_top_view_is_north_up():
    from wayfinder_jax.world.topview import render_top_view

    lo = np.zeros((4, 3, 2), np.float32)
    hi = np.zeros_like(lo)
    hi[3, 2, 0] = 10.0  # north-east corner blocks
    m = Map("t", lo, hi, np.zeros((4, 3), np.uint8), (0, 0))
    img = np.asarray(render_top_view(m, scale=1, legend=False))
    assert img.shape == (3, 4, 3)
    assert (img[0, 3] != img[0, 0]).any() and (img[2, 0] == img[0, 0]).all()
