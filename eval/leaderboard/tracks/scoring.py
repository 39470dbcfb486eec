"""Track submissions: their file formats, their validation, and scoring them into results.

A track submission (:mod:`.protocol`) is a predictions table plus its protocol. The tables, CSV or
parquet, one row per scored item:

**success-only** (``silentfail score --protocol P.json``): every calibration episode and every test
episode, once each

===============  =====================================================================================
column           meaning
===============  =====================================================================================
split            ``calibration`` (an episode of the track's calibration set, an index of the training
                 dataset) or ``test`` (a test episode)
episode_index    the episode's index in its dataset
score            the anomaly score, any finite number, higher for a likelier false success
task             optional; when present every row must name the dataset's task
===============  =====================================================================================

**early detection**: every test episode at every prefix of :data:`.protocol.PREFIXES`, once each

===============  =====================================================================================
column           meaning
===============  =====================================================================================
episode_index    the test episode's index
prefix           the prefix length in frames (50, 100, ..., 400): the score uses frames 0..prefix-1
score            any finite number, higher for a likelier false success
task             optional, as above
===============  =====================================================================================

Only the order of the scores counts (AUROC, recall at a false-alarm rate, an order statistic), so
they need not be probabilities. Every problem stops the scorer with one line naming it, as the main
track's checks do (:mod:`silentfail.eval.leaderboard.submission`).

Scoring: success-only thresholds the test scores at the conformal threshold of the calibration scores
for each alpha (:mod:`silentfail.eval.measure.conformal`) and reports the realized false-alarm rate on
the test true successes and the false-success recall, each with its exact binomial interval, and the
AUROC with its bootstrap interval. Early detection reports :func:`silentfail.eval.measure.early.summarize`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from ...measure import conformal, early, metrics
from ..main_track.scoring import (
    ScoreConfig,
    bootstrap_protocol,
    check_out_free,
    dataset_record,
    load_ground_truth,
    published_records,
)
from ..store import write_result
from ..submission import (
    check_columns_and_index,
    check_coverage,
    check_task,
    listed,
    numeric_column,
    read_table,
)
from ..truth import TestSplit
from .protocol import (
    ALPHAS,
    EARLY,
    PREFIXES,
    SUCCESS_ONLY,
    TRACK_RESULT_FORMAT,
    CalibrationSet,
    Protocol,
    load_calibration,
    read_protocol,
)

COLUMNS = {
    SUCCESS_ONLY: (("split", "episode_index", "score"), ("task",)),
    EARLY: (("episode_index", "prefix", "score"), ("task",)),
}
SPLIT_VALUES = ("calibration", "test")


def alpha_key(metric: str, alpha: float) -> str:
    """The result key of a registry metric at one alpha, e.g. ``fs_recall@0.1``."""
    return f"{metric}@{alpha:g}"


def check_track_frame(df: pd.DataFrame, path: str | Path, track: str) -> pd.DataFrame:
    """Check a track submission table's format (module docstring).

    Args:
        df: The rows (cells may be text, as read from a CSV).
        path: What to name in messages.
        track: :data:`.protocol.SUCCESS_ONLY` or :data:`.protocol.EARLY`.

    Returns:
        The normalized frame: int64 ``episode_index``, float64 ``score``, str ``split`` or int64
        ``prefix``, str ``task`` when given; sorted.

    Raises:
        ValueError: In one line, on a missing or unexpected column, an empty table, a bad value, a
            repeated row, an unknown prefix or split, or (early detection) a missing prefix.
    """
    path = Path(path)
    required, optional = COLUMNS[track]
    df, rows, out = check_columns_and_index(df, path, required, optional, f"the {track} track needs")
    if track == SUCCESS_ONLY:
        out["split"] = df["split"].astype(str).str.strip().str.lower()
        unknown = out["split"][~out["split"].isin(SPLIT_VALUES)]
        if len(unknown):
            raise ValueError(f"{path}: split must be calibration or test, got {listed(sorted(set(unknown)))}")
        keys = ["split", "episode_index"]
    else:
        prefix = numeric_column(df["prefix"], "prefix", path, rows)
        bad = ~np.isin(prefix, PREFIXES)
        if bad.any():
            shown = [f"{r} ({p:g})" for r, p in zip(rows[bad], prefix[bad], strict=True)]
            raise ValueError(
                f"{path}: prefix must be one of {', '.join(map(str, PREFIXES))}, got {listed(shown)}"
            )
        out["prefix"] = prefix.astype(np.int64)
        keys = ["episode_index", "prefix"]
    repeated = out[out.duplicated(keys)]
    if len(repeated):
        shown = [" ".join(f"{k} {v}" for k, v in zip(keys, r, strict=True)) for r in repeated[keys].values]
        raise ValueError(f"{path}: repeated row(s) for {listed(shown)}")
    where = pd.Series([f"{k} {v}" for k, v in zip(out[keys[0]], out[keys[1]], strict=True)])
    out["score"] = numeric_column(df["score"], "score", path, where)
    if "task" in df.columns:
        out["task"] = df["task"].astype(str).str.strip()
    if track == EARLY:
        have = out.groupby("episode_index")["prefix"].apply(set)
        for p in PREFIXES:
            lacking = have.index[[p not in s for s in have]].tolist()
            if lacking:
                raise ValueError(
                    f"{path}: missing prefix {p} for {len(lacking)} episode(s): {listed(lacking)}; every "
                    f"episode needs a score at each of {', '.join(map(str, PREFIXES))}"
                )
    return out.sort_values(keys, ignore_index=True)


def read_track_predictions(path: str | Path, track: str) -> pd.DataFrame:
    """Read a track submission file and check its format (:func:`check_track_frame`).

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: On any format problem, in one line.
    """
    return check_track_frame(read_table(path), path, track)


def check_track_predictions(
    frame: pd.DataFrame, path: str | Path, track: str, split: TestSplit, calibration: CalibrationSet | None
) -> None:
    """Every check of a read track submission against its ground truth: task, then coverage.

    The test rows must cover the test split exactly; a success-only submission's calibration rows must
    be the track's calibration set exactly.

    Raises:
        ValueError: In one line, naming the first problem.
    """
    check_task(frame, path, split.task)
    path = Path(path)
    if track == EARLY:
        check_coverage(frame.drop_duplicates("episode_index"), path, split)
        return
    if calibration is None:
        raise ValueError(f"{path}: the success-only track needs the calibration set of the training data")
    if calibration.task != split.task:
        raise ValueError(f"{path}: calibration set is {calibration.task}'s, the test split {split.task}'s")
    test = frame[frame["split"] == "test"]
    if len(test) == 0:
        raise ValueError(f"{path}: no test rows; give every test episode with split test")
    check_coverage(test, path, split)
    given = set(frame.loc[frame["split"] == "calibration", "episode_index"])
    wanted = set(calibration.episode_index.tolist())
    extra, missing = sorted(given - wanted), sorted(wanted - given)
    if extra:
        raise ValueError(
            f"{path}: calibration episode(s) {listed(extra)} are not in the track's calibration set "
            f"({len(wanted)} held-out true successes of the train split; `silentfail tracks` lists them)"
        )
    if missing:
        raise ValueError(f"{path}: missing {len(missing)} calibration episode(s): {listed(missing)}")


def _clean(value):
    """NaN and infinities to None (JSON has neither), recursively; numpy scalars to Python."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    return value


def score_success_only(
    test_index,
    y_test,
    test_score,
    calibration_index,
    calibration_score,
    alphas=ALPHAS,
    n_resamples: int = metrics.N_RESAMPLES,
    confidence: float = metrics.CONFIDENCE,
    random_state: int = 42,
) -> dict:
    """The success-only track's numbers from anomaly scores (module docstring).

    Args:
        test_index: (n,) test episode indices.
        y_test: (n,) their labels, 1 for a false success.
        test_score: (n,) their anomaly scores.
        calibration_index: (m,) calibration episode indices.
        calibration_score: (m,) their anomaly scores.
        alphas: The false-alarm rates to threshold at.
        n_resamples: Bootstrap resamples of the AUROC.
        confidence: Interval confidence level.
        random_state: Bootstrap seed.

    Returns:
        ``{"per_episode", "calibration", "conformal", "aggregated"}``: per test episode its score,
        truth and whether each alpha's threshold flags it; the calibration scores; per alpha the
        threshold (``None`` for infinite) and its rates; ``aggregated`` holds ``auroc`` and, per alpha,
        ``false_alarm_rate@A`` and ``fs_recall@A`` (``point``, ``ci_low``, ``ci_high``), JSON-ready.
    """
    y = np.asarray(y_test).astype(int)
    score = np.asarray(test_score, dtype=np.float64)
    cal = np.asarray(calibration_score, dtype=np.float64)
    point, low, high = metrics.bootstrap_ci(
        metrics.METRIC_BY_KEY["auroc"].function, y, score, n_resamples, confidence, random_state
    )
    aggregated = {"auroc": {"point": point, "ci_low": low, "ci_high": high}}
    rows = []
    for alpha in alphas:
        evaluated = conformal.evaluate_threshold(
            y, score, conformal.conformal_threshold(cal, alpha), alpha, confidence
        )
        rank = conformal.conformal_rank(len(cal), alpha)
        rows.append({**evaluated, "n_calibration": len(cal), "rank": rank})
        for key in ("false_alarm_rate", "fs_recall"):
            aggregated[alpha_key(key, alpha)] = {k: evaluated[key][k] for k in ("point", "ci_low", "ci_high")}
    flagged = [metrics.decide(score, r["threshold"]) for r in rows]
    per_episode = [
        {
            "episode_index": int(e),
            "score": float(s),
            "is_false_success": bool(t),
            "flagged": [bool(f[i]) for f in flagged],
        }
        for i, (e, s, t) in enumerate(zip(test_index, score, y, strict=True))
    ]
    calibration = [
        {"episode_index": int(e), "score": float(s)} for e, s in zip(calibration_index, cal, strict=True)
    ]
    return _clean(
        {"per_episode": per_episode, "calibration": calibration, "conformal": rows, "aggregated": aggregated}
    )


def score_early(
    test_index,
    y_test,
    scores,
    prefixes=PREFIXES,
    n_resamples: int = metrics.N_RESAMPLES,
    confidence: float = metrics.CONFIDENCE,
    random_state: int = 42,
) -> dict:
    """The early-detection track's numbers (:func:`silentfail.eval.measure.early.summarize`).

    Args:
        test_index: (n,) test episode indices.
        y_test: (n,) their labels.
        scores: (n, n_prefixes) scores, one column per prefix.
        prefixes: The prefixes of the columns.
        n_resamples: Bootstrap resamples.
        confidence: Interval confidence level.
        random_state: Bootstrap seed.

    Returns:
        ``{"per_episode", "aggregated"}``, JSON-ready; the earliest prefix is None where no prefix
        reaches the recall (and where it is undefined).
    """
    y = np.asarray(y_test).astype(int)
    s = np.asarray(scores, dtype=np.float64)
    summary = early.summarize(y, s, prefixes, n_resamples, confidence, random_state)
    per_episode = [
        {"episode_index": int(e), "scores": [float(v) for v in row], "is_false_success": bool(t)}
        for e, row, t in zip(test_index, s, y, strict=True)
    ]
    return _clean({"per_episode": per_episode, "aggregated": summary})


def calibration_record(calibration: CalibrationSet) -> dict:
    """What a result records of the calibration set: its dataset's name, size and fingerprint."""
    return {
        "root": calibration.source.name,
        "fingerprint": calibration.fingerprint,
        "n_episodes": len(calibration.episode_index),
        "n_train_true": calibration.n_train_true,
    }


def build_track_result(
    frame: pd.DataFrame,
    protocol: Protocol,
    split: TestSplit,
    calibration: CalibrationSet | None,
    name: str,
    predictions_file: str,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    random_state: int = 42,
) -> dict:
    """Score checked track predictions (:func:`check_track_predictions`) into a result dict.

    Returns:
        The result: ``format`` (:data:`.protocol.TRACK_RESULT_FORMAT`), ``track``, ``submission``,
        ``task``, ``dataset`` (as the main track's,
        :func:`~silentfail.eval.leaderboard.main_track.scoring.dataset_record`), ``protocol``,
        ``predictions_file``, ``bootstrap``, then the track's own: ``alphas``, ``calibration_set``,
        ``calibration``, ``conformal`` (success-only) or ``prefixes`` (early detection), and
        ``per_episode`` and ``aggregated``; on the private test set the per-episode records carry no
        truth (:func:`~silentfail.eval.leaderboard.main_track.scoring.published_records`).
    """
    truth = dict(zip(split.episode_index.tolist(), split.is_false_success.astype(int).tolist(), strict=True))
    settings = {"n_resamples": n_resamples, "confidence": confidence, "random_state": random_state}
    head = {
        "format": TRACK_RESULT_FORMAT,
        "track": protocol.track,
        "submission": name,
        "task": split.task,
        "dataset": dataset_record(split),
        "protocol": protocol.to_dict(),
        "predictions_file": predictions_file,
        "bootstrap": bootstrap_protocol(n_resamples, confidence, random_state),
    }
    if protocol.track == SUCCESS_ONLY:
        test = frame[frame["split"] == "test"].sort_values("episode_index")
        cal = frame[frame["split"] == "calibration"].sort_values("episode_index")
        index = test["episode_index"].to_numpy()
        scored = score_success_only(
            index,
            [truth[int(e)] for e in index],
            test["score"].to_numpy(),
            cal["episode_index"].to_numpy(),
            cal["score"].to_numpy(),
            **settings,
        )
        scored["per_episode"] = published_records(scored["per_episode"], split)
        return {**head, "alphas": list(ALPHAS), "calibration_set": calibration_record(calibration), **scored}
    wide = frame.pivot(index="episode_index", columns="prefix", values="score").sort_index()[list(PREFIXES)]
    index = wide.index.to_numpy()
    scored = score_early(index, [truth[int(e)] for e in index], wide.to_numpy(), PREFIXES, **settings)
    scored["per_episode"] = published_records(scored["per_episode"], split)
    return {**head, "prefixes": list(PREFIXES), **scored}


def load_track_truth(config: ScoreConfig) -> tuple[Protocol, TestSplit, CalibrationSet | None]:
    """A track scoring job's protocol, test ground truth and (success-only) calibration set.

    Raises:
        FileNotFoundError: If the protocol, the dataset, the key or the training dataset is missing.
        ValueError: If the protocol is refused, or a success-only job has no labelled training data.
    """
    protocol = read_protocol(config.protocol)
    split = load_ground_truth(config.root, config.answer_key)
    calibration = None
    if protocol.track == SUCCESS_ONLY:
        source = config.train_root or config.root
        if not source:
            raise ValueError(
                "the success-only track needs the labelled training data for its calibration set: give "
                "--train-root (a release's <repo>_train) or --root"
            )
        calibration = load_calibration(source)
    return protocol, split, calibration


def score_track_submission(config: ScoreConfig) -> dict:
    """Validate a track submission against its ground truth, score it and write the result JSON.

    Everything is checked before anything is written, and an existing result is never replaced.

    Returns:
        The result dict (also written to ``config.out``).

    Raises:
        FileExistsError: If ``config.out`` exists.
        FileNotFoundError: If a file or dataset it needs is missing.
        ValueError: On any problem with the protocol or the predictions, in one line.
    """
    out = check_out_free(config)
    protocol, split, calibration = load_track_truth(config)
    frame = read_track_predictions(config.predictions, protocol.track)
    check_track_predictions(frame, config.predictions, protocol.track, split, calibration)
    name = Path(config.predictions).name
    result = build_track_result(frame, protocol, split, calibration, config.name, name, **config.bootstrap)
    write_result(result, out)
    return result
