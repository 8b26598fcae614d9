"""Hand-made `EpisodeRecord`s and `QueryRecord`s for the closed-loop readers' tests, and a
run directory holding them."""

from __future__ import annotations

import json
from pathlib import Path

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


def write_run_dir(directory: Path, records: list[EpisodeRecord],
                  label: str = "gemma3:27b") -> Path:
    """A run directory as `wayfinder eval` leaves it (config.json, episodes.jsonl,
    summary.json with one row per map and the records' accounting)."""
    from wayfinder_jax.closedloop.eval_dir import write_summary
    from wayfinder_jax.closedloop.metrics import (
        RunSummary,
        SummaryRow,
        accounting,
        summarize_run,
    )

    directory.mkdir(parents=True)
    (directory / "config.json").write_text(json.dumps({"split": "test", "model": label}))
    (directory / "episodes.jsonl").write_text(
        "".join(json.dumps(r.to_json()) + "\n" for r in records))
    maps = {m: summarize_run([r for r in records if r.map == m])
            for m in sorted({r.map for r in records})}
    rows = tuple(SummaryRow(label, m, "partial", "I", s) for m, s in maps.items())
    write_summary(directory, RunSummary(label, "dqn", maps, rows, 1.0, {}, accounting(records)))
    return directory
