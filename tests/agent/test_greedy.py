"""The greedy low level on `mini` (docs/maps.md lists its cells): hand-derived episodes, a
plain NumPy reference, the dispatch, and `wayfinder eval --low-level greedy`."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax.agent.greedy import GreedyPolicy, greedy_actions
from wayfinder_jax.agent.lowlevel import load_low_level_policy, low_level_actions
from wayfinder_jax.cli import main
from wayfinder_jax.closedloop.eval_dir import read_summary
from wayfinder_jax.closedloop.evaluate import fly_episodes, policy_digest
from wayfinder_jax.envs.env import WayFinderEnv, reset_to
from wayfinder_jax.experiments.eval_options import EvalOptions
from wayfinder_jax.experiments.evaluation import default_out, run_label
from wayfinder_jax.paths.generate import make_paths


@pytest.fixture(scope="module")
def env_params(mini_grid):
    records = make_paths("mini", "all", 2, levels=range(2, 4), show_progress=False)
    return WayFinderEnv.make_params(mini_grid, records.to_pathset(mini_grid))


def fly(grid, env_params, start, goal, limit):
    """Actions and (x, y, heading) poses of one greedy episode, stepped one by one."""
    goal = jnp.asarray(goal, jnp.float32)
    _, env_state = reset_to(env_params, grid.state_of(*start), goal, limit)
    act = jax.jit(lambda s: low_level_actions(GreedyPolicy(), env_params,
                                              jax.tree_util.tree_map(lambda a: a[None], s))[0])
    step = jax.jit(WayFinderEnv.transition)
    actions, poses = [], [grid.pose_of(int(env_state.state))]
    while True:
        a = int(act(env_state))
        env_state, _, terminated, truncated, _ = step(env_state, a, env_params)
        actions.append(a)
        poses.append(grid.pose_of(int(env_state.state)))
        if terminated or truncated:
            return actions, poses, bool(terminated)


def test_open_space_goes_straight(mini_grid, env_params):
    # y = 16 is free from x = -20 to 20: forward 32 (action 19) to x = 12, then forward 8 (17)
    # (forward 16 and 32 stop at the bound, x = 20, too: the tie goes to the lowest index).
    actions, poses, ok = fly(mini_grid, env_params, (-20, 16, 0), (20, 16), 40)
    assert ok and actions == [19, 17] and poses == [(-20, 16, 0), (12, 16, 0), (20, 16, 0)]
    # facing away (west, goal east): no move shortens the distance, so rotate clockwise to
    # heading 90 (north), whose strafe right is east: strafe right 32 to 4 m from the goal.
    actions, poses, ok = fly(mini_grid, env_params, (-18, -4, 180), (18, -4), 40)
    assert ok and actions == [0, 7] and poses[1:] == [(-18, -4, 90), (14, -4, 90)]
    # a diagonal goal: forward 32 to (14, 14), 5.66 m away; then strafe left 4 (action 10)
    # and forward 4 (action 16) both end exactly 4 m away: the lower index wins.
    actions, poses, ok = fly(mini_grid, env_params, (-18, 14, 0), (18, 18), 40)
    assert ok and actions == [19, 10] and poses[1:] == [(14, 14, 0), (14, 18, 0)]


def test_dead_end_stalls_and_fails(mini_grid, env_params):
    # the U open to the west (back wall x = 16, y 1..11); goal (20, 6) behind the back wall.
    # Forward 16 (32 ties) stops at (15, 6), 5 m from the goal; from there every move is
    # blocked or leads away, so it rotates until the step limit.
    actions, poses, ok = fly(mini_grid, env_params, (0, 6, 0), (20, 6), 12)
    assert not ok and actions == [18] + [0] * 11
    assert {p[:2] for p in poses[1:]} == {(15, 6)}
    assert [p[2] for p in poses[1:6]] == [0, 270, 180, 90, 0]
    start = jnp.asarray([mini_grid.state_of(0, 6, 0), mini_grid.state_of(-20, 16, 0)])
    out = fly_episodes(GreedyPolicy(), env_params, start, jnp.asarray([[20.0, 6], [20, 16]]),
                       jnp.asarray([12, 40], jnp.int32), slots=2)
    assert out.success.tolist() == [False, True] and out.steps.tolist() == [12, 2]
    assert out.final_distance.tolist() == [5.0, 0.0]


def greedy_reference(next_state, state_xy, states, targets):
    """Plain loops: the lowest-index action of least distance, if it gains > 1e-6 m."""
    actions = []
    for s, t in zip(states, targets, strict=True):
        now = np.sqrt(np.sum((state_xy[s] - t) ** 2, dtype=np.float32))
        best, best_d = 0, np.float32(np.inf)
        for a in range(20):
            d = np.sqrt(np.sum((state_xy[next_state[s, a]] - t) ** 2, dtype=np.float32))
            if d < best_d:
                best, best_d = a, d
        actions.append(best if now - best_d > 1e-6 else 0)
    return np.array(actions)


@pytest.mark.slow
def test_actions_match_a_numpy_reference(mini_grid, env_params):
    rng = np.random.default_rng(0)
    states = rng.integers(0, mini_grid.num_states, 3000).astype(np.int32)
    xy = mini_grid.state_xy()
    targets = (rng.integers(-50, 51, (3000, 2)) / 2).astype(np.float32)  # a 0.5 m lattice
    targets[:200] = xy[states[:200]]  # on the drone: nothing shortens the distance
    want = greedy_reference(mini_grid.next_state, xy, states, targets)
    got = np.asarray(jax.jit(greedy_actions)(env_params, jnp.asarray(states),
                                             jnp.asarray(targets)))
    np.testing.assert_array_equal(got, want)
    assert (want[:200] == 0).all() and len(np.unique(want)) >= 15  # the test can tell
    env = jax.vmap(reset_to, in_axes=(None, 0, 0, None))(env_params, jnp.asarray(states),
                                                         jnp.asarray(targets), 10)[1]
    np.testing.assert_array_equal(low_level_actions(GreedyPolicy(), env_params, env), want)


def test_digest_dispatch_and_errors():
    assert policy_digest(GreedyPolicy()) == "greedy-v1"
    assert jax.tree_util.tree_leaves(GreedyPolicy()) == [] and GreedyPolicy().preset == "cpu"
    with pytest.raises(ValueError, match="unknown low-level policy type"):
        low_level_actions(object(), None, None)
    with pytest.raises(ValueError, match="greedy low level has none"):
        load_low_level_policy("greedy", "policy.msgpack")
    with pytest.raises(ValueError, match="unknown low level 'astar'"):
        load_low_level_policy("astar")


@pytest.fixture(scope="module")
def paths_file(tmp_path_factory, mini_grid):
    path = tmp_path_factory.mktemp("greedy-paths") / "mini_all.npz"
    make_paths("mini", "all", 4, levels=range(2, 7), show_progress=False).save(path)
    return path


def eval_args(paths_file, tmp_path, *extra):
    return ["eval", "--map", "mini", "--paths", str(paths_file), "--split", "all", "--json",
            "--store", str(tmp_path / "low.jsonl"), "--quiet", *extra]


@pytest.mark.slow
def test_eval_cli_low_level_greedy(paths_file, tmp_path, capsys, mini_grid):
    from wayfinder_jax.paths.records import PathRecords

    assert main(eval_args(paths_file, tmp_path, "--low-level", "greedy")) == 0
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])
    assert out[0].startswith("mini/all high-level none low-level greedy: 20 episodes")
    assert summary["low_level"] == "greedy" and summary["label"] == "greedy"
    records = PathRecords.load(paths_file)
    params = WayFinderEnv.make_params(mini_grid, records.to_pathset(mini_grid))
    direct = fly_episodes(GreedyPolicy(), params, jnp.asarray(mini_grid.states_of(
        records.start_x, records.start_y, records.start_heading)),
        jnp.asarray(np.stack([records.goal_x, records.goal_y], 1), jnp.float32),
        jnp.asarray(np.ceil(8 * records.optimal), jnp.int32), slots=20)
    assert summary["episodes"] == 20
    assert summary["success"]["rate"] == pytest.approx(float(np.mean(direct.success)))
    stored = [json.loads(s) for s in (tmp_path / "low.jsonl").read_text().splitlines()]
    assert {r["policy"] for r in stored} == {"greedy-v1"}

    # under the planner: its own label, row and directory; the DQN rows stay apart
    run = tmp_path / "run"
    assert main(eval_args(paths_file, tmp_path, "--low-level", "greedy", "--high-level",
                          "planner", "--out", str(run), "--no-figures")) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["label"] == "planner+greedy" and line["low_level"] == "greedy"
    rows = read_summary(run).rows
    assert [r.label for r in rows] == ["greedy", "planner+greedy"]
    assert rows[0].summary.success.value == summary["success"]["rate"]
    episodes = [json.loads(s) for s in (run / "episodes.jsonl").read_text().splitlines()]
    assert len(episodes) == 20 and {e["low_level"] for e in episodes} == {"greedy"}
    assert "| greedy |" in (run / "tables.md").read_text()
    assert main(eval_args(paths_file, tmp_path, "--low-level", "greedy", "--policy", "x")) == 2
    assert "greedy low level has none" in capsys.readouterr().err


def test_labels_and_default_dirs_carry_the_low_level():
    options = EvalOptions(maps=("mini",), high_level="planner")
    assert run_label(None, "planner") == "planner"
    assert run_label(None, "planner", "greedy") == "planner+greedy"
    assert str(default_out(options, run_label(None, "planner", "greedy"))) == (
        "runs/eval/planner-greedy-partial-I-test")
    assert str(default_out(options, run_label(None, "planner"))) == (
        "runs/eval/planner-partial-I-test")
