"""Seeded fuzzing of every loader: corrupted maps, path sets, run-directory episodes,
recordings, metrics, policies and checkpoints. Each corrupted file must load (when the
damage left it valid) or raise ValueError naming the file: never another exception, never a
hang. Bounded: a fixed number of cases per loader, each on a small file (well under a
minute in all)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from wayfinder_jax.agent.learning_curve import read_metrics
from wayfinder_jax.agent.policy import load_policy
from wayfinder_jax.closedloop.eval_dir import load_episodes
from wayfinder_jax.closedloop.records import EpisodeRecord, QueryRecord
from wayfinder_jax.highlevel.recording import load_store
from wayfinder_jax.paths.generate import make_paths
from wayfinder_jax.paths.records import PathRecords
from wayfinder_jax.world.maps import Map, load_map, save_map

CASES = 40


def corrupt(data: bytes, rng: np.random.Generator) -> bytes:
    """One random damage: a cut, flipped bytes, a garbage insert, a repeated slice."""
    n = len(data)
    kind = rng.integers(4)
    if kind == 0:
        return data[:rng.integers(n)]
    out = bytearray(data)
    if kind == 1:
        for i in rng.integers(0, n, size=rng.integers(1, 9)):
            out[i] ^= 1 << rng.integers(8)
        return bytes(out)
    at = int(rng.integers(n))
    if kind == 2:
        return bytes(out[:at] + bytes(rng.integers(0, 256, rng.integers(1, 64), np.uint8))
                     + out[at:])
    end = min(n, at + int(rng.integers(1, 200)))
    return bytes(out[:end] + out[at:end] + out[end:])


def fuzz(tmp_path: Path, name: str, good: bytes, load, seed: int) -> int:
    """Run `load` on CASES corruptions of `good`; return how many loaded."""
    rng = np.random.default_rng(seed)
    loaded = 0
    for case in range(CASES):
        path = tmp_path / f"{case}-{name}"
        path.write_bytes(corrupt(good, rng))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                load(path)
            loaded += 1
        except ValueError as err:
            assert str(path) in str(err) or path.name in str(err), (case, err)
    return loaded


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("good")
    rng = np.random.default_rng(0)
    lo = rng.uniform(0, 3, (9, 8, 2)).astype(np.float32)
    save_map(Map("fz", lo, lo + 2, np.zeros((9, 8), np.uint8), (-4, -4)), d / "map.npz")
    make_paths("mini", "all", 2, levels=range(2, 5), show_progress=False).save(d / "p.npz")
    (d / "episodes.jsonl").write_text("".join(json.dumps(EpisodeRecord(
        map="mini", index=i, path=f"p{i}", start=[0, 0, 0], goal=[5, 5], optimal=2,
        success=i % 2 == 0, steps=3, final_distance=1.0, trajectory=[[0, 0, 0]] * 4,
        events=[[1, "trigger"]], waypoints=[], low_level_success=False, low_level_steps=16,
        backend="planner", model="classical-planner", observed="partial", ablation="I",
        multiplier=8.0, image_size=896, region=[0, 0, 5, 5], map_sha256="a" * 64,
        queries=[QueryRecord(step=1, pose=[0.0, 0.0, 0.0], prompt="p", image_sha256=None,
                             answer="x", model="m", latency_s=0.1, prompt_tokens=None,
                             completion_tokens=None, overhead_s=0.01, reask=False,
                             decision="parse_error", waypoint=None, reason="no waypoint")],
    ).to_json()) + "\n" for i in range(12)))
    (d / "store.jsonl").write_text("".join(json.dumps(
        {"v": 1, "key": f"k{i}", "model": "m", "options": {}, "prompt": "p", "image": None,
         "cut_off": False, "response": {"text": "[WAYPOINT]: (1, 2)", "model": "m",
                                        "latency_s": 0.1}}) + "\n" for i in range(8)))
    (d / "metrics.jsonl").write_text("".join(json.dumps(
        {"chunk": i, "env_steps": 4000 * i, "loss": 0.1}) + "\n" for i in range(1, 20)))
    return d


def test_maps(tmp_path, files):
    fuzz(tmp_path, "map.npz", (files / "map.npz").read_bytes(), load_map, seed=1)


def test_path_sets(tmp_path, files):
    fuzz(tmp_path, "p.npz", (files / "p.npz").read_bytes(), PathRecords.load, seed=2)


def test_episodes(tmp_path, files):
    assert fuzz(tmp_path, "episodes.jsonl", (files / "episodes.jsonl").read_bytes(),
                load_episodes, seed=3) > 0  # a cut at a line end is still a valid file


def test_recordings(tmp_path, files):
    fuzz(tmp_path, "store.jsonl", (files / "store.jsonl").read_bytes(), load_store, seed=4)


def test_metrics_never_raise(tmp_path, files):
    """The metrics reader skips what is not a whole row (a torn line): it never raises."""
    assert fuzz(tmp_path, "metrics.jsonl", (files / "metrics.jsonl").read_bytes(),
                read_metrics, seed=5) == CASES


def test_policies(tmp_path):
    from wayfinder_jax.agent.policy import DEFAULT_POLICY

    good = DEFAULT_POLICY.read_bytes()
    rng = np.random.default_rng(6)
    for case in range(CASES // 2):  # 0.8 MB each: fewer cases
        path = tmp_path / f"{case}-policy.msgpack"
        path.write_bytes(corrupt(good, rng))
        try:
            load_policy(path)
        except ValueError as err:
            assert str(path) in str(err), (case, err)
