import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax.highlevel.trigger import StallWindow, stall_progress, stall_trigger


def test_progress_is_start_minus_min():
    assert float(stall_progress([10.0, 12.0, 7.5, 9.0])) == pytest.approx(2.5)
    assert float(stall_progress([5.0, 6.0, 7.0])) == 0.0


def test_trigger_needs_n_plus_one_distances():
    flat = [10.0] * 8
    assert not bool(stall_trigger(flat, n=8))
    assert bool(stall_trigger(flat + [10.0], n=8))


def test_trigger_uses_only_the_last_n_plus_one():
    d = [11.0] + [10.0] * 9  # 10 distances: the first 9 progress by 1, the last 9 by 0
    assert not bool(stall_trigger(d[:9], n=8, epsilon=1.0))  # progress 1 is not < 1
    assert bool(stall_trigger(d, n=8, epsilon=1.0))


def test_trigger_threshold_is_strict_and_counts_the_minimum():
    assert not bool(stall_trigger([10, 10, 10, 9.0], n=3, epsilon=1.0))
    assert bool(stall_trigger([10, 10, 10, 9.01], n=3, epsilon=1.0))
    assert not bool(stall_trigger([10, 8, 12, 12], n=3, epsilon=1.0))  # min inside the window


def _reference(seq, resets, n, eps):
    out, since = [], []
    for d, r in zip(seq, resets, strict=True):
        if r:
            since = []
        since.append(d)
        out.append(len(since) >= n + 1 and since[-(n + 1)] - min(since[-(n + 1):]) < eps)
    return out


def test_window_matches_pure_trigger_with_resets():
    rng = np.random.default_rng(0)
    n, eps = 8, 1.0
    seq = (50 + np.cumsum(rng.normal(-0.05, 0.4, 200))).astype(np.float32)
    resets = rng.random(200) < 0.05
    want = _reference(seq.tolist(), resets.tolist(), n, eps)
    w = StallWindow.init(n)
    push = jax.jit(StallWindow.push)
    got = []
    for d, r in zip(seq, resets, strict=True):
        if r:
            w = w.reset()
        w = push(w, d)
        got.append(bool(w.triggered(eps)))
    assert got == want
    assert any(want) and not all(want)


def test_reset_is_the_pause():
    w = StallWindow.init(8)
    for _ in range(9):
        w = w.push(20.0)
    assert bool(w.triggered())
    w = w.reset()
    for _ in range(8):
        w = w.push(20.0)
        assert not bool(w.triggered())
    assert bool(w.push(20.0).triggered())


def test_window_vmaps_over_episodes():
    b, n = 5, 4
    windows = StallWindow.init(n, batch_shape=(b,))
    seqs = jnp.stack([jnp.full(8, 10.0), jnp.linspace(20, 0, 8)] + [jnp.full(8, 3.0)] * 3)

    @jax.jit
    def run(windows):
        def body(w, d):
            w = jax.vmap(StallWindow.push)(w, d)
            return w, jax.vmap(StallWindow.triggered)(w)
        return jax.lax.scan(body, windows, seqs.T)

    windows, fired = run(windows)
    assert fired.shape == (8, b)
    assert not bool(fired[:n].any())
    assert fired[-1].tolist() == [True, False, True, True, True]
    windows = windows.reset_where(jnp.array([True, False, False, True, False]))
    assert windows.count.tolist() == [0, 5, 5, 0, 5]
    assert jax.vmap(StallWindow.triggered)(windows).tolist() == [False, False, True, False, True]
