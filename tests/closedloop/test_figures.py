"""Closed-loop figures and `wayfinder show`: the replayed state maps are the ones the loop
sent, byte for byte."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import numpy as np
import pytest

from wayfinder_jax.agent.policy import load_policy
from wayfinder_jax.base.config import get_preset
from wayfinder_jax.cli import main
from wayfinder_jax.closedloop.driver import Flight, run_wayfinder
from wayfinder_jax.closedloop.figures import (
    TRIGGER_RGB,
    VIEW_START_RGB,
    episode_figure,
    query_image,
    replay_global_map,
    trajectory_figure,
)
from wayfinder_jax.closedloop.records import EpisodeRecord
from wayfinder_jax.closedloop.settings import WayFinderConfig
from wayfinder_jax.envs.env import WayFinderEnv
from wayfinder_jax.highlevel.llm import LLMResponse
from wayfinder_jax.highlevel.planner import PlannerClient
from wayfinder_jax.highlevel.raytrace import empty_map, raytrace_update
from wayfinder_jax.paths.generate import make_paths


class RejectEveryOther:
    """The planner, except that with an even number of attempted waypoints it proposes the
    robot's own cell (rejected as too close): every trigger then gets a re-ask."""

    backend = "reject-every-other"
    model = "classical-planner"

    def __init__(self):
        self.planner = PlannerClient()

    def query(self, prompt, image_png, *, context=None):
        if len(context.attempted) % 2 == 0:
            x, y = context.pose[:2]
            return LLMResponse(text=f"[STRATEGY]: stay. [WAYPOINT]: ({x:g}, {y:g})",
                               model=self.model, latency_s=0.0)
        return self.planner.query(prompt, image_png, context=context)


def _as_logged(results: list[EpisodeRecord]) -> list[EpisodeRecord]:
    """Records as a run's episodes.jsonl holds them (a JSON round trip)."""
    return [EpisodeRecord.from_json(json.loads(json.dumps(r.to_json()))) for r in results]


@pytest.fixture(scope="module")
def runs(mini_grid):
    """Records of 40 mini paths: released retry with the planner, and re-ask with
    `RejectEveryOther` (rejected waypoints in the attempted list). The default slots, so
    the device loop is the one a `wayfinder eval` of up to 64 paths compiles."""
    records = make_paths("mini", "all", 8, levels=range(2, 7), show_progress=False)
    params = WayFinderEnv.make_params(mini_grid, records.to_pathset(mini_grid))
    policy = load_policy()
    plain = run_wayfinder(policy, params, mini_grid, records, PlannerClient(),
                          WayFinderConfig(), Flight(show_progress=False))
    reask = run_wayfinder(policy, params, mini_grid, records, RejectEveryOther(),
                          WayFinderConfig(retry="reask"), Flight(show_progress=False))
    return {"plain": _as_logged(plain), "reask": _as_logged(reask)}


def _with_triggers(records: list[EpisodeRecord]) -> EpisodeRecord:
    return max(records, key=lambda r: (len(r.events), r.index))


def test_query_images_are_the_ones_the_loop_sent(runs, mini_grid, mini_map):
    reask = [q for r in runs["reask"] for q in r.queries]
    assert any(q.reask for q in reask) and any(q.decision == "rejected" for q in reask)
    checked = 0
    for records in runs.values():
        for record in records:
            for k, q in enumerate(record.queries):
                png = query_image(mini_grid, mini_map, record, k)
                assert hashlib.sha256(png).hexdigest() == q.image_sha256, (record.path, k)
                checked += 1
    assert checked >= 20


def test_replay_equals_a_frame_by_frame_loop(runs, mini_grid):
    record = max(runs["plain"], key=lambda r: r.steps)
    r = mini_grid.region
    camera = get_preset(mini_grid.preset).camera
    expected = empty_map((r.x1 - r.x0 + 1, r.y1 - r.y0 + 1))
    for x, y, heading in record.trajectory:
        depth = mini_grid.depth[mini_grid.state_of(x, y, heading)]
        expected = raytrace_update(expected, depth, (x, y, heading), camera, (r.x0, r.y0))
    got = replay_global_map(mini_grid, record, record.steps)
    assert got.dtype == np.int8 and got.shape == expected.shape
    np.testing.assert_array_equal(got, np.asarray(expected))
    with pytest.raises(ValueError, match="step 99999 is out of range"):
        replay_global_map(mini_grid, record, 99999)


def test_query_image_errors(runs, mini_grid, mini_map):
    record = _with_triggers(runs["plain"])
    n = len(record.queries)
    with pytest.raises(ValueError, match=f"query {n} is out of range.*has {n} queries"):
        query_image(mini_grid, mini_map, record, n)
    with pytest.raises(ValueError, match="sent no image .*ablation VI"):
        query_image(mini_grid, mini_map, replace(record, ablation="VI"), 0)
    with pytest.raises(ValueError, match="ran on region"):
        query_image(mini_grid, mini_map, replace(record, region=[-20, -20, 10, 10]), 0)


def test_trajectory_figure_is_deterministic_with_markers(runs, mini_map):
    records = runs["reask"]
    figure = trajectory_figure(mini_map, records)
    assert figure.width == 41 * 24 and figure.height > figure.width  # legend strip below
    assert figure.tobytes() == trajectory_figure(mini_map, records).tobytes()
    assert trajectory_figure(mini_map, records, scale=10, max_episodes=3).width == 410

    record = _with_triggers(records)
    x0, _, _, y1 = record.region
    scale = 12
    pixels = np.asarray(trajectory_figure(mini_map, [record], scale=scale))
    t = next(t for t, kind in record.events if kind == "trigger")
    for (x, y, _), colour in ((record.trajectory[t], TRIGGER_RGB),
                              (record.trajectory[0], VIEW_START_RGB)):
        u, v = int((x - x0 + 0.5) * scale), int((y1 - y + 0.5) * scale)
        assert tuple(pixels[v, u]) == colour
    with pytest.raises(ValueError, match="no episode records"):
        trajectory_figure(mini_map, [])


def test_episode_figure(runs, mini_grid, mini_map):
    record = _with_triggers(runs["plain"])
    figure = episode_figure(mini_grid, mini_map, record)
    assert figure.tobytes() == episode_figure(mini_grid, mini_map, record).tobytes()
    assert 800 <= max(figure.size) <= 1300
    assert (np.asarray(figure) == TRIGGER_RGB).all(-1).any()


def test_show_cli(runs, tmp_path, capsys):
    records = runs["reask"]
    run = tmp_path / "run"
    run.mkdir()
    (run / "episodes.jsonl").write_text("".join(json.dumps(r.to_json()) + "\n" for r in records))
    record = _with_triggers(records)
    i = record.index
    assert main(["show", str(run), str(i), "--query", "1"]) == 0
    out = capsys.readouterr().out
    png = (run / f"episode_{i}_query1.png").read_bytes()
    assert hashlib.sha256(png).hexdigest() == record.queries[1].image_sha256
    assert (run / f"episode_{i}.png").stat().st_size > 0
    assert f"wrote {run / f'episode_{i}.png'}" in out
    assert f"episode {i} {record.path}" in out and f"{len(record.queries)} queries" in out

    figs = tmp_path / "figs"
    assert main(["show", str(run / "episodes.jsonl"), "--out", str(figs), "--",
                 records[0].path]) == 0
    assert (figs / f"episode_{records[0].index}.png").exists()
    capsys.readouterr()

    bad = [([str(tmp_path / "missing"), "0"], "no episode records at"),
           ([str(run), "999"], "episode '999' is not in the records"),
           ([str(run), "1,2,3->4,5"], "is not in the records"),
           ([str(run), str(i), "--query", "99", "--out", str(tmp_path / "none")],
            "query 99 is out of range")]
    for argv, message in bad:
        assert main(["show", *argv]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "none").exists()  # nothing written when the query is bad
    (tmp_path / "a-file").write_text("x")
    assert main(["show", str(run), str(i), "--out", str(tmp_path / "a-file")]) == 2
    assert "is a file, not a directory" in capsys.readouterr().err
    torn = tmp_path / "torn"
    torn.mkdir()
    whole = record.to_json()
    (torn / "episodes.jsonl").write_text(json.dumps(whole) + "\n[1, 2]\n")
    assert main(["show", str(torn), str(i)]) == 2
    assert ("episodes.jsonl: line 2 is valid JSON but not an episode record (not an object "
            "but a list)") in capsys.readouterr().err
    partial = {k: v for k, v in whole.items() if k not in ("trajectory", "events")}
    (torn / "episodes.jsonl").write_text(json.dumps(partial) + "\n")
    assert main(["show", str(torn), str(i)]) == 2  # once a KeyError traceback
    assert "line 1 is valid JSON but not an episode record (no field 'trajectory')" in (
        capsys.readouterr().err)


def test_show_finds_episodes_of_a_multi_map_run():
    from episode_factory import record

    from wayfinder_jax.cli.show import find_episode

    records = [record("0,0,0->5,5", True, 4, True, 4, map="blocks", index=3),
               record("1,1,0->6,6", True, 4, True, 4, map="city", index=3)]
    with pytest.raises(ValueError, match="several maps.*pass --map"):
        find_episode(records, "3")
    assert find_episode(records, "1,1,0->6,6").map == "city"
    assert find_episode(records[1:], "3").map == "city"
