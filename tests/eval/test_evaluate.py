"""End to end: a tiny real dataset of each task through `evaluate` and `silentfail eval`."""

import argparse
import copy
import json
import math
import shutil

import pytest

from eval import cli
from eval.config import EvalConfig
from eval.evaluate import evaluate
from eval.load import load_task
from eval.report import render_markdown

NOISE = ("clean", "quantized", "0.03")


@pytest.fixture(scope="module")
def evaluated(tiny_dataset, tmp_path_factory):
    roots = (str(tiny_dataset("transfer")), str(tiny_dataset("insertion")))
    out = tmp_path_factory.mktemp("eval") / "out"
    return evaluate(EvalConfig(roots=roots, out=str(out), noise=NOISE, n_bootstrap=100)), out


def test_writes_every_output(evaluated):
    """results.json, report.md with Tables I-IV, four PNG figures and one prediction CSV per detector."""
    results, out = evaluated
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["config"]["noise"] == list(NOISE)
    report = (out / "report.md").read_text()
    for title in ("Table I", "Table II", "Table III", "Table IV", "Leak audit", "fig4_recall_vs_noise.png"):
        assert title in report
    for name in ("fig1_recall_by_modality", "fig2_d_per_window", "fig3_d_per_joint", "fig4_recall_vs_noise"):
        assert (out / f"{name}.png").stat().st_size > 1000
    detectors = ["proprio", "vision", "force", "fused", "episode_index"]
    assert results["detectors"] == detectors
    assert len(results["per_task"]) == 2 * len(NOISE) * len(detectors)
    for dataset in results["datasets"]:
        test = load_task(dataset["root"]).test
        for det in detectors:
            lines = (out / "predictions" / f"{dataset['name']}_{det}.csv").read_text().splitlines()
            assert lines[0] == "episode_index,score" and len(lines) == 1 + len(test)


def test_results_shape(evaluated):
    """Each entry has an aggregated dict with intervals and per-episode scores; diagnostics per level."""
    results, _ = evaluated
    entry = results["per_task"][0]
    assert set(entry["aggregated"]) >= {
        "accuracy",
        "fs_recall",
        "ts_recall",
        "macro_f1",
        "balanced_accuracy",
        "auroc",
        "precision_at_95_recall",
    }
    assert set(entry["aggregated"]["fs_recall"]) == {"point", "ci_low", "ci_high"}
    assert set(entry["per_episode"][0]) == {"episode_index", "score"}
    for dataset in results["datasets"]:
        assert set(dataset["diagnostics"]) == set(NOISE)
        assert len(dataset["diagnostics"]["clean"]["per_window"]) == 4
        assert len(dataset["diagnostics"]["clean"]["per_joint"]) == 12
        assert dataset["composition"]["matches_dataset"]


def test_tiny_splits_degrade_to_nan_with_a_note(evaluated):
    """A one-class test split gives NaN AUROC in memory, null in JSON, and a note in the report."""
    results, out = evaluated
    undefined = [e for e in results["per_task"] if math.isnan(e["aggregated"]["auroc"]["point"])]
    assert undefined, "a 3-episode build tests on one episode, so AUROC is undefined"
    name = undefined[0]["dataset"]
    entry = next(e for e in results["per_task"] if e["dataset"] == name)
    assert math.isnan(entry["aggregated"]["auroc"]["point"])
    on_disk = json.loads((out / "results.json").read_text())
    assert (
        next(e for e in on_disk["per_task"] if e["dataset"] == name)["aggregated"]["auroc"]["point"] is None
    )
    assert any(name in note and "undefined" in note for note in results["notes"])
    assert "undefined" in (out / "report.md").read_text()


def test_table_v_for_slip_builds(evaluated):
    """A dataset built with slip is reported in Table V instead of Table II."""
    results, _ = evaluated
    slipped = copy.deepcopy(results)
    for entry in slipped["per_task"]:
        entry["slip"] = entry["task"] == "insertion"
    text = render_markdown(slipped)
    assert "Table V" in text
    assert "Table V" not in render_markdown(results)


def test_refuses_to_overwrite(evaluated):
    """A second run into the same directory is a FileExistsError unless overwrite is set."""
    results, out = evaluated
    cfg = EvalConfig(roots=tuple(d["root"] for d in results["datasets"]), out=str(out))
    with pytest.raises(FileExistsError, match="already holds"):
        evaluate(cfg)


def test_cli_eval(tiny_dataset, tmp_path, capsys):
    """`silentfail eval` registers, runs and prints one JSON line with the headline recalls."""
    parser = argparse.ArgumentParser(prog="silentfail")
    cli.register(parser.add_subparsers())
    root = str(tiny_dataset("transfer"))
    args = parser.parse_args(
        [
            "eval",
            "--root",
            root,
            "--out",
            str(tmp_path / "o"),
            "--noise",
            "clean",
            "--no-figures",
            "--n-bootstrap",
            "100",
        ]
    )
    assert args.func(args) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(summary["fs_recall"]) == {
        f"transfer/{d}" for d in ("proprio", "vision", "force", "fused", "episode_index")
    }


def test_load_errors(tiny_dataset, tmp_path):
    """A missing root, a missing column or a missing builder file is one clear error."""
    with pytest.raises(FileNotFoundError, match="neither a directory"):
        load_task(str(tmp_path / "nowhere"))
    copy_root = tmp_path / "copy"
    shutil.copytree(tiny_dataset("transfer"), copy_root)
    info_file = copy_root / "meta" / "info.json"
    original = info_file.read_text()
    info = json.loads(original)
    info_file.write_text(json.dumps({**info, "splits": {"train": info["splits"]["train"]}}))
    with pytest.raises(ValueError, match="'train' and 'test' splits"):
        load_task(str(copy_root))
    del info["features"]["observation.effort"]
    info_file.write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"lacks the columns \['observation.effort'\]"):
        load_task(str(copy_root))
    info_file.write_text(original)
    (copy_root / "meta" / "attempts.parquet").unlink()
    with pytest.raises(FileNotFoundError, match="attempts.parquet"):
        load_task(str(copy_root))
