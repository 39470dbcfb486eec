"""The main job on a tiny configuration: all three datasets built, evaluated together and carded."""

import json
import subprocess
from pathlib import Path

import pytest

from silentfail.cli.reproduce import TASKS, ReproduceConfig, reproduce
from tests.commands import silentfail


def test_main_job_builds_evaluates_and_cards_every_regime(tmp_path):
    """Every task of the main job gets a dataset, a place in one results.json and a card; a second run
    rebuilds nothing (the datasets' files keep their bytes and times) and writes the eval again."""
    assert TASKS == ("transfer", "insertion", "insertion_bump")
    cfg = ReproduceConfig(
        datasets=str(tmp_path / "datasets"),
        out=str(tmp_path / "out"),
        episodes=10,
        image_size="48x64",
        workers=2,
    )
    lines = []
    done = reproduce(cfg, log=lines.append)
    assert [p.rsplit("/", 1)[-1] for p in done["roots"]] == list(TASKS)
    results = json.loads((tmp_path / "out" / "eval" / "results.json").read_text())
    assert [d["task"] for d in results["datasets"]] == list(TASKS)
    assert {row["task"] for row in results["per_task"]} == set(TASKS)
    for task, card in zip(TASKS, done["cards"], strict=True):
        text = Path(card).read_text()
        assert f"aloha_{task}" in text
    summaries = [json.loads(line) for line in lines if line.startswith("{")]
    assert [s["task"] for s in summaries] == list(TASKS)
    data = sorted((tmp_path / "datasets").glob("*/data/**/*.parquet"))
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in data}
    reproduce(cfg)
    assert {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in data} == before


def test_unknown_task_is_one_line(tmp_path):
    """A task the main job does not publish is refused in one line naming it."""
    with pytest.raises(ValueError, match="tasks must be among transfer, insertion, insertion_bump, got pick"):
        ReproduceConfig(tasks=("transfer", "pick"))
    done = subprocess.run(
        silentfail("reproduce", "--tasks", "transfer,pick", "--datasets", str(tmp_path)),
        capture_output=True,
        text=True,
    )
    assert done.returncode != 0 and "pick" in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())
