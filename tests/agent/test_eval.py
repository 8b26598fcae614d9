import argparse
import json
import warnings

import jax
import numpy as np
import pytest

from wayfinder_jax.agent.network import QNetwork, init_network
from wayfinder_jax.agent.policy import load_policy, save_policy
from wayfinder_jax.cli import eval as cli_eval
from wayfinder_jax.closedloop.evaluate import LowLevelStore, evaluate_records
from wayfinder_jax.envs.env import WayFinderEnv
from wayfinder_jax.paths.generate import make_paths


@pytest.fixture(scope="module")
def setup(mini_grid, tmp_path_factory):
    records = make_paths("mini", "test", 6, levels=range(2, 7), show_progress=False)
    env_params = WayFinderEnv.make_params(mini_grid, records.to_pathset(mini_grid))
    root = tmp_path_factory.mktemp("eval")
    params = init_network(jax.random.key(0), QNetwork(), "cpu")
    policy_file = save_policy(root / "policy.msgpack", params, {"preset": "cpu"})
    paths_file = root / "mini-test.npz"
    records.save(paths_file)
    return records, env_params, load_policy(policy_file), policy_file, paths_file, root


def plain_flight(policy, env_params, start, goal, limit):
    """One episode on the host, step by step: the argmax of the network on each observation,
    the env's transition. Returns (success, steps, states `(steps + 1,)`, final distance)."""
    import functools

    step = jax.jit(WayFinderEnv.transition)
    observe = jax.jit(functools.partial(WayFinderEnv.observe_history,
                                        goal_frame=policy.goal_frame))
    apply = jax.jit(policy.net.apply)
    _, env_state = WayFinderEnv.reset_to(env_params, start, goal, limit)
    states = [int(env_state.state)]
    while True:
        obs = observe(env_params, env_state.history, env_state.target)
        a = int(np.argmax(apply(policy.params, obs.depth, obs.vector)))
        env_state, _, term, trunc, _ = step(env_state, a, env_params)
        states.append(int(env_state.state))
        if term or trunc:
            xy = np.asarray(env_params.state_xy)[states[-1]]
            miss = float(np.linalg.norm(xy - np.asarray(goal)))
            return bool(term), int(env_state.time), states, miss


@pytest.mark.slow
def test_the_low_level_records_are_a_plain_host_loop(setup, mini_grid):
    """The one loop with the trigger off (7 slots, so slots are refilled) against a host
    loop per episode: outcome, steps, final distance and every pose of the trajectory."""
    from wayfinder_jax.world.grid import poses_of_states

    records, env_params, *_ = setup
    policy = load_policy()  # the shipped one: it reaches some goals, unlike the setup's
    flown = evaluate_records(policy, env_params, mini_grid, records, map_name="mini",
                             split="test", slots=7).episodes
    start = mini_grid.states_of(records.start_x, records.start_y, records.start_heading)
    goal = np.stack([records.goal_x, records.goal_y], 1).astype(np.float32)
    limit = np.ceil(8 * records.optimal).astype(np.int32)
    checked = (0, 7, 13, len(limit) - 1)
    for i in checked:
        success, steps, states, final = plain_flight(policy, env_params, start[i], goal[i],
                                                     limit[i])
        r = flown[i]
        assert (r.success, r.steps, r.final_distance) == (success, steps, round(final, 3))
        assert r.trajectory == poses_of_states(mini_grid.state_xy(), np.asarray(states)
                                               ).astype(int).tolist()
        assert r.queries == r.events == r.waypoints == [] and r.high_level == "none"
    assert {flown[i].success for i in checked} == {True, False}


def test_evaluate_buckets_and_reuses_outcomes(setup, mini_grid, tmp_path):
    records, env_params, policy, *_ = setup
    store = LowLevelStore(tmp_path / "outcomes.jsonl")
    first = evaluate_records(policy, env_params, mini_grid, records, map_name="mini",
                             split="test", store=store)
    summary = first.summary()
    assert summary.episodes == len(first.episodes) == len(records) == 30 and first.reused == 0
    assert set(summary.buckets) == {"<=4", "5-13", ">=14"}
    assert summary.buckets["<=4"].n == 18
    assert summary.buckets[">=14"].value is None
    again = evaluate_records(policy, env_params, mini_grid, records, map_name="mini",
                             split="test", store=store)
    assert again.reused == 30 and again.episodes == first.episodes


@pytest.mark.slow
def test_malformed_stored_outcomes_are_flown_again(setup, mini_grid, tmp_path):
    """A stored `"success": "false"` (a truthy string) once counted as a success."""
    records, env_params, policy, *_ = setup
    store = LowLevelStore(tmp_path / "outcomes.jsonl")
    first = evaluate_records(policy, env_params, mini_grid, records, map_name="mini",
                             split="test", store=store)
    lines = [json.loads(x) for x in store.file.read_text().splitlines()]
    lines[0]["record"]["success"] = "false"
    del lines[1]["record"]["steps"]
    lines[2]["record"]["steps"] = -3
    store.file.write_text("".join(json.dumps(r) + "\n" for r in lines))
    with pytest.warns(UserWarning, match="3 low-level lines are malformed"):
        again = evaluate_records(policy, env_params, mini_grid, records, map_name="mini",
                                 split="test", store=store)
    assert again.reused == 27
    assert [r.success for r in again.episodes] == [r.success for r in first.episodes]


@pytest.mark.slow
def test_eval_cli_json(setup, capsys, tmp_path):
    _, _, _, policy_file, paths_file, _ = setup
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command", required=True)
    cli_eval.register(sub)
    args = parser.parse_args(["eval", "--map", "mini", "--split", "test", "--high-level",
                              "none", "--policy", str(policy_file), "--paths", str(paths_file),
                              "--limit", "10", "--json", "--store",
                              str(tmp_path / "o.jsonl")])
    assert args.run(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    assert summary["episodes"] == 10 and 0 <= summary["success"]["rate"] <= 1
    assert {"format", "success", "episodes", "wall_s", "maps"} <= set(summary)
    per_map = summary["maps"]["mini"]
    assert per_map["success"] == summary["success"] and set(per_map["buckets"]) == {
        "<=4", "5-13", ">=14"}
    assert sum(b["n"] for b in per_map["buckets"].values()) == 10
    assert lines[0].startswith("mini/test high-level none: 10 episodes")


def test_eval_over_seeds_prints_the_mean_and_its_interval(setup, capsys, tmp_path):
    """`--policy A B C` flies each and summarises them over seeds: Student's t from 3
    policies, min-max from 2 (the line says which)."""
    from wayfinder_jax.base.intervals import over_seeds

    _, _, _, first, paths_file, _ = setup
    files = [str(first)]
    for seed in (1, 2):
        params = init_network(jax.random.key(seed), QNetwork(), "cpu")
        files.append(str(save_policy(tmp_path / f"p{seed}.msgpack", params, {"preset": "cpu"})))
    base = ["eval", "--map", "mini", "--split", "test", "--high-level", "none", "--paths",
            str(paths_file), "--json", "--store", str(tmp_path / "o.jsonl"), "--policy"]
    parser = argparse.ArgumentParser()
    cli_eval.register(parser.add_subparsers(dest="command", required=True))
    for n, method in ((3, "t"), (2, "min-max")):
        args = parser.parse_args(base + files[:n])
        assert args.run(args) == 0
        lines = capsys.readouterr().out.strip().splitlines()
        line = json.loads(lines[-1])
        rates = [p["success"]["rate"] for p in line["per_policy"]]
        want = over_seeds(rates)
        assert line["success"]["interval"] == method and line["success"]["seeds"] == n
        assert line["success"]["rate"] == pytest.approx(want["mean"])
        assert line["success"]["ci95"] == pytest.approx([want["lo"], want["hi"]])
        assert [p["policy"] for p in line["per_policy"]] == files[:n]
        assert any(f"mini/test over {n} policies: success" in x and f"({method}, {n} seeds)" in x
                   for x in lines)
    with pytest.raises(ValueError, match="names a file twice"):
        args = parser.parse_args(base + [files[0], files[0]])
        args.run(args)
    with pytest.raises(ValueError, match="is for --high-level none"):
        args = parser.parse_args(base[:6] + ["planner"] + base[7:] + files[:2])
        args.run(args)


def test_store_keys_policy_map_version_region_and_limit(setup, mini_grid, tmp_path):
    import dataclasses

    from wayfinder_jax.agent.greedy import GreedyPolicy

    records, env_params, policy, *_ = setup
    store = LowLevelStore(tmp_path / "outcomes.jsonl")
    kw = dict(map_name="mini", split="test", store=store)
    dqn = evaluate_records(policy, env_params, mini_grid, records, **kw)
    greedy = evaluate_records(GreedyPolicy(), env_params, mini_grid, records, **kw)
    assert dqn.reused == 0 and greedy.reused == 0  # greedy and DQN kept apart
    lines = [json.loads(x) for x in store.file.read_text().splitlines()][30:]
    assert {x["policy"] for x in lines} == {"greedy-v1"}
    assert {r.low_level for r in greedy.episodes} == {"greedy"}
    assert greedy.episodes[0].region == [-20, -20, 20, 20]
    assert [x["limit"] for x in lines] == [8 * int(v) for v in records.optimal]
    assert evaluate_records(GreedyPolicy(), env_params, mini_grid, records, **kw).reused == 30
    # the same map name under another content hash: flown again, with one warning
    edited = dataclasses.replace(mini_grid, map_sha256="ab" * 32)
    with pytest.warns(UserWarning) as caught:
        again = evaluate_records(GreedyPolicy(), env_params, edited, records, **kw)
    assert again.reused == 0 and len(caught) == 1
    text = str(caught[0].message)
    assert mini_grid.map_sha256[:12] in text and "abababababab" in text
    assert evaluate_records(GreedyPolicy(), env_params, mini_grid, records, **kw).reused == 30
    # another step-limit multiplier is another key (no stale outcomes under it: no warning)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert evaluate_records(GreedyPolicy(), env_params, mini_grid, records,
                                multiplier=4.0, **kw).reused == 0


def test_outcomes_flown_on_another_build_of_the_cache_are_not_reused(setup, mini_grid,
                                                                     tmp_path):
    """A rebuilt (or corrupted, then rebuilt) cache once shared the old build's outcomes."""
    import dataclasses

    from wayfinder_jax.agent.greedy import GreedyPolicy

    records, env_params, *_ = setup
    kw = dict(map_name="mini", split="test", store=LowLevelStore(tmp_path / "outcomes.jsonl"))
    evaluate_records(GreedyPolicy(), env_params, mini_grid, records, **kw)
    cache = lambda: [json.loads(x)["cache"] for x in kw["store"].file.read_text().splitlines()]
    assert set(cache()) == {mini_grid.build_stamp}
    rebuilt = dataclasses.replace(mini_grid, build_stamp="0123456789abcdef")
    again = evaluate_records(GreedyPolicy(), env_params, rebuilt, records, **kw)
    assert again.reused == 0
    assert cache()[30:] == ["0123456789abcdef"] * 30
    assert evaluate_records(GreedyPolicy(), env_params, mini_grid, records, **kw).reused == 30


def test_a_store_of_the_older_format_is_refused_naming_it(setup, mini_grid, tmp_path):
    """A format 1 store (one 14-key outcome a line) holds no trajectories: refused, not
    misread or silently flown over."""
    from wayfinder_jax.agent.greedy import GreedyPolicy

    records, env_params, *_ = setup
    old = tmp_path / "outcomes.jsonl"
    old.write_text(json.dumps({"policy": "greedy-v1", "map": "mini", "success": True,
                               "steps": 3, "final_distance": 1.0}) + "\n")
    with pytest.raises(ValueError, match=r"outcomes.jsonl is not a low-level store of format "
                                         r"2 .*delete it or pass another --store"):
        evaluate_records(GreedyPolicy(), env_params, mini_grid, records, map_name="mini",
                         split="test", store=LowLevelStore(old))


def test_summary_intervals_are_goal_clustered_with_wilson_beside():
    """Six paths on two goals, each goal all-or-nothing (3 of 3, 0 of 3): the episodes of a
    goal move together, so the clustered interval is wider than Wilson's over six
    independent episodes; per bucket the same rule (`LowLevelFlight.summary`)."""
    from wayfinder_jax.base.intervals import clustered_wilson, wilson
    from wayfinder_jax.closedloop.evaluate import LowLevelFlight
    from wayfinder_jax.closedloop.records import EpisodeRecord

    success = [True, True, True, False, False, False]
    goals = [[5, 5]] * 3 + [[9, 9]] * 3
    optimal = [3, 3, 6, 3, 6, 6]
    episodes = [EpisodeRecord(map="mini", index=i, path=f"{i},0,0->{g[0]},{g[1]}",
                              start=[i, 0, 0], goal=g, optimal=o, success=s, steps=o,
                              final_distance=0.0, trajectory=[], events=[], queries=[],
                              waypoints=[], low_level_success=s, low_level_steps=o,
                              backend="none", model=None, observed="none", ablation="none",
                              multiplier=8.0, image_size=0, region=[0, 0, 9, 9])
                for i, (s, g, o) in enumerate(zip(success, goals, optimal, strict=True))]
    summary = LowLevelFlight(episodes, 0, 0.0).summary()
    rate = summary.success
    assert (summary.episodes, rate.n, rate.count, rate.value) == (6, 6, 3, 0.5)
    assert rate.ci95 == clustered_wilson([1, 1, 1, 0, 0, 0], [0, 0, 0, 1, 1, 1])
    assert rate.wilson_ci95 == wilson(3, 6)
    (lo, hi), (wlo, whi) = rate.ci95, rate.wilson_ci95
    assert lo < wlo and hi > whi
    short = summary.buckets["<=4"]  # paths 0, 1 (goal 5,5, won) and 3 (goal 9,9, lost)
    assert (short.n, short.value) == (3, 2 / 3)
    assert short.ci95 == clustered_wilson([1, 1, 0], [0, 0, 1])
    empty = summary.buckets[">=14"]
    assert (empty.n, empty.value, empty.ci95, empty.wilson_ci95) == (0, None, None, None)
