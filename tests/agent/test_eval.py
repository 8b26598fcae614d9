import argparse
import json
import warnings

import jax
import numpy as np
import pytest

from wayfinder_jax.agent.evaluate import OutcomeStore, evaluate_records, run_episodes
from wayfinder_jax.agent.network import QNetwork, init_network
from wayfinder_jax.agent.policy import load_policy, save_policy
from wayfinder_jax.cli import eval as cli_eval
from wayfinder_jax.env import WayFinderEnv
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


@pytest.mark.slow
def test_run_episodes_matches_a_plain_loop(setup, mini_grid):
    records, env_params, policy, *_ = setup
    ps = records.to_pathset(mini_grid)
    limit = np.ceil(8 * np.asarray(ps.optimal)).astype(np.int32)
    out = run_episodes(policy, env_params, ps.start, ps.goal, limit, slots=7)
    step = jax.jit(WayFinderEnv.transition)
    observe = jax.jit(WayFinderEnv.observe_history)
    apply = jax.jit(policy.net.apply)
    for i in (0, len(limit) - 1):  # spot-check against a plain loop
        obs, st = WayFinderEnv.reset_to(env_params, ps.start[i], ps.goal[i], limit[i])
        while True:
            a = int(np.argmax(apply(policy.params, obs.depth, obs.vector)))
            st, _, term, trunc, _ = step(st, a, env_params)
            obs = observe(env_params, st.history, st.target)
            if term or trunc:
                break
        assert bool(out["success"][i]) == bool(term) and int(out["steps"][i]) == int(st.time)


def test_evaluate_buckets_and_reuses_outcomes(setup, mini_grid, tmp_path):
    records, env_params, policy, *_ = setup
    store = OutcomeStore(tmp_path / "outcomes.jsonl")
    first = evaluate_records(policy, env_params, mini_grid, records, map_name="mini",
                             split="test", store=store)
    assert first["episodes"] == len(records) == 30 and first["reused"] == 0
    assert set(first["buckets"]) == {"<=4", "5-13", ">=14"}
    assert first["buckets"]["<=4"]["episodes"] == 18
    assert first["buckets"][">=14"]["success_rate"] is None
    again = evaluate_records(policy, env_params, mini_grid, records, map_name="mini",
                             split="test", store=store)
    assert again["reused"] == 30 and again["success_rate"] == first["success_rate"]


@pytest.mark.slow
def test_malformed_stored_outcomes_are_flown_again(setup, mini_grid, tmp_path):
    """A stored `"success": "false"` (a truthy string) once counted as a success."""
    records, env_params, policy, *_ = setup
    store = OutcomeStore(tmp_path / "outcomes.jsonl")
    first = evaluate_records(policy, env_params, mini_grid, records, map_name="mini",
                             split="test", store=store)
    lines = [json.loads(x) for x in store.path.read_text().splitlines()]
    lines[0]["success"] = "false"
    del lines[1]["steps"]
    lines[2]["steps"] = -3
    store.path.write_text("".join(json.dumps(r) + "\n" for r in lines))
    with pytest.warns(UserWarning, match="3 outcome lines are malformed"):
        again = evaluate_records(policy, env_params, mini_grid, records, map_name="mini",
                                 split="test", store=store)
    assert again["reused"] == 27 and again["success_rate"] == first["success_rate"]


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
    from wayfinder_jax.intervals import over_seeds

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
    store = OutcomeStore(tmp_path / "outcomes.jsonl")
    kw = dict(map_name="mini", split="test", store=store)
    dqn = evaluate_records(policy, env_params, mini_grid, records, **kw)
    greedy = evaluate_records(GreedyPolicy(), env_params, mini_grid, records, **kw)
    assert dqn["reused"] == 0 and greedy["reused"] == 0  # greedy and DQN kept apart
    assert {o["policy"] for o in greedy["outcomes"]} == {"greedy-v1"}
    assert greedy["outcomes"][0]["region"] == [-20, -20, 20, 20]
    assert [o["limit"] for o in greedy["outcomes"]] == [8 * int(v) for v in records.optimal]
    assert evaluate_records(GreedyPolicy(), env_params, mini_grid, records, **kw)[
        "reused"] == 30
    # the same map name under another content hash: flown again, with one warning
    edited = dataclasses.replace(mini_grid, map_sha256="ab" * 32)
    with pytest.warns(UserWarning) as caught:
        again = evaluate_records(GreedyPolicy(), env_params, edited, records, **kw)
    assert again["reused"] == 0 and len(caught) == 1
    text = str(caught[0].message)
    assert mini_grid.map_sha256[:12] in text and "abababababab" in text
    assert evaluate_records(GreedyPolicy(), env_params, mini_grid, records, **kw)[
        "reused"] == 30
    # another step-limit multiplier is another key (no stale outcomes under it: no warning)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert evaluate_records(GreedyPolicy(), env_params, mini_grid, records,
                                multiplier=4.0, **kw)["reused"] == 0


def test_outcomes_flown_on_another_build_of_the_cache_are_not_reused(setup, mini_grid,
                                                                     tmp_path):
    """A rebuilt (or corrupted, then rebuilt) cache once shared the old build's outcomes."""
    import dataclasses

    from wayfinder_jax.agent.greedy import GreedyPolicy

    records, env_params, *_ = setup
    kw = dict(map_name="mini", split="test", store=OutcomeStore(tmp_path / "outcomes.jsonl"))
    first = evaluate_records(GreedyPolicy(), env_params, mini_grid, records, **kw)
    assert {o["cache"] for o in first["outcomes"]} == {mini_grid.build_stamp}
    rebuilt = dataclasses.replace(mini_grid, build_stamp="0123456789abcdef")
    again = evaluate_records(GreedyPolicy(), env_params, rebuilt, records, **kw)
    assert again["reused"] == 0
    assert {o["cache"] for o in again["outcomes"]} == {"0123456789abcdef"}
    assert evaluate_records(GreedyPolicy(), env_params, mini_grid, records, **kw)[
        "reused"] == 30
