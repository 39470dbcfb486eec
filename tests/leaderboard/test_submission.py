import json

import numpy as np
import pandas as pd
import pytest

from silentfail.eval.leaderboard.main_track.scoring import (
    METRICS,
    ScoreConfig,
    load_test_split,
    score_predictions,
    score_submission,
)
from silentfail.eval.leaderboard.submission import check_task, read_predictions


@pytest.fixture(scope="module")
def transfer_root(tiny_dataset):
    # Five episodes give a two-episode test split, so that one test episode can be missing.
    return tiny_dataset("transfer", n_episodes=5)


@pytest.fixture(scope="module")
def test_split(transfer_root):
    return load_test_split(transfer_root)


def _write(tmp_path, text, name="sub.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _perfect_csv(split, extra_columns=""):
    rows = [f"{e},{float(y)}" for e, y in zip(split.episode_index, split.is_false_success, strict=True)]
    header = "episode_index,score" + extra_columns
    return header + "\n" + "\n".join(rows) + "\n"


def test_test_split_matches_info_json(transfer_root, test_split):
    """The scorer's test split is the one in meta/info.json, labelled from the frames' two labels."""
    info = json.loads((transfer_root / "meta" / "info.json").read_text())
    start, end = map(int, info["splits"]["test"].split(":"))
    assert test_split.episode_index.tolist() == list(range(start, end))
    assert test_split.task == "transfer"
    assert len(test_split.fingerprint) == 64


def test_perfect_submission_on_real_dataset(tmp_path, transfer_root, test_split):
    """A submission equal to the labels scores 1 on every metric defined on the test split."""
    out = tmp_path / "result.json"
    config = ScoreConfig(
        root=str(transfer_root),
        predictions=str(_write(tmp_path, _perfect_csv(test_split))),
        out=str(out),
        n_resamples=200,
    )
    result = score_submission(config)
    assert json.loads(out.read_text()) == result
    assert result["task"] == "transfer" and result["submission"] == "sub"
    assert [e["episode_index"] for e in result["per_episode"]] == test_split.episode_index.tolist()
    for entry in result["per_episode"]:
        assert entry["predicted_label"] == int(entry["is_false_success"])
    defined = {k: v for k, v in result["aggregated"].items() if v["point"] is not None}
    assert defined and all(v["point"] == 1.0 for v in defined.values())
    assert set(result["aggregated"]) == set(METRICS)


def _rows(split, score="0.5", skip=0):
    return "episode_index,score\n" + "".join(f"{e},{score}\n" for e in split.episode_index[skip:])


@pytest.mark.parametrize(
    ("make_text", "message"),
    [
        (lambda s: "", "file is empty"),
        (lambda s: "episode_index,score\n", "header but no rows"),
        (lambda s: "episode,score\n0,0.5\n", "missing column(s) episode_index"),
        (lambda s: _rows(s).replace("score", "prob"), "missing column(s) score"),
        (lambda s: "episode_index,score,confidence\n0,0.5,1\n", "unexpected column(s) confidence"),
        (lambda s: _rows(s) + f"{s.episode_index[0]},0.5\n", "duplicate episode_index"),
        (lambda s: _rows(s, skip=1), "missing 1 test episode(s)"),
        (lambda s: _rows(s) + "0,0.5\n", "are train episodes"),
        (lambda s: _rows(s) + "9999,0.5\n", "are not test episodes"),
        (lambda s: _rows(s).replace(",0.5\n", ",high\n", 1), "non-numeric score"),
        (lambda s: _rows(s, score="nan"), "NaN"),
        (lambda s: _rows(s, score=""), "missing, NaN or infinite score"),
        (lambda s: _rows(s, score="1.2"), "probability in [0, 1]"),
        (lambda s: _rows(s, score="-0.1"), "probability in [0, 1]"),
        (lambda s: _rows(s).replace(f"{s.episode_index[0]},", f"{s.episode_index[0]}.5,", 1), "integers"),
        (
            lambda s: (
                _perfect_csv(s, ",predicted_label").replace("\n", ",yes\n").replace("label,yes", "label")
            ),
            "non-numeric predicted_label",
        ),
        (
            lambda s: _perfect_csv(s, ",predicted_label").replace("\n", ",2\n").replace("label,2", "label"),
            "predicted_label must be 0 or 1",
        ),
        (
            lambda s: (
                _perfect_csv(s, ",task").replace("\n", ",insertion\n").replace("task,insertion", "task")
            ),
            "task column says insertion",
        ),
    ],
)
def test_invalid_submission_gives_one_line_and_no_result(
    tmp_path, transfer_root, test_split, make_text, message
):
    """Each malformed submission raises one line naming the problem and writes no result file."""
    out = tmp_path / "result.json"
    path = _write(tmp_path, make_text(test_split))
    with pytest.raises(ValueError) as err:
        score_submission(ScoreConfig(root=str(transfer_root), predictions=str(path), out=str(out)))
    assert message in str(err.value) and "\n" not in str(err.value)
    assert not out.exists()


def test_file_named_for_other_task_is_refused(tmp_path, transfer_root, test_split):
    """A file whose name names the other task is refused even when its episodes fit."""
    path = _write(tmp_path, _perfect_csv(test_split), name="mydetector_insertion.csv")
    with pytest.raises(ValueError, match="file name names task insertion"):
        score_submission(
            ScoreConfig(root=str(transfer_root), predictions=str(path), out=str(tmp_path / "r.json"))
        )


def test_matching_task_column_and_parquet_are_accepted(tmp_path, transfer_root, test_split):
    """A parquet file with a task column naming the dataset's task scores."""
    frame = pd.DataFrame(
        {
            "episode_index": test_split.episode_index,
            "score": test_split.is_false_success.astype(float),
            "predicted_label": test_split.is_false_success.astype(int),
            "task": "transfer",
        }
    )
    path = tmp_path / "det_transfer.parquet"
    frame.to_parquet(path)
    result = score_submission(
        ScoreConfig(
            root=str(transfer_root), predictions=str(path), out=str(tmp_path / "r.json"), n_resamples=200
        )
    )
    assert result["threshold"] is None  # predicted_label decided


def test_existing_result_is_never_overwritten(tmp_path, transfer_root, test_split):
    """An existing result file is refused before anything is read, and left as it was."""
    out = tmp_path / "result.json"
    out.write_text("keep me")
    path = _write(tmp_path, _perfect_csv(test_split))
    with pytest.raises(FileExistsError):
        score_submission(ScoreConfig(root=str(transfer_root), predictions=str(path), out=str(out)))
    assert out.read_text() == "keep me"


def test_missing_files_raise_file_not_found(tmp_path, transfer_root):
    """A missing predictions file or dataset is a FileNotFoundError naming it."""
    with pytest.raises(FileNotFoundError, match="nope.csv"):
        read_predictions(tmp_path / "nope.csv")
    with pytest.raises(FileNotFoundError, match="info.json"):
        load_test_split(tmp_path)


def _labels(n=400, fs_rate=0.4, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.random(n) < fs_rate).astype(int), rng


def test_perfect_scores_score_one():
    """Scores equal to the labels give every metric 1 with the interval at 1."""
    y, _ = _labels()
    result = score_predictions(np.arange(len(y)), y, y.astype(float), n_resamples=200)
    for value in result["aggregated"].values():
        assert value == {"point": 1.0, "ci_low": 1.0, "ci_high": 1.0}


def test_random_scores_are_near_chance():
    """Uniform random scores give balanced accuracy and AUROC near 0.5, with 0.5 inside the interval."""
    y, rng = _labels(n=2000)
    result = score_predictions(np.arange(len(y)), y, rng.random(len(y)), n_resamples=500)["aggregated"]
    for name in ("balanced_accuracy", "auroc"):
        assert abs(result[name]["point"] - 0.5) < 0.05
        assert result[name]["ci_low"] <= 0.5 <= result[name]["ci_high"]
    assert abs(result["fs_recall"]["point"] - 0.5) < 0.06


def test_flag_everything_gets_full_recall_but_chance_balanced_accuracy():
    """Flagging every episode reaches FS recall 1 but balanced accuracy 0.5: why FS recall is not primary."""
    y, _ = _labels()
    result = score_predictions(np.arange(len(y)), y, np.ones(len(y)), n_resamples=200)["aggregated"]
    assert result["fs_recall"]["point"] == 1.0
    assert result["balanced_accuracy"]["point"] == 0.5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_interval_contains_its_point(seed):
    """For noisy scores, each metric's interval contains its point estimate."""
    y, rng = _labels(n=150, seed=seed)
    score = np.clip(0.6 * y + 0.5 * rng.random(len(y)) - 0.05, 0, 1)
    for name, value in score_predictions(np.arange(len(y)), y, score, n_resamples=300)["aggregated"].items():
        assert value["ci_low"] <= value["point"] <= value["ci_high"], name


def test_predicted_label_overrides_threshold():
    """Given predicted labels decide the label metrics; scores still drive AUROC."""
    y, _ = _labels()
    result = score_predictions(np.arange(len(y)), y, y.astype(float), 1 - y, n_resamples=200)["aggregated"]
    assert result["accuracy"]["point"] == 0.0
    assert result["auroc"]["point"] == 1.0


def test_silentfail_score_prints_one_error_line_and_exits_2(tmp_path, transfer_root, capsys):
    """Through the console script, a bad submission gives one stderr line, exit code 2 and no file."""
    from silentfail.cli.main import main

    out = tmp_path / "result.json"
    bad = _write(tmp_path, "episode_index,score\n")
    assert main(["score", "--root", str(transfer_root), "--predictions", str(bad), "--out", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("silentfail score: error:")
    assert not out.exists()


def test_silentfail_score_writes_result_and_prints_primary_metric(
    tmp_path, transfer_root, test_split, capsys
):
    """Through the console script, a valid submission exits 0 and names the result file."""
    from silentfail.cli.main import main

    out = tmp_path / "result.json"
    good = _write(tmp_path, _perfect_csv(test_split))
    argv = ["score", "--root", str(transfer_root), "--predictions", str(good), "--out", str(out)]
    assert main([*argv, "--n-resamples", "200"]) == 0
    assert "balanced_accuracy" in capsys.readouterr().out and out.is_file()


@pytest.mark.parametrize(
    ("stem", "task", "named"),
    [
        ("mydetector_insertion_bump", "insertion_bump", None),
        ("mydetector_insertion_bump", "insertion", "insertion_bump"),
        ("mydetector_insertion", "insertion_bump", "insertion"),
        ("insertion-bump-v2", "insertion_bump", None),
        ("bumpy_transfer", "transfer", None),
    ],
)
def test_a_task_inside_a_longer_task_name_is_not_named(tmp_path, stem, task, named):
    """The file name names insertion_bump, not insertion, when it holds insertion_bump."""
    path = tmp_path / f"{stem}.csv"
    frame = pd.DataFrame({"episode_index": [0], "score": [0.5]})
    if named is None:
        check_task(frame, path, task)
    else:
        with pytest.raises(ValueError, match=f"file name names task {named} but"):
            check_task(frame, path, task)
