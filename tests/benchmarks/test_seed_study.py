"""The dataset-seed study on a tiny configuration: real builds of two seeds per task, evals, claims."""

import json
import shutil

import pandas as pd
import pytest

from tests.benchmarks import seed_study


def _argv(tmp_path, *extra):
    return [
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
        *extra,
    ]


def _last_state(root):
    path = sorted((root / "data").glob("**/*.parquet"))[0]
    return pd.read_parquet(path)["observation.state"].iloc[-1].tolist()


def test_seed_study_records_each_seed_and_tabulates_from_the_records(tmp_path):
    """One record and one row per (task, seed) with the claim's verdict; the builds' timings are kept; a
    second run rebuilds and re-evaluates nothing; a seed without a record is listed as missing; a record
    made from an existing eval with re-simulated labels has the built dataset's labels."""
    table = seed_study.main(_argv(tmp_path))
    out = tmp_path / "out"
    records = table["records"]
    assert [(r["task"], r["seed"]) for r in records] == [
        ("transfer", 3),
        ("transfer", 4),
        ("insertion", 3),
        ("insertion", 4),
    ]
    assert table["missing"] == []
    for r, v in zip(records, table["verdicts"], strict=True):
        assert isinstance(v["holds"], bool)
        assert set(r["metrics"]) == set(seed_study.PAPER_DETECTORS)
        assert r["build"]["wall_s"] > 0 and r["build"]["resumed"] is False
        assert 0 <= r["false_success_rate"] <= 1
        assert len(r["test"]["y"]) == len(r["test"]["episode_index"]) == len(r["test"]["scores"]["vision"])
        assert (out / "seeds" / f"{r['task']}_seed{r['seed']}" / "report.md").exists()
    insertion = [v for v in table["verdicts"] if v["task"] == "insertion"]
    assert all(set(v["differences"]) == {"vision-proprio", "force-proprio"} for v in insertion)
    assert all(not v["differences"] for v in table["verdicts"] if v["task"] == "transfer")
    # Different seeds give different episodes.
    assert _last_state(tmp_path / "datasets" / "transfer_seed3") != _last_state(
        tmp_path / "datasets" / "transfer_seed4"
    )
    assert {(s["task"], s["detector"]) for s in table["spread"]} == {
        (t, d) for t in ("transfer", "insertion") for d in seed_study.PAPER_DETECTORS
    }
    assert all(s["n"] == 2 and s["mean_ci"][0] <= s["mean"] <= s["mean_ci"][1] for s in table["spread"])
    text = (out / "seed_study.md").read_text()
    assert text.count("\n| transfer | 3 |") == 1 and "## Spread across seeds" in text
    # Headroom: per task one row across seeds and one per seed, each the best detector's shortfall.
    rooms = table["headroom"]
    assert [(h["task"], h["scope"]) for h in rooms] == [
        (t, scope) for t in ("transfer", "insertion") for scope in ("across seeds", "seed 3", "seed 4")
    ]
    for h in rooms:
        if h["scope"] != "across seeds":
            record = next(r for r in records if (r["task"], f"seed {r['seed']}") == (h["task"], h["scope"]))
            best = max(m["balanced_accuracy"][0] for m in record["metrics"].values())
            assert h["point"] == pytest.approx(best)
        assert h["short"] == pytest.approx(1 - h["point"]) and h["width"] >= 0
    assert text.count("short of a perfect balanced accuracy, against an interval") == len(rooms)

    data = sorted((tmp_path / "datasets").glob("*/data/**/*.parquet"))
    before = {p: p.stat().st_mtime_ns for p in data}
    reports = {p: p.stat().st_mtime_ns for p in (out / "seeds").glob("*/results.json")}
    again = seed_study.main(_argv(tmp_path))
    assert {p: p.stat().st_mtime_ns for p in data} == before
    assert {p: p.stat().st_mtime_ns for p in (out / "seeds").glob("*/results.json")} == reports
    assert again["verdicts"] == table["verdicts"]

    # The table is made from the records alone: without the datasets, with one record gone.
    shutil.rmtree(tmp_path / "datasets")
    (out / "seeds" / "transfer_seed4.json").unlink()
    partial = seed_study.main(_argv(tmp_path, "--table-only"))
    assert partial["missing"] == [("transfer", 4)]
    assert "- transfer seed 4" in (out / "seed_study.md").read_text()

    # A record from an existing eval: the labels re-simulated from physics are the built dataset's.
    built = json.loads((out / "seeds" / "insertion_seed3.json").read_text())
    (out / "seeds" / "insertion_seed3.json").unlink()
    results = out / "seeds" / "insertion_seed3" / "results.json"
    seed_study.main(
        _argv(tmp_path, "--scores-from", f"insertion:3={results}", "--seeds", "3,4", "--tasks", "insertion")
    )
    remade = json.loads((out / "seeds" / "insertion_seed3.json").read_text())
    assert remade["test"] == built["test"] and remade["metrics"] == built["metrics"]
    assert "labels re-simulated" in remade["source"]


def test_a_mismatched_eval_is_refused(tmp_path):
    """Labels re-simulated from another seed than the eval's dataset do not pass for its labels."""
    composition = {"attempts": 6, "flagged": 6, "kept": 6, "false_success": 6}
    with pytest.raises(ValueError, match="they are not the same build"):
        seed_study.resimulated_labels("transfer", 3, composition, 6, workers=1)


def test_malformed_pairs_are_one_line():
    with pytest.raises(ValueError, match="--reuse must be task:seed=path, got 'insertion=datasets/x'"):
        seed_study.parse_pairs(["insertion=datasets/x"], "--reuse")
