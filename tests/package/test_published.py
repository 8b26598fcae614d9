"""The published figure tables come from results/ (issue 40): every marked region equals what
`results/publish.py` makes of the records, every record is a valid WayFinder-Bench result,
and results/ stays small."""

import importlib.util
from pathlib import Path

import pytest

from wayfinder_jax.experiments import benchmark as bench

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results"


@pytest.fixture(scope="module")
def publish():
    spec = importlib.util.spec_from_file_location("publish", RESULTS / "publish.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_region_is_what_its_records_give(publish, capsys):
    assert publish.main(["--check"]) == 0, capsys.readouterr().err
    names = {m["name"] for doc in publish.DOCUMENTS
             for m in publish.regions((ROOT / doc).read_text())}
    assert names == set(publish.TABLES)  # every table published, no region unknown


def test_a_figure_edited_by_hand_is_caught(publish):
    text = (ROOT / "README.md").read_text()
    region = publish.regions(text)[0]
    body = region["body"]
    digit = next(i for i, c in enumerate(body) if c.isdigit())
    edited = body[:digit] + str((int(body[digit]) + 1) % 10) + body[digit + 1:]
    hand = text[:region.start("body")] + edited + text[region.end("body"):]
    assert publish.rewrite(hand, "README.md") == text
    with pytest.raises(ValueError, match="unknown results region 'nope'"):
        publish.rewrite("<!-- results: nope -->\n<!-- /results -->", "x.md")


def test_every_record_is_valid_and_results_stay_small():
    files = sorted(RESULTS.glob("*.jsonl.gz"))
    assert files
    for file in files:
        bench.validate(bench.read_results(file))
    assert sum(f.stat().st_size for f in RESULTS.rglob("*") if f.is_file()) < 5 * 2**20
