"""Reference maps: determinism, committed files, features, loader validation, converter."""

from __future__ import annotations

import io
import json
import zipfile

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
    "blocks": (0.88, 0.95),
    "neighborhood": (0.70, 0.80),
    "neighborhood-s24": (0.70, 0.80),  # the same generator: the same range
    **{f"neighborhood-s{seed}": (0.70, 0.80) for seed in (101, 102, 103, 104, 105, 106, 107, 108)},
    "city": (0.55, 0.67),
    "coastline": (0.85, 0.95),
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


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "city" else n
                                  for n in NAMES if n != "mini"])  # city: the largest to generate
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


def test_a_map_member_without_the_npy_suffix_is_size_checked(tmp_path):
    """np.load serves `lo` for a member named `lo` too: the header check covers it."""
    import io
    import zipfile

    big = np.lib.stride_tricks.as_strided(np.zeros(1, np.float32), (6000, 6000, 1),
                                          (0, 0, 0))
    path = tmp_path / "bypass.npz"
    with zipfile.ZipFile(path, "w") as out:
        for key, value in (("lo", big), ("hi", big)):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(value[:1, :1]),
                                      allow_pickle=False)
            header = io.BytesIO()  # a header that claims 6000 x 6000 cells
            np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order":
                                                          False, "shape": big.shape})
            out.writestr(key, header.getvalue() + b"\0" * 16)
    with pytest.raises(ValueError, match=r"'lo' has shape \(6000, 6000, 1\); a map side"):
        load_map(path)
    with zipfile.ZipFile(tmp_path / "junk.npz", "w") as out:
        out.writestr("lo", b"this is not an npy array")
    with pytest.raises(ValueError, match="member 'lo' is not an .npy array"):
        load_map(tmp_path / "junk.npz")


@pytest.mark.parametrize("origin", [(2 ** 24, 0), (0, -(2 ** 20)), (2 ** 40, 2 ** 40)])
def test_a_map_far_from_the_origin_is_refused_at_load(tmp_path, origin):
    """float32 positions lose whole metres past 2^24: such a map once gave 20 of 20 where
    the same paths at the origin give 19 (issue 25)."""
    lo = np.zeros((5, 6, 1), np.float32)
    path = _write(tmp_path / "far.npz", lo=lo, hi=lo + 1, origin=np.asarray(origin, np.int64))
    with pytest.raises(ValueError, match=r"far.npz: origin .* m from 0; positions are float32"):
        load_map(path)
    near = _write(tmp_path / "near.npz", lo=lo, hi=lo + 1,
                  origin=np.asarray((2 ** 20 - 5, -3), np.int64))
    assert load_map(near).origin == (2 ** 20 - 5, -3)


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


def test_neighborhood_and_mini_stay_bit_identical():
    """The shipped policy was trained on these: the scene split must not change a bit."""
    assert generate_map("neighborhood").sha256() == (
        "a62f1477734dc0d52828196d5ab092e27b7ec49dd781e1864a9ef94382d312bd")
    assert generate_map("mini").sha256() == (
        "1e66c99b6966fdd3d8c743c6e07bdd44ce5ac2b35b44dc8cb3526276e0778855")


def test_unseen_scenes_share_no_scene_function_with_neighborhood():
    import inspect

    from wayfinder_jax.world.scenes import blocks, city, coastline, neighborhood

    own = {f for _, f in inspect.getmembers(neighborhood, inspect.isfunction)
           if f.__module__ == neighborhood.__name__}
    for scene in (blocks, city, coastline):
        used = {f for _, f in inspect.getmembers(scene, inspect.isfunction)}
        assert not own & used, f"{scene.__name__} uses neighborhood's scene functions"


def test_rotated_box_and_sphere_cross_sections():
    from wayfinder_jax.world.canvas import Canvas
    from wayfinder_jax.world.scenes.blocks import _cone, _sphere

    c = Canvas(9, 9)
    diamond = c.box(4, 4, 2.2, 2.2, np.pi / 4)  # a square turned 45 degrees: a diamond
    dx, dy = np.indices((9, 9)) - 4
    assert np.array_equal(diamond, np.abs(dx) + np.abs(dy) <= 3)
    c = Canvas(21, 21)
    _sphere(c, 10, 10, 5.0, 9.0)  # floating sphere, radius 5, centre 9 m up
    m = c.to_map("s", (0, 0), fill_pockets=False)
    assert m.lo[10, 10, 1] == 4.0 and m.hi[10, 10, 1] == 14.0  # centre column: [z - r, z + r]
    assert m.lo[14, 10, 1] == 6.0 and m.hi[14, 10, 1] == 12.0  # 4 cells out: half-chord 3
    assert not m.blocked()[14, 10] and m.blocked()[10, 10]  # the rim floats above the band
    c = Canvas(21, 21)
    _cone(c, 10, 10, 8.0, 16.0, inverted=True)  # standing on its apex: [h d / r, h]
    m = c.to_map("c", (0, 0), fill_pockets=False)
    assert m.hi[10, 10, 0] == 16.0  # the stem
    assert m.lo[12, 10, 1] == 4.0 and m.blocked()[12, 10]  # d = 2: lo 4 m, inside the band
    assert m.lo[14, 10, 1] == 8.0 and not m.blocked()[14, 10]  # d = 4: flown under


def test_each_unseen_world_has_its_features(maps):
    band_lo, band_hi = 2.0, 6.0
    for name in ("blocks", "city", "coastline"):
        m = maps[name]
        slot1 = m.hi[..., 1] > m.lo[..., 1]
        floating_in_band = slot1 & (m.lo[..., 1] > band_lo) & (m.lo[..., 1] < band_hi) & (
            m.hi[..., 0] <= band_lo)
        assert floating_in_band.sum() > 50, f"{name}: nothing floats inside the flight band"
    coast = maps["coastline"]
    water = coast.terrain == 2
    land = ~water
    relief = land & (coast.hi[..., 0] > 0) & (coast.hi[..., 0] <= band_lo)
    assert 0.3 < water.mean() < 0.7
    assert relief.sum() > 0.3 * land.sum(), "coastline: no terrain relief below the band"
    assert (coast.hi[..., 0][land] > 20).sum() > 1000, "coastline: no hills above the band"
    islands = label_components(land)
    assert islands.max() >= 3, "coastline: no islands"
    city = maps["city"]
    tall_vehicle = (city.terrain == 1) & (city.hi[..., 0] > band_lo) & (city.hi[..., 0] < 5)
    assert tall_vehicle.sum() > 200, "city: no buses or trucks"
    gate = (city.terrain == 0) & (city.hi[..., 0] == 0) & (city.lo[..., 1] >= band_hi) & (
        city.hi[..., 1] >= 12)
    assert gate.sum() > 20, "city: no courtyard gate passages"


def test_a_folder_named_like_a_map_does_not_hide_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mini").mkdir()  # e.g. a run directory called mini
    assert load_map("mini").name == "mini"
    (tmp_path / "x.npz").mkdir()
    with pytest.raises(ValueError, match="x.npz is a directory, not a map file"):
        load_map("x.npz")


@pytest.mark.parametrize("name, message", [
    ("a" * 5000, r"5000 characters\) must be 1-200 printable"),
    ("bad\x00name", "printable"),
])
def test_an_unusable_map_name_is_one_clear_error(write_small_map, tmp_path, name, message):
    with pytest.raises(ValueError, match=message):
        load_map(write_small_map(tmp_path / "m.npz", name))


@pytest.mark.slow
def test_a_map_is_checked_before_it_is_inflated(tmp_path):
    big = np.zeros((8192, 8192, 2), np.float32)  # 512 MB of zeros, ~0.5 MB compressed
    np.savez_compressed(tmp_path / "bomb.npz", lo=big, hi=big,
                        terrain=np.zeros((8, 8), np.uint8))
    del big
    with pytest.raises(ValueError, match=r"shape \(8192, 8192, 2\); a map side may be at most"):
        load_map(tmp_path / "bomb.npz")
    forged = tmp_path / "forged.npz"  # a header claiming (100000, 100000, 4)
    header = io.BytesIO()
    np.lib.format.write_array_header_2_0(header, {"descr": "<f4", "fortran_order": False,
                                                  "shape": (100_000, 100_000, 4)})
    with zipfile.ZipFile(forged, "w") as z:
        z.writestr("lo.npy", b"\x93NUMPY\x02\x00" + header.getvalue()[8:])
        z.writestr("hi.npy", b"\x93NUMPY\x02\x00" + header.getvalue()[8:])
    with pytest.raises(ValueError, match="a map side may be at most 4096"):
        load_map(forged)
    (tmp_path / "garbage.npz").write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(ValueError, match="not a readable .npz map"):
        load_map(tmp_path / "garbage.npz")


def test_the_seed_24_reporting_layout_is_pinned():
    """neighborhood at generator seed 24 (issue 29): the training world's vocabulary in another
    arrangement, committed with its 1,110-path test set, pinned by hashes, never trained on."""
    import hashlib

    from wayfinder_jax.paths.committed import load_paths
    from wayfinder_jax.world.maps import reporting_layouts

    name = "neighborhood-s24"
    manifest = json.loads((REFERENCE_DIR / MANIFEST).read_text())["maps"]
    entry = manifest[name]
    assert reporting_layouts() == [name]
    assert (entry["generator"], entry["seed"], entry["role"]) == ("neighborhood", 24,
                                                                  "reporting layout")
    layout = load_map(name)
    assert layout.sha256() == entry["sha256"] == S24_MAP_SHA256
    assert layout.sha256() != load_map("neighborhood").sha256()
    test = load_paths(name, "test")
    assert len(test) == 1110 and test.meta["map_sha256"] == S24_MAP_SHA256
    h = hashlib.sha256()
    for field in ("start_x", "start_y", "start_heading", "goal_x", "goal_y", "optimal"):
        h.update(np.ascontiguousarray(getattr(test, field)).tobytes())
    assert h.hexdigest() == S24_TEST_SHA256


def test_the_layout_family_is_pinned():
    """issue 29: neighborhood at generator seeds 101-103 and (issue 38's C5) 105-108
    (training layouts) and 104 (the held-out validation layout, with a committed 450-path
    validation set), never seed 23's own file nor the reporting seed 24, each pinned by its
    sha256."""
    import hashlib

    from wayfinder_jax.paths.committed import load_paths
    from wayfinder_jax.world.maps import layout_family

    manifest = json.loads((REFERENCE_DIR / MANIFEST).read_text())["maps"]
    training, validation = layout_family("neighborhood")
    assert (training, validation) == ([f"neighborhood-s{s}" for s in (101, 102, 103, 105, 106,
                                                                     107, 108)],
                                      ["neighborhood-s104"])
    for name in training + validation:
        entry = manifest[name]
        assert entry["generator"] == "neighborhood" and entry["seed"] not in (23, 24)
        assert load_map(name).sha256() == entry["sha256"] == FAMILY_SHA256[name]
    val = load_paths("neighborhood-s104", "val")
    assert len(val) == 450 and val.meta["map_sha256"] == FAMILY_SHA256["neighborhood-s104"]
    assert len(set(zip(val.goal_x.tolist(), val.goal_y.tolist(), strict=True))) == 450
    h = hashlib.sha256()
    for field in ("start_x", "start_y", "start_heading", "goal_x", "goal_y", "optimal"):
        h.update(np.ascontiguousarray(getattr(val, field)).tobytes())
    assert h.hexdigest() == S104_VAL_SHA256


S24_MAP_SHA256 = "f44ce0dd12f383599a699e2dc2732fec79d7fcf4b95fcbdb8b2e5662658fd448"
S24_TEST_SHA256 = "5e0d0813d48e6e3e8fbd7910cd3a0df0dcdc8afbef37ab03620dd3a48b23a7f8"
"""The reporting layout and its test set (start, goal and optimal arrays), pinned."""
FAMILY_SHA256 = {
    "neighborhood-s101": "85411bbfdb51ab3f1411dcd026c82635824f927ccb952268a0f4aeeeced35040",
    "neighborhood-s102": "1f0b8c48e593361e0f0b19fee8764fa81a374eb7b04a6c8b2048fcd1cef2815e",
    "neighborhood-s103": "343b761083ab140a0ac5ec297187d47006ed1667f102ffe0241009f861953d39",
    "neighborhood-s104": "f4f21b2c7be28b279427ebb81630c7d2604247cbaae40967837633a84f94b785",
    "neighborhood-s105": "f22a18291e81a23fa29a5bd732478c4b4dee57e71d4776ff4b588a1383ba71a8",
    "neighborhood-s106": "745e9612f8b230787711b62f3be5a225db3f6f8339262ca11d617aa1529c8a4c",
    "neighborhood-s107": "6e4046cf2e9389299d9e0061f5f57a75ab6994d49ce274783021e0d1929a0adb",
    "neighborhood-s108": "51834a913530b4a43a3583497e57247367c3187287216d83a87eccd9a8adf975",
}
S104_VAL_SHA256 = "a0e971c687d883c98ca5d53a93bcff704a99b674f286b9f8dd624fd013bcbfe1"
"""The layout family (issue 29) and the validation layout's set, pinned."""
