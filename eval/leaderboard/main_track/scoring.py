"""Scoring a main-track submission: the job, its ground truth, every metric with its interval, the result.

A submission (a predictions file in the format of :mod:`silentfail.eval.leaderboard.submission`, checked
there) is scored against one test split's ground truth: a labelled dataset's test split
(:func:`load_test_split`) or an answer key
(:func:`~silentfail.eval.leaderboard.private_set.answer_key.load_answer_key`). Scoring thresholds label
metrics at 0.5 (or uses ``predicted_label``) and computes ranking metrics from ``score``; every metric
gets a 95 % bootstrap interval over the test episodes. The result is a JSON file shaped like
lerobot-eval's eval_info.json, written whole and never replaced (:func:`score_submission`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from silentfail import contract

from ...data import schema
from ...measure import metrics
from ...measure.metrics import THRESHOLD
from ..private_set.answer_key import load_answer_key
from ..store import write_result
from ..submission import check_predictions, listed, read_predictions
from ..truth import TestSplit, labels_public, make_split

# Marks a JSON file as a scored submission, so the leaderboard can skip other JSON files.
RESULT_FORMAT = "silentfail-score/1"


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
        protocol: A track submission's protocol file (``eval/leaderboard/tracks/protocol.py``); empty
            for the main track.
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


def load_test_split(root: str | Path) -> TestSplit:
    """Read the test split's ground truth from a labelled dataset (its set is ``"labelled"``).

    Raises:
        FileNotFoundError: If the dataset or its build record is missing.
        ValueError: If the split or a label column is missing.
    """
    root = Path(root)
    labels = schema.read_episode_labels(root)
    record = schema.read_build_record(root)
    info = schema.read_info(root)
    test = schema.read_splits(info, root, required=(contract.TEST_SPLIT,))[contract.TEST_SPLIT]
    absent = sorted(set(test) - set(labels.index))
    if absent:
        raise ValueError(f"dataset at {root}: test episode(s) {listed(absent)} have no data rows")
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
            :func:`~silentfail.eval.leaderboard.private_set.answer_key.load_answer_key`.
    """
    if bool(str(root)) == bool(str(answer_key)):
        raise ValueError("give exactly one of a dataset root and an answer key")
    return load_test_split(root) if str(root) else load_answer_key(answer_key)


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
    here, so this one rule (:func:`~silentfail.eval.leaderboard.truth.labels_public`) decides which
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
