"""Seeded fuzzing of `wayfinder report` over corrupted run directories (beside the loaders'
fuzz test, tests/world/test_loader_fuzz.py): a field of episodes.jsonl, summary.json or
config.json set to another JSON value or removed, or a file's bytes damaged. Each report
must be written or refused with a one-line ValueError naming the damaged file; never another
exception, and the run's own files are never touched. Bounded: `CASES` cases on a 5-episode
`mini` run (a few seconds)."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from episode_factory import query, write_run_dir
from test_report import mini_episode, read_js

from wayfinder_jax.experiments.report import write_report

CASES = 120
FILES = ("episodes.jsonl", "summary.json", "config.json")
VALUES = (None, -1, 0, 5, 2 ** 70, 1e308, float("nan"), float("inf"), True, "", "abc",
          [], [1], [1, 2], {}, {"a": 1})
"""What a field is set to (NaN and infinity as Python's json writes them)."""


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    asked = [query("accepted", 1.5, 0.1, prompt=10, completion=20, image_sha256="e" * 64,
                   answer="[WAYPOINT]: (3, 4)", waypoint=[3, 4], server="http://a"),
             query("rejected", None, 0.1, reason="occupied", reask=True, waypoint=[1.0, 1.0])]
    records = [mini_episode(f"p{i}", i % 2 == 0, i % 3 == 0, asked if i == 1 else (), index=i,
                            optimal=3 + 4 * i) for i in range(5)]
    run = write_run_dir(tmp_path_factory.mktemp("fuzz") / "run", records)
    return run


def leaves(value, path=()):
    """Every (path, is-a-container) inside a JSON value, the root's children first."""
    items = value.items() if isinstance(value, dict) else enumerate(value) \
        if isinstance(value, list) else ()
    for key, item in items:
        yield path + (key,)
        yield from leaves(item, path + (key,))


def edit_json(value, rng: np.random.Generator):
    """`value` with one field (anywhere inside it) set to one of `VALUES` or removed."""
    paths = list(leaves(value))
    *parent_path, key = paths[rng.integers(len(paths))]
    parent = value
    for k in parent_path:
        parent = parent[k]
    if isinstance(parent, dict) and rng.random() < 0.2:
        del parent[key]
    else:
        parent[key] = VALUES[rng.integers(len(VALUES))]
    return value


def damage(path: Path, rng: np.random.Generator) -> None:
    """One random damage to `path`: a field edit (one line of a JSONL), a cut, flipped bytes."""
    data = path.read_bytes()
    kind = rng.integers(4)
    if kind == 0:
        path.write_bytes(data[:rng.integers(len(data))])
    elif kind == 1:
        out = bytearray(data)
        for i in rng.integers(0, len(data), size=rng.integers(1, 6)):
            out[i] ^= 1 << rng.integers(8)
        path.write_bytes(bytes(out))
    elif path.suffix == ".jsonl":
        lines = data.decode().splitlines()
        k = rng.integers(len(lines))
        lines[k] = json.dumps(edit_json(json.loads(lines[k]), rng))
        path.write_text("".join(line + "\n" for line in lines))
    else:
        path.write_text(json.dumps(edit_json(json.loads(data), rng)))


def snapshot(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*"))
            if p.is_file() and "report" not in p.relative_to(run).parts}


def test_a_corrupted_run_is_reported_or_refused_in_one_line(good_run, tmp_path):
    rng = np.random.default_rng(42)
    written = refused = 0
    for case in range(CASES):
        run = shutil.copytree(good_run, tmp_path / f"run{case}")
        name = FILES[rng.integers(len(FILES))]
        damage(run / name, rng)
        before = snapshot(run)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                index = write_report(run)
        except ValueError as err:
            message = str(err)
            assert "\n" not in message and (name in message or str(run) in message), (
                case, name, message)
            assert not (run / "report").exists(), case
            refused += 1
        else:
            read_js(index.parent / "data" / "index.js", "index")  # strict JSON, no NaN
            written += 1
        assert snapshot(run) == before, case
        shutil.rmtree(run)
    assert written > 10 and refused > 10, (written, refused)  # both sides were reached
