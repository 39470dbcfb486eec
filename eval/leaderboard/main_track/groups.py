"""Rank groups: which leaderboard entries one task's test set can tell apart.

A leaderboard position claims that one detector beats another. On 150 test episodes that claim often
has no support, so entries are ranked in groups, by the paired bootstrap difference in the ranking
metric (:data:`PRIMARY_METRIC`, balanced accuracy) on the task's shared test episodes
(:func:`silentfail.eval.measure.compare.paired_bootstrap_ci`; every resample draws one set of
episodes and scores both entries on it, with the seed and resample count the entries' own intervals
used), against the truth of the ground truth the table is ranked on, never an entry's own record of
it (a result on the private test set records none). The rule:

1. Entries are considered in order of balanced accuracy, highest first. The first is the **leader**,
   the reference of every entry's ``vs_leader`` difference; among equal balanced accuracies the
   higher AUROC, then the first name, is taken (a choice of reference, not a ranking).
2. The leader opens rank group 1. Walking down, an entry whose paired difference against the
   current group's first entry (its *opener*) has an interval that includes zero joins that group;
   the first entry whose interval excludes zero (:func:`~silentfail.eval.measure.compare.separated`)
   opens the next group, and the walk goes on against it.
3. Entries with equal balanced accuracy are placed together, so equal numbers never get different
   ranks: they join the current group unless every one of them is separated from its opener, and
   otherwise open the next group together.
4. A group's entries share one rank number, the group's, and are listed by name; that order is not a
   ranking.

A rank therefore says only what the test set shows: rank 1 holds every entry not separated from the
leader down to the first one that is; a later group opens where the test set separates an entry from
the previous group's opener. Each entry's own difference against the leader is shown beside it.

A task is **saturated** (:func:`saturated`) when every entry's balanced-accuracy interval reaches
1.0: its test set cannot show that any entry falls short of a perfect score.

The same rule ranks the other tracks' tables (eval/leaderboard/tracks/table.py), each by its own
metric and paired difference: a :class:`Ranking` names them, and :data:`MAIN_RANKING` is the main
track's.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ...measure import compare, metrics
from ..truth import TestSplit

# The ranking metric (why balanced accuracy: eval/leaderboard/main_track/table.py) and the one that picks the
# leader among equal balanced accuracies.
PRIMARY_METRIC = "balanced_accuracy"
TIEBREAK_METRIC = "auroc"
# Two balanced accuracies closer than this are equal (both come from integer counts of 150-odd episodes).
_EQUAL = 1e-12


def _point(entry: dict, metric: str) -> float:
    value = (entry["aggregated"].get(metric) or {}).get("point")
    return -math.inf if value is None else float(value)


def ordered_records(entry: dict, truth: TestSplit) -> list[dict]:
    """An entry's per-episode records in episode order, checked to be on ``truth``'s test episodes.

    Args:
        entry: A result dict with ``per_episode`` records (each with ``episode_index``), of any track.
        truth: The ground truth of its task.

    Returns:
        The records, sorted by ``episode_index``: the i-th is ``truth``'s i-th episode's.

    Raises:
        ValueError: If the entry has no per-episode records, or its episodes are not ``truth``'s.
    """
    records = entry.get("per_episode")
    if not records:
        raise ValueError(f"{entry.get('submission')!r} has no per-episode records to compare")
    ordered = sorted(records, key=lambda r: int(r["episode_index"]))
    if [int(r["episode_index"]) for r in ordered] != truth.episode_index.tolist():
        raise ValueError(
            f"{entry.get('submission')!r} was not scored on the test episodes of its task's ground truth"
        )
    return ordered


def decisions(entry: dict, truth: TestSplit) -> np.ndarray:
    """A main-track entry's decisions on ``truth``'s test episodes, in their order.

    Args:
        entry: A result dict with ``per_episode`` records (``episode_index``, ``predicted_label``), as
            re-scored by the leaderboard.
        truth: The ground truth of its task.

    Returns:
        (n,) int decisions, aligned with ``truth.episode_index``.

    Raises:
        ValueError: As :func:`ordered_records`.
    """
    return np.array([int(r["predicted_label"]) for r in ordered_records(entry, truth)], dtype=np.int64)


def paired_difference(
    a: dict, b: dict, truth: TestSplit, protocol: dict, _counts: np.ndarray | None = None
) -> dict:
    """The paired bootstrap difference ``a - b`` in balanced accuracy on their shared test episodes.

    Args:
        a: An entry (see :func:`decisions`).
        b: Another entry of the same task.
        truth: The ground truth both were scored on: its labels are the ones compared against.
        protocol: ``n_resamples``, ``confidence`` and ``random_state`` of the bootstrap.
        _counts: The resamples' episode multiplicities, if already drawn from ``protocol``
            (:func:`rank_groups` draws them once per task).

    Returns:
        ``{"point", "ci_low", "ci_high", "separated"}``; ``separated`` is True when the interval
        excludes zero. Undefined values are None.

    Raises:
        ValueError: If either entry does not cover ``truth``'s episodes (:func:`ordered_records`).
    """
    # Decisions, not scores: 0/1 pass through decide() unchanged, so a given predicted_label counts.
    point, low, high = compare.paired_bootstrap_ci(
        metrics.METRIC_BY_KEY[PRIMARY_METRIC].function,
        truth.is_false_success.astype(int),
        decisions(a, truth),
        decisions(b, truth),
        n_resamples=protocol["n_resamples"],
        confidence=protocol["confidence"],
        random_state=protocol["random_state"],
        _counts=_counts,
    )
    return as_difference(point, low, high)


def as_difference(point: float, low: float, high: float) -> dict:
    """A paired difference in a table's shape: ``{"point", "ci_low", "ci_high", "separated"}``.

    Undefined (non-finite) values become None; ``separated`` is True when the interval excludes zero.
    """
    # + 0.0 turns a -0.0 (two equal entries) into 0.0, so it prints without a sign.
    finite = [v + 0.0 if math.isfinite(v) else None for v in (point, low, high)]
    separated = finite[1] is not None and finite[2] is not None and compare.separated(low, high)
    return {"point": finite[0], "ci_low": finite[1], "ci_high": finite[2], "separated": separated}


def _equal(a: float, b: float) -> bool:
    return a == b or abs(a - b) <= _EQUAL  # a == b: both undefined (-inf)


def _blocks(ordered: list[dict], metric: str = PRIMARY_METRIC) -> list[list[dict]]:
    """Consecutive runs of equal ``metric`` (balanced accuracy by default)."""
    blocks: list[list[dict]] = []
    for entry in ordered:
        if blocks and _equal(_point(entry, metric), _point(blocks[-1][0], metric)):
            blocks[-1].append(entry)
        else:
            blocks.append([entry])
    return blocks


@dataclass(frozen=True)
class Ranking:
    """What a table is ranked by.

    Attributes:
        metric: The ranking metric's key in an entry's ``aggregated`` (higher is better).
        tiebreak: The key that picks the leader among equal values of ``metric``.
        difference: ``(a, b, truth, protocol, counts) -> {"point", "ci_low", "ci_high", "separated"}``,
            the paired bootstrap difference ``a - b`` in ``metric`` against ``truth``'s labels
            (``counts``: the resamples' episode multiplicities, drawn once per task, or None).
    """

    metric: str
    tiebreak: str
    difference: Callable


# The main track's: balanced accuracy, AUROC among equals, paired_difference.
MAIN_RANKING = Ranking(PRIMARY_METRIC, TIEBREAK_METRIC, paired_difference)


class Comparisons:
    """The paired differences already computed among one task's entries, kept between rankings.

    A stored entry never changes, so neither does its difference against another: a server that ranks
    again after each upload computes only the new entry's comparisons. Keys are submission names,
    unique within a task; use one instance per task and bootstrap protocol.
    """

    def __init__(self):
        self.counts: dict[tuple[int, int, int], np.ndarray] = {}
        self.differences: dict[tuple[str, str], dict] = {}


def rank_groups(
    entries: list[dict],
    truth: TestSplit,
    protocol: dict,
    comparisons: Comparisons | None = None,
    ranking: Ranking = MAIN_RANKING,
) -> list[dict]:
    """One task's entries in rank groups (module docstring).

    Args:
        entries: The task's entries, scored on one ground truth, names unique.
        truth: That ground truth: the paired differences compare the entries against its labels.
        protocol: The bootstrap settings of the entries' intervals, used for the paired differences.
        comparisons: Differences kept from earlier rankings of this task (filled in here); None keeps none.
        ranking: The metric, tie-break and paired difference to rank by; the main track's by default.

    Returns:
        Copies of the entries in listing order (rank, then name), each with ``rank`` (its group's
        number, from 1), ``leader`` (bool), ``opens_group`` (bool), ``vs_leader`` (the paired
        difference against the leader, None for the leader), ``vs_opener`` (against its group's
        first entry, None for that entry) and ``separated_from`` (for the first entry of a group after
        the first: the previous group's first entry, ``submission``, and the difference against it;
        None otherwise).

    Raises:
        ValueError: As :func:`ordered_records` and ``ranking.difference``.
    """
    ordered = sorted(
        entries,
        key=lambda e: (-_point(e, ranking.metric), -_point(e, ranking.tiebreak), e["submission"]),
    )
    if not ordered:
        return []
    leader = ordered[0]
    comparisons = Comparisons() if comparisons is None else comparisons
    ordered_records(leader, truth)  # a lone entry is checked too, though it is compared with none
    n = len(truth.episode_index)
    draw = (n, protocol["n_resamples"], protocol["random_state"])
    # One set of resamples for every comparison of the task, the draws of the entries' own intervals.
    if draw not in comparisons.counts and n >= 2:
        comparisons.counts[draw] = metrics.resample_counts(*draw)
    counts = comparisons.counts.get(draw)

    def versus(a: dict, b: dict) -> dict:
        key = (a["submission"], b["submission"])
        if key not in comparisons.differences:
            comparisons.differences[key] = ranking.difference(a, b, truth, protocol, counts)
        return comparisons.differences[key]

    placed: list[dict] = []
    opener, number, separated_from = None, 0, None
    for block in _blocks(ordered, ranking.metric):
        if opener is None or all(versus(e, opener)["separated"] for e in block):
            if opener is not None:
                separated_from = {"submission": opener["submission"], **versus(block[0], opener)}
            opener, number = block[0], number + 1
        for entry in block:
            placed.append(
                {
                    **entry,
                    "rank": number,
                    "leader": entry is leader,
                    "opens_group": entry is opener,
                    "separated_from": separated_from if entry is opener else None,
                    "vs_leader": None if entry is leader else versus(entry, leader),
                    "vs_opener": None if entry is opener else versus(entry, opener),
                }
            )
    return sorted(placed, key=lambda e: (e["rank"], e["submission"]))


def check_rankable(group: list[dict], truth: TestSplit | None, table: str) -> dict:
    """Check that one table's entries can be ranked together on ``truth``; their bootstrap settings.

    Args:
        group: The table's entries (one task's, of one track).
        truth: The ground truth they are ranked on; None when none was given for their task.
        table: The table's name in messages (the task, or the track and task).

    Returns:
        The bootstrap settings the entries share (their ``bootstrap``), for :func:`rank_groups`.

    Raises:
        ValueError: If there is no ground truth, the entries were scored on different ground truths or
            on another than ``truth``, a name repeats, or their bootstrap settings differ or are missing.
    """
    if truth is None:
        raise ValueError(f"{table}: no ground truth to rank its results on; give its --root or --answer-key")
    fingerprints = sorted({e["dataset"].get("fingerprint") for e in group}, key=str)
    if len(fingerprints) > 1:
        raise ValueError(
            f"{table} results were scored on different test sets (fingerprints "
            f"{', '.join(map(str, fingerprints))}); rescore them on one dataset"
        )
    if fingerprints[0] != truth.fingerprint:
        raise ValueError(
            f"{table} results were scored on other ground truth (fingerprint {str(fingerprints[0])[:12]}) "
            f"than {truth.source.name}'s ({truth.fingerprint[:12]})"
        )
    names = [e["submission"] for e in group]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"{table}: submission name(s) {', '.join(repeated)} appear more than once")
    protocols = {json.dumps(e.get("bootstrap"), sort_keys=True) for e in group}
    if len(protocols) > 1 or not group[0].get("bootstrap"):
        raise ValueError(
            f"{table} results were scored with different bootstrap settings: {sorted(protocols)}"
        )
    return group[0]["bootstrap"]


def saturated(entries: list[dict], metric: str = PRIMARY_METRIC) -> bool:
    """Whether every entry's interval of ``metric`` (balanced accuracy by default) reaches 1.0.

    Then the test set cannot show that any entry falls short of a perfect score. False without entries
    or where an interval is undefined.
    """
    highs = [(e["aggregated"].get(metric) or {}).get("ci_high") for e in entries]
    return bool(highs) and all(h is not None and h >= 1 - _EQUAL for h in highs)


def headroom(entry: dict, metric: str = PRIMARY_METRIC) -> dict | None:
    """How far an entry's ``metric`` is from a perfect 1.0, against the width of its own interval.

    Returns:
        ``{"point", "short", "width", "widths", "reaches_one"}``: the shortfall ``1 - point``, the
        interval's width, the shortfall in widths (None for a zero-width interval) and whether the
        interval reaches 1.0; None where the metric or its interval is undefined.
    """
    value = entry["aggregated"].get(metric) or {}
    point, low, high = value.get("point"), value.get("ci_low"), value.get("ci_high")
    if point is None or low is None or high is None:
        return None
    width = high - low
    return {
        "point": point,
        "short": 1.0 - point,
        "width": width,
        "widths": (1.0 - point) / width if width > _EQUAL else None,
        "reaches_one": high >= 1 - _EQUAL,
    }


def n_perfect(entries: list[dict], metric: str = PRIMARY_METRIC) -> int:
    """How many entries have a ``metric`` (balanced accuracy by default) of 1.0."""
    return sum(_point(e, metric) >= 1 - _EQUAL for e in entries)


def n_tied_with_leader(ranked: list[dict], ranking: Ranking = MAIN_RANKING) -> int:
    """How many entries share the leader's ranking metric and tie-break, the leader included.

    Args:
        ranked: One task's entries as :func:`rank_groups` returns them.
        ranking: What they were ranked by.

    Returns:
        The count; above 1, the leader was picked among them by name (rule 1).
    """
    leader = next((e for e in ranked if e["leader"]), None)
    if leader is None:
        return 0
    metrics_ = (ranking.metric, ranking.tiebreak)
    return sum(all(_equal(_point(e, m), _point(leader, m)) for m in metrics_) for e in ranked)
