"""Hand-made `EpisodeRecord`s and `QueryRecord`s for the closed-loop readers' tests."""

from __future__ import annotations

from wayfinder_jax.closedloop.records import EpisodeRecord, QueryRecord

RUN = {"map": "neighborhood", "split": "test", "backend": "ollama", "model": "gemma3:27b",
       "observed": "partial", "ablation": "I", "multiplier": 8.0, "image_size": 896,
       "region": [0, 0, 9, 9], "map_sha256": "a" * 64}


def record(path, success, steps, ll_success, ll_steps, optimal=4, queries=(), **over):
    """An episode on `path` with its outcome and the low level's (`ll_*`)."""
    return EpisodeRecord(**{**RUN, "path": path, "index": 0, "start": [0, 0, 0],
                            "goal": [5, 5], "optimal": optimal, "success": success,
                            "steps": steps, "final_distance": 0.0, "trajectory": [],
                            "events": [], "waypoints": [], "low_level_success": ll_success,
                            "low_level_steps": ll_steps, "queries": list(queries), **over})


def query(decision, latency, overhead, reason=None, prompt=None, completion=None,
          reask=False, **over):
    """A query with its decision, latency and host overhead (s) and token counts (`over`:
    any other field, e.g. `server`)."""
    return QueryRecord(**{"step": 0, "pose": [0.0, 0.0, 0.0], "prompt": "",
                          "image_sha256": None, "answer": None, "model": None,
                          "decision": decision, "reason": reason, "waypoint": None,
                          "latency_s": latency, "overhead_s": overhead,
                          "prompt_tokens": prompt, "completion_tokens": completion,
                          "reask": reask, **over})
