"""The downstream study's statistics, and the study end to end on a tiny real build (real lerobot-train)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from scipy.stats import binomtest

from silentfail.eval.data.schema import read_episode_labels
from tests.benchmarks.paired_stats import (
    mcnemar_exact,
    mcnemar_power,
    paired_counts,
    paired_episodes_to_separate,
    paired_table,
    wilson,
)

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "tests" / "benchmarks" / "downstream.py"


@pytest.mark.parametrize("b", range(0, 13, 3))
@pytest.mark.parametrize("c", range(0, 13, 4))
def test_mcnemar_exact_is_the_two_sided_binomial_test_on_the_discordant_pairs(b, c):
    """mcnemar_exact(b, c) equals scipy's exact binomial test of min(b, c) of b + c at 1/2."""
    expected = binomtest(min(b, c), b + c, 0.5).pvalue if b + c else 1.0
    assert mcnemar_exact(b, c) == pytest.approx(expected, rel=1e-12)


def test_wilson_interval_holds_the_rate_and_matches_a_known_value():
    """0/20 gives the published [0.00, 0.16]; every interval holds its rate and stays in [0, 1]."""
    low, high = wilson(0, 20)
    assert low == 0.0 and high == pytest.approx(0.1611, abs=1e-4)
    for k in range(0, 21, 5):
        low, high = wilson(k, 20)
        assert 0.0 <= low <= k / 20 <= high <= 1.0


def test_paired_counts_add_up_and_the_sizes_follow_the_discordance():
    """both + neither + b + c = n; no difference needs no size (inf); power grows with n."""
    reference = [True, True, False, False, True]
    other = [True, False, True, False, False]
    counts = paired_counts(reference, other)
    assert counts == {"both": 1, "neither": 1, "b": 2, "c": 1, "n": 5}
    assert math.isinf(paired_episodes_to_separate(3, 3, 100))
    # A difference of 10 points from 20 discordant attempts in 100: SD sqrt(0.2 - 0.01).
    assert paired_episodes_to_separate(5, 15, 100) == pytest.approx(1.959963984540054**2 * 0.19 / 0.01)
    assert mcnemar_power(20, 0.05, 0.25) < mcnemar_power(100, 0.05, 0.25) < mcnemar_power(400, 0.05, 0.25)
    with pytest.raises(ValueError, match="paired"):
        paired_counts([True], [True, False])


def test_paired_table_has_one_row_per_set_and_compares_with_the_reference():
    """The reference row has no comparison; the others' cells add up to their successes."""
    rows = [
        {"set": "all_flagged", "outcomes": [True, False, True, False]},
        {"set": "filtered", "outcomes": [True, True, False, False]},
        {"set": "true_success", "outcomes": [True, True, True, False]},
    ]
    table = paired_table(rows, delta=0.2)
    assert [r["set"] for r in table] == ["all_flagged", "filtered", "true_success"]
    assert "b" not in table[0] and table[0]["successes"] == 2
    for row in table[1:]:
        assert row["both"] + row["neither"] + row["b"] + row["c"] == row["n"] == 4
        assert row["successes"] == row["both"] + row["c"] and table[0]["successes"] == row["both"] + row["b"]
    assert table[2]["b"] == 0 and table[2]["c"] == 1 and table[2]["mcnemar_p"] == 1.0
    with pytest.raises(ValueError, match="reference"):
        paired_table(rows[1:], delta=0.2)


@pytest.mark.slow
def test_study_end_to_end_trains_evaluates_and_pairs_every_set(tiny_dataset, tmp_path):
    """2 lerobot-train steps and 2 lerobot-eval episodes per set: one paired row per set, counts add up."""
    root = tiny_dataset("transfer", n_episodes=5)
    labels = read_episode_labels(root)["gt_success"].astype(bool)
    # Score the last true success high, so the filter drops it and keeps every other episode.
    dropped = int(labels[labels].index.max())
    scores = tmp_path / "scores.csv"
    scores.write_text(
        "episode_index,score\n" + "".join(f"{e},{0.9 if e == dropped else 0.1}\n" for e in labels.index)
    )
    out = tmp_path / "study"
    tiny_act = [
        "--policy-arg=--policy.dim_model=32",
        "--policy-arg=--policy.n_heads=2",
        "--policy-arg=--policy.dim_feedforward=64",
        "--policy-arg=--policy.n_encoder_layers=1",
        "--policy-arg=--policy.n_vae_encoder_layers=1",
        "--policy-arg=--policy.chunk_size=10",
        "--policy-arg=--policy.n_action_steps=10",
    ]
    command = [sys.executable, str(SCRIPT), "--root", str(root), "--out", str(out), "--scores", str(scores)]
    command += ["--steps", "2", "--batch-size", "2", "--eval-episodes", "2", *tiny_act]
    env = {**os.environ, "PYTHONPATH": str(REPO), "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    result = subprocess.run(command, capture_output=True, text=True, env=env, cwd=REPO, check=False)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    summary = json.loads((out / "downstream.json").read_text())
    sets = json.loads((out / "sets.json").read_text())
    assert sets["filtered"] == [e for e in sorted(labels.index) if e != dropped]
    paired = summary["paired"]
    assert [r["set"] for r in paired] == ["all_flagged", "true_success", "filtered"]
    reference = paired[0]
    assert reference["n"] == 2 and "b" not in reference
    for row, trained in zip(paired, summary["rows"], strict=True):
        assert trained["attempts"] == [100000, 100001] and len(trained["outcomes"]) == 2
        assert row["successes"] == sum(trained["outcomes"]) and row["n"] == 2
    for row in paired[1:]:
        assert row["both"] + row["neither"] + row["b"] + row["c"] == row["n"]
        assert row["successes"] == row["both"] + row["c"]
        assert reference["successes"] == row["both"] + row["b"]
        assert 0.0 <= row["mcnemar_p"] <= 1.0 and 0.0 <= row["power"] <= 1.0
    table = (out / "downstream.md").read_text()
    assert (
        sum(line.startswith(("| all_flagged", "| true_success", "| filtered")) for line in table.splitlines())
        == 3
    )
