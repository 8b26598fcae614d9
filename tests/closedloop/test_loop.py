"""The closed loop on `mini`: trigger, freeze, answer, waypoint, back to the goal."""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from wayfinder_jax.agent.policy import load_policy
from wayfinder_jax.closedloop.driver import Flight, LoopAborted, run_wayfinder
from wayfinder_jax.closedloop.evaluate import evaluate_records
from wayfinder_jax.closedloop.settings import WayFinderConfig
from wayfinder_jax.envs.env import WayFinderEnv
from wayfinder_jax.highlevel.llm import LLMConnectionError, LLMResponse
from wayfinder_jax.highlevel.planner import PlannerClient
from wayfinder_jax.paths.generate import make_paths

REPO = Path(__file__).resolve().parents[2]


class FunctionClient:
    """Answers `fn(prompt, context)`; counts calls; raises what `fn` raises."""

    model = "scripted"

    def __init__(self, fn):
        self.fn, self.calls = fn, 0
        self._lock = threading.Lock()

    def query(self, prompt, image_png, *, context=None):
        with self._lock:
            self.calls += 1
        return LLMResponse(text=self.fn(prompt, context), model=self.model, latency_s=0.001)


@pytest.fixture(scope="module")
def setup(mini_map, mini_grid):
    records = make_paths(mini_map, "all", 12, levels=range(2, 7), show_progress=False)
    policy = load_policy()
    params = WayFinderEnv.make_params(mini_grid, records.to_pathset(mini_grid))
    low = evaluate_records(policy, params, mini_grid, records, map_name="mini", split="all")
    return mini_map, mini_grid, records, policy, params, low.episodes


def run(setup, client, **config):
    world, grid, records, policy, params, _ = setup
    return run_wayfinder(policy, params, grid, records, client,
                         WayFinderConfig(**{"slots": 16, **config}),
                         Flight(world=world, show_progress=False))


@pytest.fixture(scope="module")
def planner_run(setup):
    return run(setup, PlannerClient())


def fingerprint(results) -> str:
    return hashlib.sha256(json.dumps(
        [[r.trajectory, [(q.step, q.answer, q.image_sha256, q.decision)
                            for q in r.queries]] for r in results]).encode()).hexdigest()


@pytest.mark.slow
def test_a_trigger_that_never_fires_flies_the_low_level_records(setup):
    """The one loop, trigger on but never firing, against the same loop with the trigger
    statically off (the low level's records, themselves checked against a plain host loop
    in tests/agent/test_eval.py): the same trajectory, step for step."""
    low = setup[5]
    results = run(setup, PlannerClient(), epsilon_m=-1.0)  # progress >= 0 never < -1
    assert [r.trajectory for r in results] == [r.trajectory for r in low]
    assert [(r.success, r.steps, r.final_distance) for r in results] == [
        (r.success, r.steps, r.final_distance) for r in low]
    assert all(not r.queries and not r.events for r in results)
    assert sum(r.success for r in low) == 46  # the shipped policy on these 60 mini paths


def test_the_low_level_program_holds_no_trigger_work(mini_grid):
    """The static switch: with the trigger off (`LOW_LEVEL`) the traced loop has no stall
    window push, trigger or event write, so it is a smaller program than the loop with the
    trigger on over the same fully observed map (no ray tracing in either)."""
    import jax

    from wayfinder_jax.agent.greedy import GreedyPolicy
    from wayfinder_jax.closedloop.rollout import (
        LOW_LEVEL,
        Episodes,
        LoopStatics,
        advance,
        init_loop,
    )

    records = make_paths("mini", "all", 1, levels=range(2, 4), show_progress=False)
    params = WayFinderEnv.make_params(mini_grid, records.to_pathset(mini_grid))
    episodes = Episodes.make(mini_grid.states_of(records.start_x, records.start_y,
                                                 records.start_heading),
                             np.stack([records.goal_x, records.goal_y], 1),
                             8 * records.optimal)
    on = LoopStatics.of(WayFinderConfig(observed="full"), mini_grid)
    assert on.map_shape is None and on.trigger and not LOW_LEVEL.trigger

    def program(statics):
        slots, out = init_loop(statics, params, episodes, 2)
        traced = jax.make_jaxpr(lambda s, o: advance(GreedyPolicy(), params, episodes, s, o,
                                                     statics))(slots, out)
        return str(traced)

    low, full = program(LOW_LEVEL), program(on)
    assert len(low.splitlines()) < 0.9 * len(full.splitlines())
    # the events array (int8 (P, T)) is written only with the trigger on
    assert full.count("scatter") > low.count("scatter")


@pytest.mark.slow
def test_garbage_answers_change_nothing_but_are_recorded(setup):
    low = setup[5]
    client = FunctionClient(lambda p, c: "I would go north-east, around the fence.")
    results = run(setup, client, max_queries=4)  # the re-ask test's loop: one compile
    assert [r.steps for r in results] == [r.steps for r in low]
    queries = [q for r in results for q in r.queries]
    assert queries and client.calls == len(queries)
    assert {q.decision for q in queries} == {"parse_error"}
    assert max(len(r.queries) for r in results) == 4  # the cap
    for r in results:  # released: the trigger fires again on the next step, still stalled
        steps = [q.step for q in r.queries]
        assert steps == sorted(steps) and len(set(steps)) == len(steps)
        assert [t for t, e in r.events if e == "trigger"] == steps


@pytest.mark.slow
def test_planner_run_rules(setup, planner_run):
    _, _, records, _, _, low = setup
    n_window = WayFinderConfig().window
    accepted = 0
    for i, r in enumerate(planner_run):
        assert r.steps <= math.ceil(8 * records.optimal[i])  # L stays 8 x optimal
        assert len(r.trajectory) == r.steps + 1  # waiting costs no steps
        assert r.success == (math.dist(r.trajectory[-1][:2], (records.goal_x[i],
                                                                   records.goal_y[i])) <= 4)
        triggers = [t for t, e in r.events if e == "trigger"]
        assert [q.step for q in r.queries] == triggers
        for q in r.queries:
            if q.decision != "accepted":
                continue
            accepted += 1
            x, y = q.waypoint
            later = [t for t in triggers if t > q.step]
            # accepted: history and window restart, so no trigger for N steps (the pause)
            assert not later or later[0] >= q.step + n_window
            reached = [t for t, e in r.events if e == "waypoint_reached" and t > q.step]
            if reached and (not later or reached[0] < later[0]):
                px, py, _ = r.trajectory[reached[0]]
                assert math.hypot(px - x, py - y) <= 4.0
                assert all(math.hypot(p[0] - x, p[1] - y) > 4.0
                           for p in r.trajectory[q.step:reached[0]])
    assert accepted > 5
    ll = np.array([r.success for r in low])
    wf = np.array([r.success for r in planner_run])
    # the planner recovers some low-level failures on mini and loses no success (the policy
    # shipped since issue 24: 2 of its 14 recovered, none lost; the 2026-12-14 policy: 3 of
    # 16). The floor follows the shipped policy: a new one is measured, and the notes say so.
    assert (wf & ~ll).sum() >= 2
    assert not (ll & ~wf).any()


@pytest.mark.slow
def test_results_do_not_depend_on_slot_count(setup, planner_run):
    """16 slots refilled as episodes end, against the default slots (every episode in one
    round: the device loop `wayfinder eval` compiles, so no compile of its own)."""
    assert fingerprint(run(setup, PlannerClient(), slots=WayFinderConfig().slots)) == \
        fingerprint(planner_run)


@pytest.mark.slow
def test_reask_with_the_reason(setup):
    planner = PlannerClient()

    def answer(prompt, ctx):
        if "previous answer was rejected" in prompt:
            return planner.query(prompt, None, context=ctx).text
        return "[WAYPOINT]: (9999, 9999)"

    results = run(setup, FunctionClient(answer), retry="reask", max_queries=4)
    pairs = 0
    for r in results:
        qs = r.queries
        for first, second in zip(qs[::2], qs[1::2], strict=False):
            assert first.decision == "rejected" and first.reason == "out of bounds"
            assert not first.reask and second.reask and second.step == first.step
            assert "(9999, 9999) is out of bounds" in second.prompt
            pairs += 1
    assert pairs > 5


@pytest.mark.slow
def test_dead_server_aborts_after_saving_finished_episodes(setup, planner_run):
    planner = PlannerClient()
    budget = {"left": 12}

    def answer(prompt, ctx):
        budget["left"] -= 1
        if budget["left"] < 0:
            raise LLMConnectionError("connection refused by 127.0.0.1:11434")
        return planner.query(prompt, None, context=ctx).text

    world, grid, records, policy, params, _ = setup
    saved = []
    with pytest.raises(LoopAborted, match="connection refused"):
        run_wayfinder(policy, params, grid, records, FunctionClient(answer),
                      WayFinderConfig(slots=16, max_in_flight=1),
                      Flight(world=world, on_episode=saved.append, show_progress=False))
    assert saved
    by_index = {r.index: r for r in planner_run}
    for r in saved:  # what was saved is whole and the same as an uninterrupted run
        assert r.trajectory == by_index[r.index].trajectory


@pytest.mark.slow
def test_fully_observed_uses_the_ground_truth(setup):
    seen = []

    def answer(prompt, ctx):
        seen.append(ctx.global_map)
        return "[WAYPOINT]: (0, 0)"

    results = run(setup, FunctionClient(answer), observed="full", max_queries=1)
    world = setup[0]
    # the ray tracer's (1, 7) m band: anything in it is an obstacle, as on the traced map
    truth = ((world.hi > world.lo) & (world.lo < 7.0) & (world.hi > 1.0)).any(-1)
    assert (truth & ~world.blocked()).any()  # mini has low obstacles the flight band ignores
    assert seen and all(np.array_equal(g, truth.astype(np.int8)) for g in seen)
    assert all("fully observed" in q.prompt for r in results for q in r.queries)


@pytest.mark.slow
def test_two_devices_give_the_same_trajectories(planner_run, tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               PYTHONPATH=str(REPO))
    here = str(Path(__file__).parent)
    script = (
        f"import sys, jax\nsys.path.insert(0, {here!r})\n"
        "from test_loop import setup_plain, fingerprint\n"
        "from wayfinder_jax.highlevel.planner import PlannerClient\n"
        "from wayfinder_jax.closedloop.rollout import advance\n"
        "assert len(jax.local_devices()) == 2\n"
        "print(fingerprint(setup_plain(PlannerClient())))\n"
        "print(advance._cache_size())\n")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=300, check=True)
    *_, trajectories, programs = out.stdout.split()
    assert trajectories == fingerprint(planner_run)
    assert programs == "1"  # every round's slots laid out alike: one compiled device loop


def setup_plain(client):
    """The module fixture's planner run, outside pytest (for the two-device subprocess)."""
    from wayfinder_jax.world.grid import load_grid
    from wayfinder_jax.world.maps import load_map

    world = load_map("mini")
    grid = load_grid(world, "cpu", show_progress=False)
    records = make_paths(world, "all", 12, levels=range(2, 7), show_progress=False)
    params = WayFinderEnv.make_params(grid, records.to_pathset(grid))
    return run_wayfinder(load_policy(), params, grid, records, client,
                         WayFinderConfig(slots=16), Flight(world=world, show_progress=False))


WAITING_MAPS_CHECK = """
import numpy as np, jax, jax.numpy as jnp
from wayfinder_jax.closedloop.driver import waiting_maps
from wayfinder_jax.base.devices import shard_tree
maps = np.random.default_rng(0).integers(-1, 2, (12, 9, 7), dtype=np.int8)
on_devices = shard_tree(jnp.asarray(maps))
print(len(on_devices.sharding.device_set))
for waiting in ([0], [11], [5, 6], [0, 1, 2, 3, 4], [1, 6, 7, 11], list(range(12))):
    got = waiting_maps(on_devices, np.asarray(waiting))
    assert got.shape == (len(waiting), 9, 7) and np.array_equal(got, maps[waiting]), waiting
print("ok")
"""


def test_waiting_maps_are_the_waiting_slots_maps():
    """Only the waiting slots' maps leave the devices, each from the device that holds it:
    the same rows as the whole array's, for one slot, all slots, runs that straddle the
    devices' halves and counts that are not powers of two; here on this process's one
    device, and on two in a subprocess."""
    exec(WAITING_MAPS_CHECK, {"print": lambda *a: None})
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", WAITING_MAPS_CHECK], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["2", "ok"]
