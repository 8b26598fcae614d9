"""Golden end to end: recorded answers reproduce the trajectory, queries and final map."""

from __future__ import annotations

import json

import numpy as np
import pytest
from golden_loop import EPISODE, FINAL_MAP, RECORDING, episode_json, fly

from wayfinder_jax.highlevel.recording import MissingRecording, ReplayClient


@pytest.fixture(scope="module")
def replayed(mini_grid):
    return fly(ReplayClient(RECORDING))


def test_replay_reproduces_the_golden_episode(replayed):
    golden = json.loads(EPISODE.read_text())
    got = episode_json(replayed)
    assert got["trajectory"] == golden["trajectory"]
    assert got["events"] == golden["events"]
    assert got["queries"] == golden["queries"]
    assert got == golden
    assert [q["decision"] for q in got["queries"]][:3] == ["parse_error", "rejected", "accepted"]
    assert got["queries"][1]["reason"] == "out of bounds"


def test_replay_reproduces_the_final_map(replayed):
    golden = np.load(FINAL_MAP, allow_pickle=False)
    assert golden.dtype == np.int8 and golden.shape == (41, 41)
    np.testing.assert_array_equal(replayed.final_map, golden)
    assert (golden == 0).sum() > 100 and (golden == 1).sum() > 20 and (golden == -1).any()


def test_a_changed_prompt_finds_no_recording():
    replay = ReplayClient(RECORDING)
    first = json.loads(EPISODE.read_text())["queries"][0]
    with pytest.raises(MissingRecording, match="different image"):
        replay.query(first["prompt"], None)
