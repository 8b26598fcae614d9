import io

from wayfinder_jax.base import progress
from wayfinder_jax.base.progress import Progress


def test_a_resumed_bar_rates_only_the_steps_done_since(monkeypatch):
    """600 of 1,000 steps done before (a resume), 100 more in 2 s: 50 steps/s, so the
    300 left take 6 s (counting the 600 would give 350/s and an ETA of 0.9 s)."""
    clock = iter([10.0, 10.0, 12.0, 12.0, 12.0])  # init, enter, update, its draw, exit
    monkeypatch.setattr(progress.time, "perf_counter", lambda: next(clock))
    out = io.StringIO()
    with Progress(1000, "train", unit="steps", stream=out, min_interval_s=0,
                  initial=600) as bar:
        bar.update(100)
        last = out.getvalue().split("\r")[-1]
        assert bar.done == 700
    assert "700/1000 steps 50/s elapsed   2.0s eta   6.0s" in last
    assert out.getvalue().split("\r")[1].startswith("train [##################------------]"
                                                    " 600/1000")


def test_a_fresh_bar_rates_every_step(monkeypatch):
    clock = iter([0.0, 4.0, 4.0])  # init, update, its draw
    monkeypatch.setattr(progress.time, "perf_counter", lambda: next(clock))
    out = io.StringIO()
    Progress(100, "cache", stream=out, min_interval_s=0).update(20)
    assert out.getvalue().endswith(" 20/100 it 5/s elapsed   4.0s eta  16.0s")
