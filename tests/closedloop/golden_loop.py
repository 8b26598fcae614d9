"""The golden WayFinder episode on `mini`: its scenario, and the script that (re)writes it.

One path the shipped policy fails alone, flown with scripted answers that exercise every
branch: a garbage answer (parse error), an out-of-bounds waypoint (rejected), then the
classical planner's answers (accepted, flown to, reached). The answers are recorded with
`RecordingClient`; the test replays them with `ReplayClient`, whose key covers the prompt
and the state map's pixels, so any change to a prompt or an image fails the replay.

Regenerate (after a deliberate change, e.g. a new shipped policy):

    python tests/closedloop/golden_loop.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
GOLDEN = REPO / "golden" / "closedloop"
RECORDING = REPO / "golden" / "recordings" / "wayfinder_mini.jsonl"
EPISODE = GOLDEN / "mini_episode.json"
FINAL_MAP = GOLDEN / "mini_final_map.npy"
START, GOAL, OPTIMAL = (11, 4, 180), (16, 17), 5
COMPARED = ("success", "steps", "trajectory", "events", "waypoints")
QUERY_FIELDS = ("step", "pose", "prompt", "image_sha256", "answer", "decision", "waypoint",
                "reason", "reask")


def scenario():
    """(world, grid, records, policy, env_params) of the golden episode."""
    from wayfinder_jax.agent.policy import load_policy
    from wayfinder_jax.envs.env import WayFinderEnv
    from wayfinder_jax.paths.records import PathRecords
    from wayfinder_jax.world.grid import load_grid
    from wayfinder_jax.world.maps import load_map

    world = load_map("mini")
    grid = load_grid(world, "cpu", show_progress=False)
    records = PathRecords.on_grid(grid, *START, *GOAL, OPTIMAL)
    params = WayFinderEnv.make_params(grid, records.to_pathset(grid))
    return world, grid, records, load_policy(), params


def fly(client):
    from wayfinder_jax.closedloop.driver import Flight, run_wayfinder
    from wayfinder_jax.closedloop.settings import WayFinderConfig

    world, grid, records, policy, params = scenario()
    return run_wayfinder(policy, params, grid, records, client, WayFinderConfig(slots=1),
                         Flight(world=world, show_progress=False, final_maps=True))[0]


class ScriptedClient:
    """Garbage, then an out-of-bounds waypoint, then the planner."""

    model = "scripted-golden"

    def __init__(self):
        from wayfinder_jax.highlevel.planner import PlannerClient

        self.planner, self.calls = PlannerClient(), 0

    def query(self, prompt, image_png, *, context=None):
        from wayfinder_jax.highlevel.llm import LLMResponse

        self.calls += 1
        if self.calls == 1:
            text = "I am not sure where the robot should go."
        elif self.calls == 2:
            text = "[STRATEGY]: fly far away. [WAYPOINT]: (500, 500)"
        else:
            text = self.planner.query(prompt, image_png, context=context).text
        return LLMResponse(text=text, model=self.model, latency_s=0.0)


def episode_json(record) -> dict:
    """The golden fields of an `EpisodeRecord`, as JSON."""
    d = record.to_json()
    return {**{k: d[k] for k in COMPARED},
            "queries": [{k: q[k] for k in QUERY_FIELDS} for q in d["queries"]]}


def main() -> int:
    from wayfinder_jax.highlevel.recording import RecordingClient

    RECORDING.unlink(missing_ok=True)
    record = fly(RecordingClient(ScriptedClient(), RECORDING))
    decisions = [q.decision for q in record.queries]
    assert decisions[:3] == ["parse_error", "rejected", "accepted"], decisions
    GOLDEN.mkdir(parents=True, exist_ok=True)
    EPISODE.write_text(json.dumps(episode_json(record), indent=1) + "\n")
    np.save(FINAL_MAP, record.final_map)
    print(f"wrote {EPISODE}, {FINAL_MAP}, {RECORDING}: success {record.success}, "
          f"{record.steps} steps, decisions {decisions}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    sys.exit(main())
