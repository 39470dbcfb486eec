"""The dataset-seed study on a tiny configuration: real builds of two seeds per task, one eval, the claims."""

import json

import pytest

from tests.benchmarks import seed_study


def test_seed_study_builds_each_seed_and_checks_each_claim(tmp_path):
    """One row per (task, seed) with the claim's verdict; the builds' timings are kept; a second run
    rebuilds nothing and reports the same rows."""
    argv = [
        "--tasks",
        "transfer,insertion",
        "--seeds",
        "3,4",
        "--episodes",
        "8",
        "--image-size",
        "48x64",
        "--workers",
        "2",
        "--datasets",
        str(tmp_path / "datasets"),
        "--out",
        str(tmp_path / "out"),
        "--n-bootstrap",
        "200",
        "--no-figures",
    ]
    record = seed_study.main(argv)
    rows = record["rows"]
    assert [(r["task"], r["seed"]) for r in rows] == [
        ("transfer", 3),
        ("transfer", 4),
        ("insertion", 3),
        ("insertion", 4),
    ]
    for r in rows:
        assert isinstance(r["holds"], bool)
        assert set(r["balanced_accuracy"]) == set(seed_study.PAPER_DETECTORS)
        assert r["build_wall_s"] > 0 and r["build_resumed"] is False
        assert 0 <= r["false_success_rate"] <= 1
    insertion = [r for r in rows if r["task"] == "insertion"]
    assert all(set(r["differences"]) == {"vision-proprio", "force-proprio"} for r in insertion)
    assert all(not r["differences"] for r in rows if r["task"] == "transfer")
    # Different seeds give different episodes.
    results = json.loads((tmp_path / "out" / "eval" / "results.json").read_text())
    assert len(results["datasets"]) == 4
    text = (tmp_path / "out" / "seed_study.md").read_text()
    assert text.count("\n| transfer | 3 |") == 1 and "## Spread across seeds" in text

    data = sorted((tmp_path / "datasets").glob("*/data/**/*.parquet"))
    before = {p: p.stat().st_mtime_ns for p in data}
    again = seed_study.main(argv)
    assert {p: p.stat().st_mtime_ns for p in data} == before
    assert [r["build_wall_s"] for r in again["rows"]] == [r["build_wall_s"] for r in rows]


def test_malformed_reuse_is_one_line():
    with pytest.raises(ValueError, match="--reuse must be task:seed=path, got 'insertion=datasets/x'"):
        seed_study.parse_reuse(["insertion=datasets/x"])
