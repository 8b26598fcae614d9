"""The episode scheduler against a plain Python queue, step by step."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax.envs.episode_pool import Pool, queue_order


def reference(limits, slots, done_steps):
    """Slot contents after each round of a plain queue: longest limit first (ties by
    index); finished slots, in slot order, take the next episodes; -1 = empty."""
    queue = sorted(range(len(limits)), key=lambda i: (-limits[i], i))
    held = [queue.pop(0) if queue else -1 for _ in range(slots)]
    rounds = []
    for done in done_steps:
        held = [(queue.pop(0) if queue else -1) if d and h >= 0 else h
                for h, d in zip(held, done, strict=True)]
        rounds.append(list(held))
    return rounds


@pytest.mark.parametrize("seed, n, slots", [(0, 13, 4), (1, 3, 5), (2, 40, 8), (3, 1, 1)])
def test_pool_hands_out_episodes_as_a_plain_queue(seed, n, slots):
    rng = np.random.default_rng(seed)
    limits = rng.integers(1, 6, n)  # many ties
    order = queue_order(limits)
    assert list(np.asarray(order)) == sorted(range(n), key=lambda i: (-limits[i], i))
    pool = Pool.start(order, slots)
    done_steps = [rng.random(slots) < 0.4 for _ in range(3 * n + 5)]
    seen = set(int(e) for e in np.asarray(pool.episode) if e < n)
    for done, want in zip(done_steps, reference(list(limits), slots, done_steps),
                          strict=True):
        pool, loaded = pool.refill(order, jnp.asarray(done) & pool.active)
        got = [int(e) if e < n else -1 for e in np.asarray(pool.episode)]
        assert got == want
        seen |= {e for e, was in zip(got, np.asarray(loaded), strict=True) if was}
    assert seen == set(range(n)) and not np.asarray(pool.active).any()


def test_scatter_writes_only_where_asked_and_drops_empty_slots():
    pool = Pool.start(queue_order(jnp.array([3, 9, 5])), 4)  # slots hold 1, 2, 0, empty
    assert list(np.asarray(pool.episode)) == [1, 2, 0, 3]
    out = pool.scatter(jnp.zeros(3, jnp.int32), jnp.array([True, False, True, True]),
                       jnp.array([10, 20, 30, 40]))
    assert list(np.asarray(out)) == [30, 10, 0]  # slot 1 not asked, slot 3 empty: dropped


def test_padding_rounds_counts_up_and_adds_limit_zero_copies():
    from wayfinder_jax.envs.episode_pool import PAD_TO, pad_episodes, padded_count

    assert [padded_count(n) for n in (1, PAD_TO, PAD_TO + 1, 1110)] == [
        PAD_TO, PAD_TO, 2 * PAD_TO, 1152]
    start, goal, limit = pad_episodes(np.array([7, 8]), np.array([[1.0, 2.0], [3.0, 4.0]]),
                                      np.array([5, 9], np.int32), 4)
    assert list(start) == [7, 8, 7, 7] and list(limit) == [5, 9, 0, 0]
    assert goal.tolist() == [[1.0, 2.0], [3.0, 4.0], [1.0, 2.0], [1.0, 2.0]]


def test_nearby_counts_share_one_program_and_keep_their_outcomes(mini_grid):
    from wayfinder_jax.agent.greedy import GreedyPolicy
    from wayfinder_jax.closedloop.evaluate import evaluate_records
    from wayfinder_jax.closedloop.rollout import advance
    from wayfinder_jax.envs.env import WayFinderEnv
    from wayfinder_jax.paths.generate import make_paths

    records = make_paths("mini", "all", 4, levels=range(2, 7), show_progress=False)
    params = WayFinderEnv.make_params(mini_grid, records.to_pathset(mini_grid))
    runs = [evaluate_records(GreedyPolicy(), params, mini_grid, records.take(np.arange(n)),
                             map_name="mini", split="x") for n in (7, 20, 13)]
    before = advance._cache_size()
    evaluate_records(GreedyPolicy(), params, mini_grid, records.take(np.arange(5)),
                     map_name="mini", split="x")
    assert advance._cache_size() == before  # 5 episodes: the program of 7, 13 and 20
    alone = [r.success for r in runs[1].episodes]
    assert [r.success for r in runs[0].episodes] == alone[:7]
    assert [r.success for r in runs[2].episodes] == alone[:13]
