"""Re-scoring: nothing a leaderboard entry claims is taken on trust.

Each entry (a result JSON written by ``silentfail score``) is re-scored from its per-episode
predictions against the ground truth the leaderboard is given: a labelled dataset's test split or an
answer key, one per task, or the entries' own per-episode labels, accepted only where they rebuild to
a fingerprint known from the dataset (:func:`recover_truths`; a result on the private test set records
no labels, so its task needs the answer key). An entry whose episodes differ from
that ground truth's, or whose claimed labels, fingerprint, bootstrap protocol or numbers differ from
the recomputed ones, is refused in one line naming its file.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ...measure.metrics import THRESHOLD, decide
from ..private_set.answer_key import answer_keys_from_env
from ..store import read_json_files
from ..submission import check_coverage, check_frame, listed
from ..truth import TEST_SETS, TestSplit, labels_public, split_from_false_successes
from .groups import PRIMARY_METRIC
from .scoring import METRICS, RESULT_FORMAT, dataset_record, load_ground_truth, score_predictions

logger = logging.getLogger(__name__)


def load_truths(roots=(), answer_keys=(), answer_keys_env: str = "") -> dict[str, TestSplit]:
    """The ground truth per task, from labelled dataset roots, answer key files and an environment variable.

    Args:
        roots: Labelled dataset roots.
        answer_keys: Answer key files.
        answer_keys_env: Name of an environment variable holding answer keys
            (:func:`~silentfail.eval.leaderboard.private_set.answer_key.answer_keys_from_env`), or "".

    Raises:
        FileNotFoundError: If a root or key is missing.
        ValueError: If two sources give the same task, or as :func:`load_ground_truth` and
            :func:`~silentfail.eval.leaderboard.private_set.answer_key.answer_keys_from_env`.
    """
    truths: dict[str, TestSplit] = {}
    splits = [load_ground_truth(root=r) for r in roots]
    splits += [load_ground_truth(answer_key=k) for k in answer_keys]
    if answer_keys_env:
        splits += answer_keys_from_env(answer_keys_env)
    for split in splits:
        if split.task in truths:
            raise ValueError(
                f"two ground truths for task {split.task!r}: {truths[split.task].source} and {split.source}"
            )
        truths[split.task] = split
    return truths


def _same(claimed, recomputed) -> bool:
    if claimed is None or recomputed is None:
        return claimed is None and recomputed is None
    return isinstance(claimed, int | float) and math.isclose(claimed, recomputed, rel_tol=0, abs_tol=1e-9)


def rescore_entry(entry: dict, path: str | Path, split: TestSplit, protocol: dict) -> dict:
    """Re-score one entry from its per-episode predictions and check every claim it makes.

    Args:
        entry: A result dict as ``silentfail score`` writes it.
        path: The entry's file, named in every message.
        split: The ground truth of the entry's task.
        protocol: The bootstrap settings (``n_resamples``, ``confidence``, ``random_state``).

    Returns:
        The entry with ``aggregated`` and ``dataset`` replaced by the recomputed values (``dataset``
        names the ground truth's set and public dataset, as the ground truth gives them).

    Raises:
        ValueError: If its predictions do not cover the ground truth's episodes, or a claimed label,
            fingerprint, test set, bootstrap setting or number differs from the recomputed one.
    """
    path = Path(path)
    records = entry.get("per_episode")
    if not isinstance(records, list) or not records or not all(isinstance(r, dict) for r in records):
        raise ValueError(f"{path} has no per-episode predictions; rescore it with `silentfail score`")
    needed = ("episode_index", "score", "predicted_label")
    lacking = sorted({k for r in records for k in needed if k not in r})
    if lacking:
        raise ValueError(f"{path}: per_episode records lack {', '.join(lacking)}")
    where = f"{path} per_episode"
    frame = check_frame(pd.DataFrame({k: [r[k] for r in records] for k in needed}), where)
    check_coverage(frame, where, split)
    truth = split.is_false_success
    # The rows now cover the split's episodes exactly; sorted, they line up with its arrays.
    ordered = sorted(records, key=lambda r: int(r["episode_index"]))
    claimed_truth = np.array(
        [bool(r.get("is_false_success", t)) for r, t in zip(ordered, truth, strict=True)]
    )
    wrong = split.episode_index[claimed_truth != truth]
    if len(wrong):
        raise ValueError(
            f"{path}: claims ground truth that differs from {split.source} at episode(s) {listed(wrong)}"
        )
    dataset = entry.get("dataset") or {}
    if dataset.get("fingerprint") != split.fingerprint:
        raise ValueError(
            f"{path}: scored against other ground truth (fingerprint {str(dataset.get('fingerprint'))[:12]}, "
            f"{split.source} has {split.fingerprint[:12]})"
        )
    claimed_set = dataset.get("test_set", split.test_set)  # a result from before results recorded it
    if claimed_set != split.test_set:
        raise ValueError(
            f"{path}: says it was scored on the {claimed_set!r} test set, but {split.source} is the "
            f"{split.test_set!r} one"
        )
    score = frame["score"].to_numpy()
    labels = frame["predicted_label"].to_numpy()
    threshold = entry.get("threshold")
    if threshold is not None:
        if not _same(threshold, THRESHOLD):
            raise ValueError(f"{path}: threshold {threshold!r}, but the leaderboard decides at {THRESHOLD}")
        off = frame["episode_index"][labels != decide(score)]
        if len(off):
            raise ValueError(
                f"{path}: predicted_label is not score > {THRESHOLD} at episode(s) {listed(off)}"
            )
    claimed_protocol = entry.get("bootstrap") or {}
    if any(not _same(claimed_protocol.get(k), v) for k, v in protocol.items()):
        raise ValueError(
            f"{path}: scored with bootstrap {claimed_protocol}, the leaderboard uses {protocol}; "
            "rescore it with `silentfail score`"
        )
    scored = score_predictions(
        frame["episode_index"].to_numpy(), truth.astype(int), score, labels, **protocol
    )
    claimed = entry.get("aggregated") or {}
    for metric in METRICS:
        for part, value in scored["aggregated"][metric].items():
            said = (claimed.get(metric) or {}).get(part)
            if not _same(said, value):
                raise ValueError(
                    f"{path}: claims {metric} {part} {said!r}, but its predictions score {value!r}"
                )
    rescored = {"aggregated": scored["aggregated"], "dataset": dataset_record(split), "bootstrap": protocol}
    return {**entry, **rescored}


def rescore_entries(entries: list[dict], truths: dict[str, TestSplit], protocol: dict) -> list[dict]:
    """Re-score every entry (see :func:`rescore_entry`) against its task's ground truth.

    Raises:
        ValueError: If an entry's task has no ground truth, or as :func:`rescore_entry`.
    """
    out = []
    for entry in entries:
        path = entry.get("path", entry.get("submission"))
        if entry["task"] not in truths:
            have = ", ".join(sorted(truths)) or "none"
            raise ValueError(
                f"{path}: no ground truth for task {entry['task']!r} (have {have}); "
                "give its --root or --answer-key"
            )
        out.append(rescore_entry(entry, path, truths[entry["task"]], protocol))
    return out


def load_entries(results_dir: str | Path, required: bool = True) -> list[dict]:
    """Every scored submission in ``results_dir`` (``*.json`` with the score format; others skipped).

    Args:
        results_dir: The directory.
        required: Refuse a directory without any entry (a leaderboard); False returns ``[]`` then.

    Raises:
        FileNotFoundError: If the directory does not exist.
        ValueError: If a file is not valid JSON or lacks a field, or (``required``) no entry is found.
    """
    entries = []
    for path, entry in read_json_files(results_dir):
        if not isinstance(entry, dict) or entry.get("format") != RESULT_FORMAT:
            logger.info("skipping %s: not a silentfail score result", path)
            continue
        for key in ("submission", "task", "dataset", "aggregated"):
            if key not in entry:
                raise ValueError(f"{path} lacks {key!r}; rescore it with `silentfail score`")
        if PRIMARY_METRIC not in entry["aggregated"]:
            raise ValueError(f"{path} lacks the primary metric {PRIMARY_METRIC!r}")
        entries.append({**entry, "path": str(path)})
    if not entries and required:
        raise ValueError(f"no score results ({RESULT_FORMAT}) in {results_dir}")
    return entries


def _recorded_set(entry: dict) -> tuple[str, str]:
    """The set an entry says it was scored on: ``(test_set, public_dataset)``.

    A result written before results recorded their set says none. Until then only ``score --root``
    recorded a dataset folder (an answer key is a ``.json`` file), so such a result was scored on a
    labelled dataset's test split; one scored on a key cannot say which key.

    Raises:
        ValueError: If the entry names an unknown set, or says none and was scored on an answer key.
    """
    dataset = entry.get("dataset") or {}
    public = dataset.get("public_dataset") or ""
    if "test_set" in dataset:
        if dataset["test_set"] not in TEST_SETS:
            allowed = ", ".join(TEST_SETS)
            raise ValueError(
                f"{entry['path']}: test_set must be one of {allowed}, got {dataset['test_set']!r}"
            )
        return dataset["test_set"], str(public)
    if str(dataset.get("root", "")).endswith(".json"):
        raise ValueError(
            f"{entry['path']} was scored on an answer key but does not record which test set; "
            "rank it with --answer-key"
        )
    return "labelled", str(public)


def recover_truths(entries: list[dict], known: dict[str, str], source: str | Path) -> dict[str, TestSplit]:
    """Each named task's ground truth rebuilt from its entries' per-episode labels, at a known fingerprint.

    Every entry of a task scored on a public set records each test episode's truth
    (``is_false_success``); they must all agree, and the labels are accepted only where they rebuild
    to the known fingerprint
    (:func:`~silentfail.eval.leaderboard.truth.split_from_false_successes`), which a table made
    from the dataset itself printed. A match is a sha256 preimage: these are the dataset's labels.
    The fingerprint does not say which set they are; the entries' own record does (``dataset``'s
    ``test_set`` and ``public_dataset``, on which they must agree; see :func:`_recorded_set`). Entries
    scored on the private test set record no labels
    (:func:`~silentfail.eval.leaderboard.truth.labels_public`): their task is refused, to be ranked
    with its answer key.

    Args:
        entries: Entries as :func:`load_entries` reads them.
        known: Task to its known fingerprint (64 hex digits or a prefix of at least 12).
        source: Where the entries came from, named in messages and as the truth's source.

    Returns:
        Task to ground truth, one per key of ``known``.

    Raises:
        ValueError: If a task has no entries with per-episode labels, its entries were scored on the
            private test set, two entries disagree on the episodes, their truth or their set, or the
            labels do not rebuild to the known fingerprint.
    """
    truths = {}
    for task, fingerprint in known.items():
        labelled = [e for e in entries if e["task"] == task]
        if not labelled:
            raise ValueError(f"{source}: no {task} entries to rebuild its ground truth from")
        recorded = {entry["path"]: _recorded_set(entry) for entry in labelled}
        if any(not labels_public(test_set) for test_set, _ in recorded.values()):
            raise ValueError(
                f"{source}: the {task} entries were scored on the private test set, whose results record no "
                "labels; rank them with its --answer-key, not --truth-from-entries"
            )
        views = []
        for entry in labelled:
            records = entry.get("per_episode")
            if not isinstance(records, list) or not records:
                raise ValueError(f"{entry['path']} has no per-episode labels to rebuild {task}'s truth from")
            try:
                pairs = sorted((int(r["episode_index"]), bool(r["is_false_success"])) for r in records)
            except (KeyError, TypeError, ValueError) as err:
                raise ValueError(
                    f"{entry['path']}: per_episode records lack episode_index or is_false_success ({err})"
                ) from None
            views.append((entry["path"], pairs))
        first_path, first = views[0]
        for path, pairs in views[1:]:
            if pairs != first:
                raise ValueError(f"{path} and {first_path} record different {task} test episodes or truth")
        kinds = {test_set for test_set, _ in recorded.values()}
        names = {public for _, public in recorded.values() if public}  # an old entry names none
        if len(kinds) > 1 or len(names) > 1:
            shown = ", ".join(f"{Path(p).name}: {k} {n or '(unnamed)'}" for p, (k, n) in recorded.items())
            raise ValueError(f"{source}: the {task} entries record different test sets ({shown})")
        index = np.array([i for i, _ in first], dtype=np.int64)
        truth = np.array([t for _, t in first], dtype=bool)
        truths[task] = split_from_false_successes(
            source,
            task,
            index,
            truth,
            int(index.max()) + 1,
            fingerprint,
            test_set=kinds.pop(),
            public_dataset=names.pop() if names else "",
        )
    return truths
