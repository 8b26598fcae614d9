import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax.agent.curriculum import (
    BestKeeper,
    Curriculum,
    advance_on_validation,
    sample_episodes,
    schedule_level,
)
from wayfinder_jax.paths.pathset import PathSet


@pytest.fixture(scope="module")
def paths():
    optimal = np.repeat(np.arange(2, 17), 10).astype(np.int32)
    offsets = np.searchsorted(optimal, np.arange(optimal.max() + 2)).astype(np.int32)
    n = len(optimal)
    return PathSet(jnp.arange(n, dtype=jnp.int32), jnp.zeros((n, 2)), jnp.asarray(optimal),
                   jnp.asarray(offsets))


def test_lower_level_share_is_about_0_3(paths):
    cur = Curriculum()
    keys = jax.random.split(jax.random.key(0), 20_000)
    start, goal, limit, optimal = jax.jit(sample_episodes, static_argnums=(3, 4))(
        keys, paths, 7, cur, 4.0)
    optimal = np.asarray(optimal)
    assert set(np.unique(optimal)) == set(range(2, 8))
    assert abs((optimal < 7).mean() - 0.3) < 0.015
    lower = optimal[optimal < 7]
    counts = np.bincount(lower)[2:7]
    assert counts.min() > 0.8 * counts.mean()  # uniform over the strictly lower levels
    np.testing.assert_array_equal(np.asarray(limit), np.ceil(4.0 * optimal))
    np.testing.assert_array_equal(np.asarray(paths.optimal)[np.asarray(start)], optimal)


def test_first_level_and_finished_curriculum(paths):
    cur = Curriculum()
    keys = jax.random.split(jax.random.key(1), 4000)
    sample = jax.jit(sample_episodes, static_argnums=(3, 4))
    opt = np.asarray(sample(keys, paths, 2, cur, 4.0)[3])
    assert (opt == 2).all()
    opt = np.asarray(sample(keys, paths, cur.all_levels, cur, 4.0)[3])
    assert set(np.unique(opt)) == set(range(2, 17))


def test_schedule_and_validation_advance():
    cur = Curriculum(burn_in_episodes=50_000, episodes_per_level=10_000)
    assert [int(schedule_level(e, cur)) for e in (0, 49_999, 50_000, 59_999, 60_000)] == [
        2, 2, 2, 2, 3]
    assert int(schedule_level(10**9, cur)) == cur.all_levels == 17
    assert advance_on_validation(5, 0.85, cur) == 6
    assert advance_on_validation(5, 0.5, cur) == 5
    assert advance_on_validation(17, 1.0, cur) == 17
    with pytest.raises(ValueError, match="mode"):
        Curriculum(mode="sometimes")


def test_best_keeper_keeps_best_and_stops():
    keep = BestKeeper(patience=2)
    assert keep.update(0.5, {"w": 1})
    assert not keep.update(0.4, {"w": 2})
    assert not keep.should_stop
    assert not keep.update(0.5, {"w": 3})
    assert keep.should_stop and keep.params == {"w": 1} and keep.best == 0.5
