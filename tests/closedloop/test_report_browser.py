"""`wayfinder report` in headless Chromium (bench/cdp.py): the counts on the page are
summary.json's, the filters and pages change the list, an opened episode shows its
queries, every image loads, nothing comes from the network and the console stays clean.

Screenshots go to $WAYFINDER_TEST_ARTIFACTS, else <repo>/test-artifacts/.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from episode_factory import query, record, write_run_dir

from bench.cdp import INSTALL_HINT, Browser, find_chromium
from wayfinder_jax.cli import main
from wayfinder_jax.closedloop.eval_dir import load_episodes, read_summary
from wayfinder_jax.experiments.report import write_report

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = find_chromium()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(
    CHROMIUM is None,
    reason=f"no headless Chromium (`chromium` on PATH or /usr/bin/chromium): {INSTALL_HINT}")]
"""Slow: a planner run and a browser (about 15 s); the quick loop checks the report's data
without a browser (test_report.py)."""


def artifacts() -> Path:
    folder = Path(os.environ.get("WAYFINDER_TEST_ARTIFACTS") or REPO / "test-artifacts")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@pytest.fixture(scope="module")
def runs(tmp_path_factory, mini_paths_file):
    """A planner run of 12 `mini` paths, the replay of its recorded answers, and that replay
    as a run made before state maps were kept; each with its report."""
    root = tmp_path_factory.mktemp("report-runs")
    common = ["--map", "mini", "--paths", str(mini_paths_file), "--split", "all", "--store",
              str(root / "low.jsonl"), "--quiet", "--limit", "12", "--no-figures"]
    recording = root / "answers.jsonl"
    assert main(["eval", *common, "--out", str(root / "planner"), "--high-level", "planner",
                 "--record", str(recording)]) == 0
    assert main(["eval", *common, "--out", str(root / "replay"), "--high-level", "replay",
                 "--recording", str(recording)]) == 0
    shutil.copytree(root / "replay", root / "old")
    shutil.rmtree(root / "old" / "state_maps")
    for name in ("planner", "replay", "old"):
        write_report(root / name)
    return root


@pytest.fixture(scope="module")
def browser():
    with Browser(CHROMIUM) as b:
        yield b


@pytest.fixture
def page(browser):
    """A fresh tab; at the end its console must hold no error and every request must have
    stayed on disk."""
    tab = browser.new_page()
    yield tab
    assert tab.errors() == []
    assert all(url.startswith("file://") for url in tab.requested_urls()), tab.requested_urls()
    browser.call("Target.closeTarget", targetId=tab.call("Target.getTargetInfo")["targetInfo"]
                 ["targetId"])


def open_report(page, run: Path, fragment: str = "") -> None:
    page.navigate((run / "report" / "index.html").as_uri() + fragment)
    page.wait_for("document.body.dataset.ready === 'true'", what="the report's first render")


def text(page, selector: str) -> str:
    return page.evaluate(f"document.querySelector({json.dumps(selector)}).textContent")


def list_paths(page) -> list[str]:
    return page.evaluate("[...document.querySelectorAll('#list td.path')]"
                         ".map(td => td.textContent)")


def choose(page, select: str, value: str) -> None:
    page.evaluate(f"(() => {{ const s = document.querySelector('#filter-{select}'); "
                  f"s.value = {json.dumps(value)}; s.dispatchEvent(new Event('change')); }})()")


def open_episode(page, path: str) -> None:
    page.evaluate(f"[...document.querySelectorAll('#list tr[data-position]')].find(tr => "
                  f"tr.querySelector('td.path').textContent === {json.dumps(path)}).click()")
    page.wait_for("document.querySelector('#episode').dataset.state === 'ready'",
                  what=f"episode {path} to render")


def images_loaded(page) -> list:
    """[src, natural width] of every <img> (0: it did not load)."""
    return page.evaluate("Promise.all([...document.images].map(i => i.decode().then(() => "
                         "[i.getAttribute('src'), i.naturalWidth], () => [i.src, 0])))")


def top_view_width(page) -> int:
    """The natural width of the open episode's map picture (0: it did not load)."""
    return page.evaluate("(() => { const i = new Image(); i.src = document.querySelector("
                         "'#episode svg image').getAttribute('href'); return i.decode()"
                         ".then(() => i.naturalWidth, () => 0); })()")


def check_counts(page, run: Path) -> list:
    """The header's and each map's counts are summary.json's; the records, in list order."""
    records = load_episodes(run / "episodes.jsonl")
    (name, per_map), = read_summary(run).maps.items()
    for scope in ("#run", "#map"):
        assert text(page, f"{scope} [data-count=episodes]") == str(per_map.episodes)
        assert text(page, f"{scope} [data-count=successes]") == str(per_map.success.count)
        assert text(page, f"{scope} [data-count=queries]") == str(per_map.queries)
    assert page.evaluate("document.querySelector('#map').dataset.map") == name
    assert len(list_paths(page)) == per_map.episodes == len(records)
    return sorted(records, key=lambda r: (r.index, r.path))


def check_queries(page, episode) -> None:
    """The open episode's picture and every query: decision, answer, prompt, image."""
    assert page.evaluate("document.querySelectorAll('#episode section.query').length") == \
        len(episode.queries)
    points = page.evaluate("document.querySelector('#episode polyline').getAttribute('points')")
    assert len(points.split()) == len(episode.trajectory)
    for k, q in enumerate(episode.queries):
        at = f"#episode section[data-query='{k}']"
        assert text(page, f"{at} [data-field=decision]") == q.decision
        assert text(page, f"{at} [data-field=answer]") == (
            q.answer if q.answer is not None else "(no answer: a client error)")
        assert text(page, f"{at} [data-field=prompt]") == q.prompt


def test_planner_report(runs, page):
    run = runs / "planner"
    open_report(page, run)
    records = check_counts(page, run)
    goals = text(page, "#tables table tbody tr:last-child td:nth-child(6)")
    assert goals == str(read_summary(run).maps[records[0].map].goals)
    assert text(page, "#tables table tbody tr:last-child td:nth-child(7)").endswith("]")  # a CI
    choose(page, "outcome", "reached")
    assert list_paths(page) == [r.path for r in records if r.success]
    choose(page, "outcome", "failed")
    assert list_paths(page) == [r.path for r in records if not r.success]
    choose(page, "outcome", "all")
    choose(page, "queries", "with")
    asked = [r for r in records if r.queries]
    assert asked and list_paths(page) == [r.path for r in asked]
    open_episode(page, asked[0].path)
    check_queries(page, asked[0])
    loaded = images_loaded(page)
    assert len(loaded) == len(asked[0].queries) and all(width > 0 for _, width in loaded), loaded
    assert all(src.startswith("../state_maps/") for src, _ in loaded)
    assert top_view_width(page) == 41  # mini at 1 px per metre
    page.call("Emulation.setDeviceMetricsOverride", width=1280, height=900, deviceScaleFactor=1,
              mobile=False)
    page.evaluate("document.querySelector('#maps').scrollIntoView()")
    page.screenshot(artifacts() / "report_planner.png")


def test_replay_report_and_a_run_made_before_state_maps(runs, page):
    open_report(page, runs / "replay")
    records = check_counts(page, runs / "replay")
    asked = next(r for r in records if r.queries)
    open_episode(page, asked.path)
    check_queries(page, asked)
    assert all(width > 0 for _, width in images_loaded(page))
    open_report(page, runs / "old", f"#map=mini&episode={records.index(asked)}")
    page.wait_for("document.querySelector('#episode').dataset.state === 'ready'")
    check_queries(page, asked)
    assert images_loaded(page) == []
    assert text(page, "#episode .no-image") == \
        "state map not kept (run made before state maps were saved)"


def test_pages_chunks_and_every_decision(tmp_path, page, monkeypatch):
    """120 hand-made episodes: three pages, two chunks, each decision and a re-ask."""
    asked = [query(d, 0.25, 0.01, reason=None if d == "accepted" else f"why {d}",
                   answer=None if d == "client_error" else f"answer {d}", reask=d == "rejected",
                   server_errors=[["http://b:11434", "LLMConnectionError: connection refused"]])
             for d in ("parse_error", "rejected", "client_error", "accepted")]
    records = [record(f"p{i:03d}", i % 3 > 0, 9, i % 2 > 0, 9, index=i, map="mini",
                      region=[-20, -20, 20, 20], trajectory=[[0, 0, 0], [1, 0, 0]],
                      queries=asked if i == 110 else []) for i in range(120)]
    run = write_run_dir(tmp_path / "run", records)
    write_report(run)
    open_report(page, run)
    assert text(page, "#pager span") == " page 1 of 3 "
    first = list_paths(page)
    page.evaluate("document.querySelector('#next').click()")
    assert list_paths(page) == [f"p{i:03d}" for i in range(50, 100)] and first[0] == "p000"
    page.evaluate("document.querySelector('#next').click()")
    assert text(page, "#pager span") == " page 3 of 3 "
    open_episode(page, "p110")  # the second chunk, inserted now
    check_queries(page, records[110])
    assert page.evaluate("[...document.scripts].some(s => s.src.endsWith('episodes_mini_1.js'))")
    choose(page, "outcome", "recovered")  # success and the low level failed: i % 3 and i % 2
    assert text(page, "[data-count=matching]") == str(sum(i % 3 > 0 and i % 2 == 0
                                                            for i in range(120)))
