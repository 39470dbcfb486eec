"""The tracks' tables: track results re-scored, ranked in rank groups per regime, and rendered.

Each track has its own table per regime (task), ranked by the rule of the main track
(eval/leaderboard/main_track/groups.py) with its own metric and paired difference:

* success-only: false-success recall at the conformal threshold for ``alpha`` = :data:`RANK_ALPHA`,
  AUROC among equals; the paired difference is the bootstrap of that recall on the shared test
  episodes, the thresholds held fixed (they are set on the calibration set, not the test split);
* early detection: the area under the AUROC-versus-prefix curve, the whole episode's AUROC among
  equals; the paired difference is that of the area, every prefix on the same resamples.

As on the main track, nothing a result claims is taken on trust (:func:`rescore_track_entry`): each is
re-scored from its per-episode records against the ground truth (and, success-only, the calibration
set) it is given, and refused in one line naming its file where a claim differs. The paired
differences use that ground truth's labels, never a result's own record of them (a result on the
private test set records none).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

from ...measure import compare, early, metrics
from ..main_track.groups import (
    Comparisons,
    Ranking,
    as_difference,
    check_rankable,
    n_tied_with_leader,
    ordered_records,
    rank_groups,
)
from ..main_track.table import headroom_text
from ..main_track.text import difference_text, group_lines, interval_cell, section_opening, settings_text
from ..store import read_json_files
from ..truth import TestSplit
from .protocol import (
    ALPHAS,
    EARLY,
    PREFIXES,
    SUCCESS_ONLY,
    TRACK_NAMES,
    TRACK_RESULT_FORMAT,
    CalibrationSet,
    parse_protocol,
)
from .scoring import alpha_key, build_track_result, check_track_frame, check_track_predictions

logger = logging.getLogger(__name__)

# The success-only table ranks by recall at this false-alarm rate, the looser of the two: at 0.05 the
# threshold is an order statistic of the calibration set's top 5 %, a handful of episodes.
RANK_ALPHA = 0.1
# Where a re-scored number may differ from the claimed one (JSON round trips exactly; this is slack
# for a result written on another machine's floating point).
_TOLERANCE = 1e-9


def _flags(entry: dict, truth: TestSplit, alpha: float) -> np.ndarray:
    column = [float(a) for a in entry["alphas"]].index(alpha)
    return np.array([int(r["flagged"][column]) for r in ordered_records(entry, truth)])


def success_only_difference(
    a: dict, b: dict, truth: TestSplit, protocol: dict, counts: np.ndarray | None
) -> dict:
    """The paired bootstrap difference ``a - b`` in false-success recall at :data:`RANK_ALPHA`."""
    point, low, high = compare.paired_bootstrap_ci(
        metrics.METRIC_BY_KEY["fs_recall"].function,
        truth.is_false_success.astype(int),
        _flags(a, truth, RANK_ALPHA),
        _flags(b, truth, RANK_ALPHA),
        n_resamples=protocol["n_resamples"],
        confidence=protocol["confidence"],
        random_state=protocol["random_state"],
        _counts=counts,
    )
    return as_difference(point, low, high)


def early_difference(a: dict, b: dict, truth: TestSplit, protocol: dict, counts: np.ndarray | None) -> dict:
    """The paired bootstrap difference ``a - b`` in the area under the AUROC-versus-prefix curve."""
    y = truth.is_false_success.astype(int)
    if counts is None:
        counts = metrics.resample_counts(len(y), protocol["n_resamples"], protocol["random_state"])
    scores = [np.array([r["scores"] for r in ordered_records(e, truth)], dtype=float) for e in (a, b)]
    point, low, high = early.paired_area_difference(
        y, scores[0], scores[1], PREFIXES, counts, protocol["confidence"]
    )
    return as_difference(point, low, high)


RANKINGS: dict[str, Ranking] = {
    SUCCESS_ONLY: Ranking(alpha_key("fs_recall", RANK_ALPHA), "auroc", success_only_difference),
    EARLY: Ranking("auroc_area", "auroc_final", early_difference),
}


def load_track_entries(results_dir: str | Path) -> list[dict]:
    """Every track result (``*.json`` of :data:`.protocol.TRACK_RESULT_FORMAT`) in a folder; others skipped.

    Raises:
        FileNotFoundError: If the folder does not exist.
        ValueError: If a file is not valid JSON, or a track result lacks a field or names no known track.
    """
    entries = []
    for path, entry in read_json_files(results_dir):
        if not isinstance(entry, dict) or entry.get("format") != TRACK_RESULT_FORMAT:
            continue
        for key in ("track", "submission", "task", "dataset", "protocol", "per_episode", "aggregated"):
            if key not in entry:
                raise ValueError(f"{path} lacks {key!r}; rescore it with `silentfail score --protocol`")
        if entry["track"] not in TRACK_NAMES:
            raise ValueError(f"{path}: track must be one of {', '.join(TRACK_NAMES)}, got {entry['track']!r}")
        entries.append({**entry, "path": str(path)})
    return entries


def _frame(entry: dict, path: Path) -> pd.DataFrame:
    """The submission table an entry's records hold (the scorer's input, rebuilt)."""
    records = entry["per_episode"]
    if not isinstance(records, list) or not records or not all(isinstance(r, dict) for r in records):
        raise ValueError(f"{path} has no per-episode records; rescore it with `silentfail score --protocol`")
    try:
        if entry["track"] == SUCCESS_ONLY:
            rows = [("test", r["episode_index"], r["score"]) for r in records]
            rows += [("calibration", r["episode_index"], r["score"]) for r in entry.get("calibration") or []]
            return pd.DataFrame(rows, columns=["split", "episode_index", "score"])
        if [int(p) for p in entry.get("prefixes") or []] != list(PREFIXES):
            raise ValueError(f"{path}: prefixes must be {list(PREFIXES)}, got {entry.get('prefixes')!r}")
        rows = [
            (r["episode_index"], p, s) for r in records for p, s in zip(PREFIXES, r["scores"], strict=True)
        ]
        return pd.DataFrame(rows, columns=["episode_index", "prefix", "score"])
    except (KeyError, TypeError) as err:
        raise ValueError(f"{path}: per_episode records lack a field ({err})") from None


def _first_difference(claimed, recomputed, where: str) -> str | None:
    """Where two JSON values first differ (numbers within :data:`_TOLERANCE`), or None."""
    if isinstance(recomputed, dict):
        if not isinstance(claimed, dict):
            return where
        for key, value in recomputed.items():
            found = _first_difference(claimed.get(key), value, f"{where}.{key}")
            if found:
                return found
        return None
    if isinstance(recomputed, list):
        if not isinstance(claimed, list) or len(claimed) != len(recomputed):
            return where
        for i, (c, r) in enumerate(zip(claimed, recomputed, strict=True)):
            found = _first_difference(c, r, f"{where}[{i}]")
            if found:
                return found
        return None
    if isinstance(recomputed, bool) or recomputed is None or isinstance(recomputed, str):
        return None if claimed == recomputed and type(claimed) is type(recomputed) else where
    if isinstance(claimed, bool) or not isinstance(claimed, int | float):
        return where
    return None if abs(claimed - recomputed) <= _TOLERANCE else where


def rescore_track_entry(
    entry: dict, path: str | Path, split: TestSplit, calibration: CalibrationSet | None, settings: dict
) -> dict:
    """Re-score one track result from its records and check every claim it makes.

    Args:
        entry: A track result as :func:`~.scoring.build_track_result` writes it.
        path: Its file, named in messages.
        split: The ground truth of its task.
        calibration: Its task's calibration set (needed for a success-only result).
        settings: The bootstrap settings (``n_resamples``, ``confidence``, ``random_state``).

    Returns:
        The entry with ``aggregated``, ``dataset`` and (success-only) ``conformal`` recomputed.

    Raises:
        ValueError: If its protocol is refused, its records do not cover the ground truth's episodes
            (and calibration set), or a claimed label, fingerprint, set, setting or number differs.
    """
    path = Path(path)
    protocol = parse_protocol(entry.get("protocol"), f"{path} protocol")
    if protocol.track != entry["track"]:
        raise ValueError(
            f"{path}: its protocol's track is {protocol.track!r}, the result's {entry['track']!r}"
        )
    where = f"{path} per_episode"
    frame = check_track_frame(_frame(entry, path), where, protocol.track)
    check_track_predictions(frame, where, protocol.track, split, calibration)
    dataset = entry.get("dataset") or {}
    if dataset.get("fingerprint") != split.fingerprint:
        raise ValueError(
            f"{path}: scored against other ground truth (fingerprint {str(dataset.get('fingerprint'))[:12]}, "
            f"{split.source} has {split.fingerprint[:12]})"
        )
    if dataset.get("test_set", split.test_set) != split.test_set:
        raise ValueError(
            f"{path}: says it was scored on the {dataset.get('test_set')!r} test set, not {split.test_set!r}"
        )
    if protocol.track == SUCCESS_ONLY:
        claimed = (entry.get("calibration_set") or {}).get("fingerprint")
        if claimed != calibration.fingerprint:
            raise ValueError(f"{path}: calibrated on another calibration set than {calibration.source}'s")
        if [float(a) for a in entry.get("alphas") or []] != list(ALPHAS):
            raise ValueError(f"{path}: alphas must be {list(ALPHAS)}, got {entry.get('alphas')!r}")
    said = entry.get("bootstrap") or {}
    if any(said.get(k) != v for k, v in settings.items()):
        raise ValueError(f"{path}: scored with bootstrap {said}, the leaderboard uses {settings}")
    recomputed = build_track_result(
        frame,
        protocol,
        split,
        calibration,
        entry["submission"],
        entry.get("predictions_file", ""),
        **settings,
    )
    for key in ("per_episode", "calibration", "conformal", "aggregated"):
        if key in recomputed:
            found = _first_difference(entry.get(key), recomputed[key], key)
            if found:
                raise ValueError(f"{path}: claims {found} that its predictions do not score")
    kept = {
        k: recomputed[k] for k in ("aggregated", "dataset", "conformal", "calibration_set") if k in recomputed
    }
    return {**entry, **kept}


def rescore_track_entries(
    entries: list[dict], truths: dict[str, TestSplit], calibrations: dict[str, CalibrationSet], settings: dict
) -> list[dict]:
    """Re-score every track result (:func:`rescore_track_entry`) against its task's ground truth.

    Raises:
        ValueError: If a result's task has no ground truth, a success-only result's task no calibration
            set, or as :func:`rescore_track_entry`.
    """
    out = []
    for entry in entries:
        path = entry.get("path", entry.get("submission"))
        if entry["task"] not in truths:
            raise ValueError(
                f"{path}: no ground truth for task {entry['task']!r}; give its --root or --answer-key"
            )
        calibration = calibrations.get(entry["task"])
        if entry["track"] == SUCCESS_ONLY and calibration is None:
            raise ValueError(
                f"{path}: a success-only result needs its task's labelled training data to check the "
                "calibration set; give --root or --train-root"
            )
        out.append(rescore_track_entry(entry, path, truths[entry["task"]], calibration, settings))
    return out


def rank_tracks(
    entries: list[dict], truths: dict[str, TestSplit], comparisons: dict | None = None
) -> dict[tuple[str, str], list[dict]]:
    """Each (track, task)'s entries in rank groups, by the track's :data:`RANKINGS`.

    Args:
        entries: Re-scored track results (or results built from the ground truth).
        truths: Per task, the ground truth the results were scored on, whose labels the paired
            differences use (a private set's results record none).
        comparisons: Per (track, task), paired differences kept from earlier rankings; None keeps none.

    Returns:
        ``{(track, task): entries}`` in track then task order, each as
        :func:`~silentfail.eval.leaderboard.main_track.groups.rank_groups` annotates it.

    Raises:
        ValueError: As :func:`~silentfail.eval.leaderboard.main_track.groups.check_rankable`: a task
            without ground truth, one table's entries scored on other ground truth or bootstrap
            settings, or a name repeated within it.
    """
    tables: dict[tuple[str, str], list[dict]] = {}
    for entry in entries:
        tables.setdefault((entry["track"], entry["task"]), []).append(entry)
    ranked = {}
    for (track, task), group in sorted(
        tables.items(), key=lambda kv: (TRACK_NAMES.index(kv[0][0]), kv[0][1])
    ):
        truth = truths.get(task)
        protocol = check_rankable(group, truth, f"{track} {task}")
        kept = None if comparisons is None else comparisons.setdefault((track, task), Comparisons())
        ranked[(track, task)] = rank_groups(group, truth, protocol, kept, RANKINGS[track])
    return ranked


def _prefix_cell(value: dict | None) -> str:
    """The earliest prefix as frames: None (not reached by the last prefix) reads "not reached"."""
    if not value or value.get("point") is None:
        return "not reached"
    high = "not reached" if value.get("ci_high") is None else f"{value['ci_high']:.0f}"
    low = "?" if value.get("ci_low") is None else f"{value['ci_low']:.0f}"
    return f"{value['point']:.0f} [{low}, {high}]"


def decision_line(decision: dict | None) -> str:
    """One line saying where a regime's failure is decided (:mod:`silentfail.eval.data.decision`)."""
    if not decision:
        return ""
    span = (
        f"step {decision['first_step']}"
        if decision["first_step"] == decision["last_step"]
        else f"steps {decision['first_step']}-{decision['last_step']}"
    )
    return (
        f"Where the failure is decided: the **{decision['event']}**, {span} ({decision['description']}; "
        f"median {decision['median_step']:g} over {decision['n_episodes']} episodes; "
        f"from {decision['source']})."
    )


TRACK_TITLES = {SUCCESS_ONLY: "Success-only track", EARLY: "Early-detection track"}
# Each track's ranking metric (:data:`RANKINGS`), as its rank groups' line and the page's status name it.
METRIC_TEXTS = {SUCCESS_ONLY: f"FS recall at α = {RANK_ALPHA:g}", EARLY: "AUROC area"}
TRACK_INTRODUCTIONS = {
    SUCCESS_ONLY: (
        "Detectors trained on the training split's true successes alone; anomaly scores thresholded by split "
        "conformal prediction on held-out true successes (the calibration set) at each false-alarm rate α. "
        "**FA rate** is the false-alarm rate realized on the test split's true successes, **FS recall** "
        "the share of false successes flagged at that threshold, each with its exact (Clopper-Pearson) "
        "interval; ✓ marks a false-alarm interval that covers α. AUROC carries a bootstrap interval. "
        f"Ranked by FS recall at α = {RANK_ALPHA:g} in rank groups (paired bootstrap on the test episodes)."
    ),
    EARLY: (
        "A score per test episode at each prefix (frames 0 to p-1), p = "
        f"{', '.join(map(str, PREFIXES))}. **AUROC area** is the area under the AUROC-versus-prefix "
        "curve over the prefix range (an AUROC averaged over time); **earliest prefix** is the first p at "
        f"which FS recall reaches {early.EARLY_RECALL:g} at a false-alarm rate of at most "
        f"{metrics.EARLY_FALSE_ALARM:g}. Bootstrap intervals; ranked by AUROC area in rank groups "
        "(paired bootstrap on the test episodes)."
    ),
}


def _success_only_table(group: list[dict]) -> list[str]:
    header = ["Rank", "Submission", f"Δ FS recall @ α={RANK_ALPHA:g}", "AUROC"]
    for alpha in ALPHAS:
        header += [f"FA rate @ α={alpha:g}", f"FS recall @ α={alpha:g}"]
    lines = ["| " + " | ".join(header) + " |", "|---:|---|---|" + "---|" * (len(header) - 3)]
    for entry in group:
        covers = {float(r["alpha"]): r["covers_alpha"] for r in entry.get("conformal") or []}
        cells = [str(entry["rank"]), entry["submission"]]
        cells.append("leader" if entry["leader"] else difference_text(entry["vs_leader"]))
        cells.append(interval_cell(entry["aggregated"].get("auroc")))
        for alpha in ALPHAS:
            mark = " ✓" if covers.get(float(alpha)) else " ✗"
            cells.append(interval_cell(entry["aggregated"].get(alpha_key("false_alarm_rate", alpha))) + mark)
            cells.append(interval_cell(entry["aggregated"].get(alpha_key("fs_recall", alpha))))
        lines.append("| " + " | ".join(cells) + " |")
    # Every entry shares the calibration set's size, so an infinite threshold is the table's, not an entry's.
    unbounded = sorted(
        {float(r["alpha"]) for e in group for r in e.get("conformal") or [] if r["threshold"] is None}
    )
    if unbounded:
        n = (group[0].get("calibration_set") or {}).get("n_episodes", "?")
        shown = ", ".join(f"α = {a:g}" for a in unbounded)
        lines += [
            "",
            f"At {shown} the {n} calibration episodes are too few for a finite threshold "
            "(it needs n >= 1/α - 1): nothing is flagged there.",
        ]
    return lines


def _early_table(group: list[dict]) -> list[str]:
    header = ["Rank", "Submission", "Δ AUROC area", "AUROC area", "Earliest prefix"]
    header += [f"AUROC @ {p}" for p in PREFIXES]
    lines = ["| " + " | ".join(header) + " |", "|---:|---|---|" + "---|" * (len(header) - 3)]
    for entry in group:
        per_prefix = {int(r["prefix"]): r for r in entry["aggregated"].get("per_prefix") or []}
        cells = [str(entry["rank"]), entry["submission"]]
        cells.append("leader" if entry["leader"] else difference_text(entry["vs_leader"]))
        cells.append(interval_cell(entry["aggregated"].get("auroc_area")))
        cells.append(_prefix_cell(entry["aggregated"].get("earliest_prefix")))
        cells += [interval_cell((per_prefix.get(p) or {}).get("auroc"), 2) for p in PREFIXES]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def render_tracks(ranked: dict[tuple[str, str], list[dict]], decisions: dict[str, dict] | None = None) -> str:
    """The tracks' tables as Markdown: per track its introduction, then per regime its table and groups.

    Args:
        ranked: :func:`rank_tracks`'s result.
        decisions: Per task, where its failure is decided
            (:func:`silentfail.eval.data.decision.decision_window`), shown above its early-detection
            table; None or a missing task shows none.
    """
    lines: list[str] = []
    for track in TRACK_NAMES:
        tables = [(task, group) for (t, task), group in ranked.items() if t == track]
        if not tables:
            continue
        lines += ["", f"# {TRACK_TITLES[track]}", "", TRACK_INTRODUCTIONS[track]]
        for task, group in tables:
            dataset, protocol = group[0]["dataset"], group[0].get("bootstrap") or {}
            leader = next(e for e in group if e["leader"])
            tied = n_tied_with_leader(group, RANKINGS[track])
            picked = (
                f" (picked by name among {tied} tied entries: the reference of Δ, not a ranking)"
                if tied > 1
                else ""
            )
            n_test, n_false = dataset.get("n_episodes", 0), dataset.get("n_false_success", 0)
            summary = (
                f"{n_test} test episodes ({n_test - n_false} true, {n_false} false successes); "
                f"{settings_text(dataset, protocol)}"
            )
            if track == SUCCESS_ONLY:
                cal = group[0].get("calibration_set") or {}
                summary += (
                    f"; calibration set {cal.get('n_episodes', '?')} of the train split's "
                    f"{cal.get('n_train_true', '?')} true successes "
                    f"(`{str(cal.get('fingerprint', ''))[:12]}`)"
                )
            lines += section_opening(f"{TRACK_TITLES[track]}: {task}", dataset)
            line = decision_line((decisions or {}).get(task)) if track == EARLY else ""
            if line:
                lines += ["", line]
            lines += ["", f"{summary}; leader **{leader['submission']}**{picked}.", ""]
            lines += _success_only_table(group) if track == SUCCESS_ONLY else _early_table(group)
            lines += ["", *group_lines(group, METRIC_TEXTS[track])]
            lines += ["", headroom_text(leader, RANKINGS[track].metric, METRIC_TEXTS[track])]
    return "\n".join(lines).lstrip("\n") + "\n"
