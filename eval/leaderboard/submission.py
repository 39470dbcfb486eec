"""Leaderboard submissions: the predictions file format and its checks, shared by every track.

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

These checks are the main track's scorer's (:mod:`silentfail.eval.leaderboard.main_track.scoring`), the
submission page's and the curation filter's (``silentfail filter``); the tracks' formats
(:mod:`silentfail.eval.leaderboard.tracks.scoring`) start from :func:`read_table` and
:func:`check_columns_and_index`. Each refuses a file in one line that names the problem and the first
offending rows.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..data import schema
from .truth import TestSplit

REQUIRED_COLUMNS = ("episode_index", "score")
OPTIONAL_COLUMNS = ("predicted_label", "task")
# The benchmark's tasks, only to read a task name out of a submission's file name.
BENCHMARK_TASKS = ("transfer", "insertion", "insertion_bump")
# How many offending episodes an error message lists before it says "and N more".
_SHOW = 5


def listed(values) -> str:
    """The first few values, comma-separated, then ``and N more`` (how a message names offending rows)."""
    values = list(values)
    shown = ", ".join(str(v) for v in values[:_SHOW])
    return shown + (f" and {len(values) - _SHOW} more" if len(values) > _SHOW else "")


def numeric_column(raw: pd.Series, column: str, path: Path, where: pd.Series) -> np.ndarray:
    """A column parsed as floats (N,); one line names the first offending rows.

    Raises:
        ValueError: On a boolean column, a cell that is not a number, or a missing or non-finite value.
    """
    if raw.dtype == bool:
        raise ValueError(f"{path}: column {column!r} must hold numbers, got booleans")
    values = pd.to_numeric(raw, errors="coerce").astype(float)
    text = raw.astype(str).str.strip().str.lower()
    bad = values.isna() & ~raw.isna() & ~text.isin(["", "nan", "none", "<na>"])
    if bad.any():
        examples = [f"{w} ({raw[bad].iloc[i]!r})" for i, w in enumerate(where[bad].iloc[:_SHOW])]
        raise ValueError(f"{path}: non-numeric {column} at {listed(examples)}")
    nonfinite = ~np.isfinite(values)
    if nonfinite.any():
        raise ValueError(f"{path}: missing, NaN or infinite {column} at {listed(where[nonfinite])}")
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
        raise ValueError(f"{path}: missing column(s) {listed(missing)}; {needs} {', '.join(required)}")
    extra = [c for c in df.columns if c not in required + optional]
    if extra:
        raise ValueError(
            f"{path}: unexpected column(s) {listed(extra)}; allowed: {', '.join(required + optional)}"
        )
    if len(df) == 0:
        raise ValueError(f"{path}: file has a header but no rows")
    df = df.reset_index(drop=True)
    rows = pd.Series([f"row {i + 1}" for i in range(len(df))])
    index = numeric_column(df["episode_index"], "episode_index", path, rows)
    not_int = (index != np.round(index)) | (index < 0)
    if not_int.any():
        raise ValueError(f"{path}: episode_index must be integers >= 0, bad at {listed(rows[not_int])}")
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
        raise ValueError(f"{path}: duplicate episode_index {listed(sorted(duplicated))}")
    episodes = pd.Series([f"episode {i}" for i in out["episode_index"]])
    out["score"] = numeric_column(df["score"], "score", path, episodes)
    outside = (out["score"] < 0) | (out["score"] > 1)
    if outside.any():
        shown = [f"{e} ({s:g})" for e, s in zip(episodes[outside], out["score"][outside], strict=True)]
        raise ValueError(f"{path}: score must be a probability in [0, 1], got {listed(shown)}")
    if "predicted_label" in df.columns:
        label = numeric_column(df["predicted_label"].astype(object), "predicted_label", path, episodes)
        bad = ~np.isin(label, (0, 1))
        if bad.any():
            raise ValueError(f"{path}: predicted_label must be 0 or 1, bad at {listed(episodes[bad])}")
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
            raise ValueError(f"{path}: task column says {listed(named)} but the dataset's task is {task!r}")
    stem = f"_{re.sub(r'[^a-z0-9]+', '_', path.stem.lower())}_"
    found = [t for t in BENCHMARK_TASKS if f"_{t}_" in stem]
    # "insertion_bump" holds "insertion": a name found only inside a longer one is not named.
    in_name = [t for t in found if not any(t != u and f"_{t}_" in f"_{u}_" for u in found)]
    if in_name and in_name != [task]:
        raise ValueError(f"{path}: file name names task {listed(in_name)} but the dataset's task is {task!r}")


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
            f"{path}: episode(s) {listed(extra)} {where}; the test split is "
            f"{split.episode_index[0]}..{split.episode_index[-1]}"
        )
    missing = sorted(test - given)
    if missing:
        raise ValueError(f"{path}: missing {len(missing)} test episode(s): {listed(missing)}")


def check_predictions(predictions: pd.DataFrame, path: str | Path, split: TestSplit) -> None:
    """Every check of a read submission against a ground truth: its task, then its coverage.

    Raises:
        ValueError: As :func:`check_task` and :func:`check_coverage`.
    """
    check_task(predictions, path, split.task)
    check_coverage(predictions, path, split)
