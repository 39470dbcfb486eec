"""Leaderboard submissions: the file format, its validation, and scoring on a dataset's test split.

A submission is one CSV or parquet file per task, one row per test episode:

===============  ======  =====================================================================
column           type    meaning
===============  ======  =====================================================================
episode_index    int     the dataset's episode index; the rows cover the test split exactly
score            float   probability that the episode is a false success, in [0, 1]
predicted_label  0 / 1   optional; 1 = false success. Without it, ``score > 0.5`` decides
task             str     optional; when present every row must name the dataset's task
===============  ======  =====================================================================

The task rule: the scorer cannot tell a file made for the other task from one made for this task
(both test splits can have the same episode indices), so a submission should say which task it is
for, in a ``task`` column or in its file name (``mydetector_insertion.csv``). Either, when present,
must agree with the dataset's task (``meta/silentfail_build.json``); a file name that names a
benchmark task other than the dataset's is refused.

Scoring thresholds label metrics at 0.5 (or uses ``predicted_label``) and computes ranking metrics
from ``score``; every metric gets a 95 % bootstrap interval over the test episodes.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from silentfail import contract

from ..data import schema
from ..measure import metrics
from ..measure.metrics import THRESHOLD
from .answer_key import TestSplit, labels_public, load_answer_key, make_split
from .store import write_result

REQUIRED_COLUMNS = ("episode_index", "score")
OPTIONAL_COLUMNS = ("predicted_label", "task")
# The benchmark's tasks, only to read a task name out of a submission's file name.
BENCHMARK_TASKS = ("transfer", "insertion", "insertion_bump")
# Marks a JSON file as a scored submission, so the leaderboard can skip other JSON files.
RESULT_FORMAT = "silentfail-score/1"
# How many offending episodes an error message lists before it says "and N more".
_SHOW = 5


def check_bootstrap(n_resamples, confidence) -> None:
    """Validate a scoring run's bootstrap settings (every config that scores shares them).

    Raises:
        ValueError: If ``n_resamples`` is not an integer >= 100 or ``confidence`` is outside (0, 1).
    """
    if not isinstance(n_resamples, int) or n_resamples < 100:
        raise ValueError(f"n_resamples must be an integer >= 100, got {n_resamples!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")


def bootstrap_protocol(n_resamples: int, confidence: float, random_state: int) -> dict:
    """The bootstrap settings in a result's ``bootstrap`` shape."""
    return {"n_resamples": n_resamples, "confidence": confidence, "random_state": random_state}


@dataclass(frozen=True)
class ScoreConfig:
    """A scoring job: one submission file against one test split's ground truth.

    Attributes:
        root: Labelled dataset root (a silentfail LeRobot v3.0 dataset) whose test split is scored;
            empty when ``answer_key`` is given.
        predictions: Submission file, ``.csv`` or ``.parquet``.
        out: Result JSON to write; it must not exist yet.
        name: Submission name shown on the leaderboard; empty uses the file's stem.
        n_resamples: Bootstrap resamples per metric.
        confidence: Confidence level of the intervals, in (0, 1).
        random_state: Seed of the bootstrap.
        answer_key: Answer key written by ``silentfail release``, in place of ``root``.
        protocol: A track submission's protocol file (``eval/leaderboard/tracks.py``); empty for the
            main track.
        train_root: With a success-only protocol and an answer key: the labelled training dataset (a
            release's ``<repo>_train``) whose calibration set the submission must score.
    """

    root: str
    predictions: str
    out: str
    name: str = ""
    n_resamples: int = 2000
    confidence: float = 0.95
    random_state: int = 42
    answer_key: str = ""
    protocol: str = ""
    train_root: str = ""

    def __post_init__(self):
        """Validate values and fill the default name."""
        if bool(str(self.root)) == bool(str(self.answer_key)):
            raise ValueError(
                f"give exactly one of root and answer_key, got root={self.root!r}, "
                f"answer_key={self.answer_key!r}"
            )
        if str(self.train_root) and not str(self.protocol):
            raise ValueError(f"train_root needs a track protocol, got train_root={self.train_root!r}")
        for field_name in ("predictions", "out"):
            if not str(getattr(self, field_name)):
                raise ValueError(f"{field_name} must be a path, got ''")
        check_bootstrap(self.n_resamples, self.confidence)
        if not self.name:
            object.__setattr__(self, "name", Path(self.predictions).stem)

    @property
    def bootstrap(self) -> dict:
        """The bootstrap settings, in a result's ``bootstrap`` shape (the builders' keyword arguments)."""
        return bootstrap_protocol(self.n_resamples, self.confidence, self.random_state)


def _list(values) -> str:
    values = list(values)
    shown = ", ".join(str(v) for v in values[:_SHOW])
    return shown + (f" and {len(values) - _SHOW} more" if len(values) > _SHOW else "")


# The dataset's task and per-episode labels, read through the dataset schema.
dataset_task = schema.dataset_task
episode_labels = schema.read_episode_labels


def load_test_split(root: str | Path) -> TestSplit:
    """Read the test split's ground truth from a labelled dataset (its set is ``"labelled"``).

    Raises:
        FileNotFoundError: If the dataset or its build record is missing.
        ValueError: If the split or a label column is missing.
    """
    root = Path(root)
    labels = episode_labels(root)
    record = schema.read_build_record(root)
    info = schema.read_info(root)
    test = schema.read_splits(info, root, required=(contract.TEST_SPLIT,))[contract.TEST_SPLIT]
    absent = sorted(set(test) - set(labels.index))
    if absent:
        raise ValueError(f"dataset at {root}: test episode(s) {_list(absent)} have no data rows")
    test_labels = labels.loc[list(test)]
    return make_split(
        root,
        record.task,
        list(test),
        test_labels["robot_flag"],
        test_labels["gt_success"],
        len(labels),
        test_set="labelled",  # the labels are in the dataset: for development and self-scoring
        public_dataset=record.repo_id,
    )


def load_ground_truth(root: str | Path = "", answer_key: str | Path = "") -> TestSplit:
    """The ground truth from a labelled dataset's test split or from an answer key (exactly one).

    Raises:
        FileNotFoundError: If the dataset or the answer key is missing.
        ValueError: If both or neither are given, or as :func:`load_test_split` and
            :func:`~silentfail.eval.leaderboard.answer_key.load_answer_key`.
    """
    if bool(str(root)) == bool(str(answer_key)):
        raise ValueError("give exactly one of a dataset root and an answer key")
    return load_test_split(root) if str(root) else load_answer_key(answer_key)


def _numbers(raw: pd.Series, column: str, path: Path, where: pd.Series) -> np.ndarray:
    """Parse a column as floats; one line names the first offending rows."""
    if raw.dtype == bool:
        raise ValueError(f"{path}: column {column!r} must hold numbers, got booleans")
    values = pd.to_numeric(raw, errors="coerce").astype(float)
    text = raw.astype(str).str.strip().str.lower()
    bad = values.isna() & ~raw.isna() & ~text.isin(["", "nan", "none", "<na>"])
    if bad.any():
        examples = [f"{w} ({raw[bad].iloc[i]!r})" for i, w in enumerate(where[bad].iloc[:_SHOW])]
        raise ValueError(f"{path}: non-numeric {column} at {_list(examples)}")
    nonfinite = ~np.isfinite(values)
    if nonfinite.any():
        raise ValueError(f"{path}: missing, NaN or infinite {column} at {_list(where[nonfinite])}")
    return values.to_numpy()


def read_predictions(path: str | Path) -> pd.DataFrame:
    """Read a submission file and check its format (not yet its coverage of a dataset).

    Args:
        path: A ``.csv`` or ``.parquet`` file in the submission format (module docstring).

    Returns:
        A frame sorted by episode_index with int64 ``episode_index``, float64 ``score`` and, when
        given, int64 ``predicted_label`` and str ``task``.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: On any format problem, naming it and the offending rows.
    """
    path = Path(path)
    return check_frame(read_table(path), path)


def read_table(path: str | Path) -> pd.DataFrame:
    """The raw table of a ``.csv`` (every cell as text) or ``.parquet`` predictions file, unchecked.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If it is not .csv or .parquet, is empty, or cannot be parsed, naming it.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"predictions file {path} not found")
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise ValueError(f"predictions file must be .csv or .parquet, got {path.name!r}")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: file is empty")
    try:
        if suffix == ".csv":
            # Read every cell as text so that a bad cell is reported rather than silently coerced.
            df = pd.read_csv(path, dtype=str, keep_default_na=False, skipinitialspace=True)
        else:
            df = schema.read_parquet(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, OSError, ValueError) as err:
        raise ValueError(f"{path}: cannot read as {suffix[1:]}: {str(err).splitlines()[0]}") from err
    return df


def check_columns_and_index(
    df: pd.DataFrame, path: Path, required: tuple[str, ...], optional: tuple[str, ...], needs: str = "needs"
) -> tuple[pd.DataFrame, pd.Series, pd.DataFrame]:
    """The first checks of every predictions table (either track's): its columns, its rows, its episode_index.

    Args:
        df: The rows (cells may be text, as read from a CSV).
        path: What to name in messages.
        required: Columns it must have.
        optional: Columns it may have besides.
        needs: Who needs ``required``, in the missing-column message ("needs", "the early_detection
            track needs").

    Returns:
        ``(df, rows, out)``: ``df`` with stripped column names and a fresh index, ``rows`` its rows'
        names for messages (``row 1``, ...), and ``out`` a frame of its int64 ``episode_index``.

    Raises:
        ValueError: On a missing or unexpected column, no rows, or an episode_index that is not an
            integer >= 0, in one line.
    """
    df = df.copy()
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise ValueError(f"{path}: missing column(s) {_list(missing)}; {needs} {', '.join(required)}")
    extra = [c for c in df.columns if c not in required + optional]
    if extra:
        raise ValueError(
            f"{path}: unexpected column(s) {_list(extra)}; allowed: {', '.join(required + optional)}"
        )
    if len(df) == 0:
        raise ValueError(f"{path}: file has a header but no rows")
    df = df.reset_index(drop=True)
    rows = pd.Series([f"row {i + 1}" for i in range(len(df))])
    index = _numbers(df["episode_index"], "episode_index", path, rows)
    not_int = (index != np.round(index)) | (index < 0)
    if not_int.any():
        raise ValueError(f"{path}: episode_index must be integers >= 0, bad at {_list(rows[not_int])}")
    return df, rows, pd.DataFrame({"episode_index": index.astype(np.int64)})


def check_frame(df: pd.DataFrame, path: str | Path) -> pd.DataFrame:
    """Check a submission table's format, as :func:`read_predictions` does for a file.

    Args:
        df: The submission's rows (cells may be text, as read from a CSV).
        path: What to name in messages (the file, or a result's per-episode records).

    Returns:
        The normalized frame (see :func:`read_predictions`).

    Raises:
        ValueError: On any format problem, naming it and the offending rows.
    """
    path = Path(path)
    df, rows, out = check_columns_and_index(df, path, REQUIRED_COLUMNS, OPTIONAL_COLUMNS)
    duplicated = out["episode_index"][out["episode_index"].duplicated()].unique()
    if len(duplicated):
        raise ValueError(f"{path}: duplicate episode_index {_list(sorted(duplicated))}")
    episodes = pd.Series([f"episode {i}" for i in out["episode_index"]])
    out["score"] = _numbers(df["score"], "score", path, episodes)
    outside = (out["score"] < 0) | (out["score"] > 1)
    if outside.any():
        shown = [f"{e} ({s:g})" for e, s in zip(episodes[outside], out["score"][outside], strict=True)]
        raise ValueError(f"{path}: score must be a probability in [0, 1], got {_list(shown)}")
    if "predicted_label" in df.columns:
        label = _numbers(df["predicted_label"].astype(object), "predicted_label", path, episodes)
        bad = ~np.isin(label, (0, 1))
        if bad.any():
            raise ValueError(f"{path}: predicted_label must be 0 or 1, bad at {_list(episodes[bad])}")
        out["predicted_label"] = label.astype(np.int64)
    if "task" in df.columns:
        out["task"] = df["task"].astype(str).str.strip()
    return out.sort_values("episode_index", ignore_index=True)


def check_task(predictions: pd.DataFrame, path: str | Path, task: str) -> None:
    """Refuse a submission whose ``task`` column or file name names another task (module docstring).

    Raises:
        ValueError: If the file is for a task other than ``task``.
    """
    path = Path(path)
    if "task" in predictions.columns:
        named = sorted(set(predictions["task"]))
        if named != [task]:
            raise ValueError(f"{path}: task column says {_list(named)} but the dataset's task is {task!r}")
    stem = f"_{re.sub(r'[^a-z0-9]+', '_', path.stem.lower())}_"
    found = [t for t in BENCHMARK_TASKS if f"_{t}_" in stem]
    # "insertion_bump" holds "insertion": a name found only inside a longer one is not named.
    in_name = [t for t in found if not any(t != u and f"_{t}_" in f"_{u}_" for u in found)]
    if in_name and in_name != [task]:
        raise ValueError(f"{path}: file name names task {_list(in_name)} but the dataset's task is {task!r}")


def check_coverage(predictions: pd.DataFrame, path: str | Path, split: TestSplit) -> None:
    """Require the rows to cover exactly the test split.

    Raises:
        ValueError: On extra or missing episodes, naming them.
    """
    given, test = set(predictions["episode_index"]), set(split.episode_index.tolist())
    extra = sorted(given - test)
    if extra:
        inside = [e for e in extra if e < split.n_episodes]
        where = "are train episodes" if len(inside) == len(extra) else "are not test episodes"
        raise ValueError(
            f"{path}: episode(s) {_list(extra)} {where}; the test split is "
            f"{split.episode_index[0]}..{split.episode_index[-1]}"
        )
    missing = sorted(test - given)
    if missing:
        raise ValueError(f"{path}: missing {len(missing)} test episode(s): {_list(missing)}")


# Every leaderboard metric by its result key: the registry of eval/measure/metrics.py, so that one name means
# one number (and one label) everywhere.
METRICS = metrics.METRIC_KEYS


def _finite_or_none(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def score_predictions(
    episode_index: np.ndarray,
    y_true: np.ndarray,
    score: np.ndarray,
    predicted_label: np.ndarray | None = None,
    n_resamples: int = metrics.N_RESAMPLES,
    confidence: float = metrics.CONFIDENCE,
    random_state: int = 42,
) -> dict:
    """Per-episode records and every metric with its bootstrap interval.

    Args:
        episode_index: (N,) int episode indices.
        y_true: (N,) 1 for a false success, 0 for a true success.
        score: (N,) probability of false success.
        predicted_label: (N,) 0/1 labels, or None to decide by :func:`silentfail.eval.measure.metrics.decide`.
        n_resamples: Bootstrap resamples.
        confidence: Interval confidence level.
        random_state: Bootstrap seed.

    Returns:
        ``{"per_episode": [...], "aggregated": {metric: {"point", "ci_low", "ci_high"}}}``; each record
        holds ``episode_index``, ``score``, ``predicted_label`` and ``is_false_success`` (a result on
        the private test set drops the last: :func:`published_records`). A metric that is undefined on
        these episodes (say, AUROC with one class) has None values.
    """
    y_true = np.asarray(y_true).astype(int)
    score = np.asarray(score, dtype=float)
    if predicted_label is None:
        predicted_label = metrics.decide(score).astype(int)
    scored = metrics.aggregate(
        y_true,
        score,
        predicted_label=predicted_label,
        n_resamples=n_resamples,
        confidence=confidence,
        random_state=random_state,
    )
    aggregated = {
        key: {part: _finite_or_none(value) for part, value in scored[key].items()} for key in METRICS
    }
    per_episode = [
        {"episode_index": int(e), "score": float(s), "predicted_label": int(p), "is_false_success": bool(t)}
        for e, s, p, t in zip(episode_index, score, predicted_label, y_true, strict=True)
    ]
    return {"per_episode": per_episode, "aggregated": aggregated}


def published_records(records: list[dict], split: TestSplit) -> list[dict]:
    """The per-episode records a result scored on ``split`` may store: without truth on the private set.

    A stored result may be published (a Space's results folder, committed entries); on the private test
    set its records would carry the labels the set withholds. Every track's result takes its records from
    here, so this one rule (:func:`~silentfail.eval.leaderboard.answer_key.labels_public`) decides which
    results carry labels.

    Args:
        records: Per-episode records as a scorer returns them, each with ``is_false_success``.
        split: The ground truth they were scored on.

    Returns:
        ``records`` unchanged on a public set; otherwise copies without ``is_false_success``.
    """
    if labels_public(split.test_set):
        return records
    return [{k: v for k, v in r.items() if k != "is_false_success"} for r in records]


def check_predictions(predictions: pd.DataFrame, path: str | Path, split: TestSplit) -> None:
    """Every check of a read submission against a ground truth: its task, then its coverage.

    Raises:
        ValueError: As :func:`check_task` and :func:`check_coverage`.
    """
    check_task(predictions, path, split.task)
    check_coverage(predictions, path, split)


def dataset_record(split: TestSplit) -> dict:
    """What a result records of the ground truth it was scored on: names and counts, never a path."""
    return {
        "root": split.source.name,
        "test_set": split.test_set,
        "public_dataset": split.public_dataset,
        "fingerprint": split.fingerprint,
        "split": "test",
        "n_episodes": len(split.episode_index),
        "n_false_success": int(split.is_false_success.sum()),
    }


def build_result(
    predictions: pd.DataFrame,
    split: TestSplit,
    name: str,
    predictions_file: str,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    random_state: int = 42,
) -> dict:
    """Score checked predictions (see :func:`check_predictions`) into a result dict.

    Args:
        predictions: Rows from :func:`read_predictions`, covering ``split`` exactly.
        split: The ground truth.
        name: Submission name.
        predictions_file: Where the predictions came from, as recorded in the result.
        n_resamples: Bootstrap resamples.
        confidence: Interval confidence level.
        random_state: Bootstrap seed.

    Returns:
        The result dict, shaped like lerobot-eval's eval_info.json. Its ``dataset`` says which set was
        scored (``test_set``: ``"private"``, ``"split"`` or ``"labelled"``, and ``public_dataset``) and
        names the ground truth's folder or key file (``root``) by its name only: a result is published,
        and the scorer's paths are not. For the same reason a result on the private test set records no
        episode's truth (:func:`published_records`).
    """
    predictions = predictions.sort_values("episode_index", ignore_index=True)
    labels = predictions["predicted_label"].to_numpy() if "predicted_label" in predictions else None
    scored = score_predictions(
        predictions["episode_index"].to_numpy(),
        split.is_false_success.astype(int),
        predictions["score"].to_numpy(),
        labels,
        n_resamples=n_resamples,
        confidence=confidence,
        random_state=random_state,
    )
    scored["per_episode"] = published_records(scored["per_episode"], split)
    return {
        "format": RESULT_FORMAT,
        "submission": name,
        "task": split.task,
        "dataset": dataset_record(split),
        "predictions_file": predictions_file,
        "threshold": None if labels is not None else THRESHOLD,
        "bootstrap": bootstrap_protocol(n_resamples, confidence, random_state),
        **scored,
    }


def check_out_free(config: ScoreConfig) -> Path:
    """A scoring job's result file, refused before any work if it exists (a result is never replaced).

    Raises:
        FileExistsError: If ``config.out`` exists.
    """
    out = Path(config.out)
    if out.exists():
        raise FileExistsError(f"result file {out} already exists; choose another --out")
    return out


def score_submission(config: ScoreConfig, split: TestSplit | None = None) -> dict:
    """Validate a submission against its ground truth, score it and write the result JSON.

    Everything is checked before anything is written, and an existing result is never replaced.

    Args:
        config: The job.
        split: Its ground truth, if the caller has already loaded it from ``config.root`` or
            ``config.answer_key``.

    Returns:
        The result dict (also written to ``config.out``), shaped like lerobot-eval's eval_info.json.

    Raises:
        FileExistsError: If ``config.out`` exists.
        FileNotFoundError: If the dataset, the answer key or the predictions file is missing.
        ValueError: On any problem with the submission, in one line.
    """
    out = check_out_free(config)
    split = split or load_ground_truth(config.root, config.answer_key)
    predictions = read_predictions(config.predictions)
    check_predictions(predictions, config.predictions, split)
    # The file's name only: results are published, submitters' paths are not.
    result = build_result(predictions, split, config.name, Path(config.predictions).name, **config.bootstrap)
    write_result(result, out)
    return result
