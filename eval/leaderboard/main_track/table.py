"""The main track's table: scored submissions ranked per task in rank groups, rendered as Markdown.

Primary metric: **balanced accuracy**, the mean of false-success recall and true-success recall at
the submission's own decision (``score > 0.5``, the rule of eval/measure/metrics.py ``decide``, or its
``predicted_label``). Why this one:

* false-success recall alone rewards flagging everything (recall 1.0 and no useful curation); balanced
  accuracy scores that detector at exactly 0.5;
* plain accuracy rewards always answering the majority class, and the false-success rate differs by
  task (about 48 % and 32 % in the paper); balanced accuracy has chance level 0.5 on both tasks;
* a curation step acts on a decision, not on a ranking, so a threshold-free metric such as AUROC
  cannot be the primary one; AUROC picks the leader among equal balanced accuracies and is shown with
  the rest.

Every metric is shown with its bootstrap interval. Positions are rank groups (:mod:`.groups`): entries
share a rank where the paired bootstrap difference in balanced accuracy on the shared test episodes does
not separate them, and each entry's paired difference against the leader is shown.

Nothing an entry claims is taken on trust. Each entry is re-scored from its per-episode predictions
against the ground truth the leaderboard is given (a labelled dataset's test split or an answer key,
one per task, or the entries' own labels accepted at a known fingerprint); an entry whose episodes
differ from that ground truth's, or whose claimed labels, fingerprint, bootstrap protocol or numbers
differ from the recomputed ones, is refused in one line naming its file. The table shows the
recomputed numbers and the ground truth's own fingerprint.
"""

from __future__ import annotations

from pathlib import Path

from ...measure.metrics import metric_label
from ..truth import TestSplit
from .groups import (
    PRIMARY_METRIC,
    Comparisons,
    check_rankable,
    headroom,
    n_perfect,
    n_tied_with_leader,
    paired_difference,
    rank_groups,
    saturated,
)
from .rescore import load_entries, rescore_entries
from .scoring import ScoreConfig, check_out_free, load_ground_truth, score_submission
from .text import difference_text, group_lines, interval_cell, section_opening, settings_text

# Table columns after rank, name and the difference to the leader: result key, header.
COLUMNS = tuple(
    (key, metric_label(key))
    for key in (
        "balanced_accuracy",
        "fs_recall",
        "ts_recall",
        "macro_f1",
        "accuracy",
        "auroc",
        "precision_at_95_recall",
    )
)


def rank(
    entries: list[dict], truths: dict[str, TestSplit], comparisons: dict[str, Comparisons] | None = None
) -> dict[str, list[dict]]:
    """Group entries by task and place each task's entries in rank groups (:mod:`.groups`).

    Args:
        entries: Re-scored entries (:func:`rescore_entries`), or results built from the ground truth.
        truths: Per task, the ground truth the entries were scored on: the rank groups compare them
            against its labels, never against the entries' own records (a private set's carry none).
        comparisons: Per task, the paired differences kept from earlier rankings (filled in here), for a
            caller that ranks again after each new entry; None keeps none.

    Returns:
        Task to its entries in listing order (rank, then name), each annotated as
        :func:`~.groups.rank_groups` annotates it.

    Raises:
        ValueError: As :func:`~.groups.check_rankable`: a task without
            ground truth, entries scored on other ground truth or bootstrap settings, a repeated name.
    """
    by_task: dict[str, list[dict]] = {}
    for entry in entries:
        by_task.setdefault(entry["task"], []).append(entry)
    ranked = {}
    for task, group in sorted(by_task.items()):
        truth = truths.get(task)
        protocol = check_rankable(group, truth, task)
        kept = None if comparisons is None else comparisons.setdefault(task, Comparisons())
        ranked[task] = rank_groups(group, truth, protocol, kept)
    return ranked


INTRODUCTION = (
    "# Leaderboard: false-success detection",
    "",
    "Ranked by **balanced accuracy**, in rank groups; see `eval/leaderboard/SUBMITTING.md` for the",
    "format, the rule and why. Brackets give bootstrap intervals over the test episodes. **Δ vs leader**",
    "is the paired bootstrap difference in balanced accuracy against the task's leader on the same test",
    "episodes. The leader opens rank 1; an entry whose paired difference against its group's first entry",
    "has an interval that includes zero shares that group's rank, and the first entry separated from it",
    "opens the next. Entries that share a rank are listed by name: that order is not a ranking.",
    "",
    "Each task opens with the test set it was scored on. The leaderboard ranks on each task's private",
    "test set (`<repo>_private_test`, labels withheld); a table scored on a public test split, whose",
    "labels anyone can read or rebuild, is for development and self-scoring.",
)


def headroom_text(leader: dict, metric: str = PRIMARY_METRIC, label: str = "balanced accuracy") -> str:
    """One line: how far the leader's ``metric`` (named ``label``) is from 1.0, in widths of its interval."""
    room = headroom(leader, metric)
    if room is None:
        return f"**Headroom:** the leader's {label} has no interval here."
    widths = "" if room["widths"] is None else f", {room['widths']:.2f} of its width"
    reach = "its interval reaches 1.000" if room["reaches_one"] else "its interval excludes 1.000"
    return (
        f"**Headroom:** the leader is {room['short']:.3f} short of a perfect {label}, against an "
        f"interval {room['width']:.3f} wide{widths}; {reach}."
    )


def render_markdown(ranked: dict[str, list[dict]]) -> str:
    """The leaderboard as Markdown.

    Per task: the test set it was scored on (:func:`scored_on`), its table (rank group, paired
    difference to the leader, every metric as ``point [low, high]``), its rank groups and, where it
    holds, the saturated label.
    """
    lines = list(INTRODUCTION)
    for task, group in ranked.items():
        dataset = group[0]["dataset"]
        protocol = group[0].get("bootstrap") or {}
        leader = next(e for e in group if e["leader"])
        tied = n_tied_with_leader(group)
        picked = (
            f" (picked by name among the {tied} entries tied at its balanced accuracy and AUROC: the "
            "reference of Δ, not a ranking)"
            if tied > 1
            else ""
        )
        lines += [
            *section_opening(task, dataset),
            "",
            f"{dataset.get('n_episodes', '?')} test episodes ({dataset.get('n_false_success', '?')} false "
            f"successes); {settings_text(dataset, protocol)}; leader **{leader['submission']}**{picked}.",
        ]
        if saturated(group):
            lines += [
                "",
                "**Saturated:** every entry's balanced-accuracy interval reaches 1.000 "
                f"({n_perfect(group)} of {len(group)} entries at 1.000): this test set cannot show that any "
                "entry falls short of a perfect score.",
            ]
        else:
            lines += ["", headroom_text(leader)]
        lines += [
            "",
            "| Rank | Submission | Δ vs leader | " + " | ".join(header for _, header in COLUMNS) + " |",
            "|---:|---|---|" + "---|" * len(COLUMNS),
        ]
        for entry in group:
            cells = [interval_cell(entry["aggregated"].get(key)) for key, _ in COLUMNS]
            versus = "leader" if entry["leader"] else difference_text(entry["vs_leader"])
            lines.append(
                f"| {entry['rank']} | {entry['submission']} | {versus} | " + " | ".join(cells) + " |"
            )
        lines += ["", *group_lines(group, "balanced accuracy", tied=" (equal balanced accuracy)")]
    return "\n".join(lines) + "\n"


def score_against_leader(config: ScoreConfig, results: str | Path) -> tuple[dict, dict]:
    """Score a submission as ``score_submission`` does, and place it among the entries of ``results``.

    The entries of the submission's task in ``results`` are re-scored against the same ground truth
    first (:func:`rescore_entries`), so nothing is written unless they all pass and the submission's
    name is free among them.

    Args:
        config: The scoring job.
        results: A directory of entries (a leaderboard's ``--results``).

    Returns:
        ``(result, placing)``: the result written to ``config.out``, and ``placing`` with ``task``,
        ``leader`` (the current leader's name, None without entries), ``leader_point`` (its balanced
        accuracy), ``vs_leader`` (the paired difference of the new entry against it, see
        :func:`~.groups.paired_difference`), and ``rank``, ``n_ranked`` and
        ``n_sharing`` (others with that rank) with the new entry added.

    Raises:
        FileExistsError: If ``config.out`` exists.
        FileNotFoundError: If the dataset, the answer key, the predictions or ``results`` is missing.
        ValueError: If an entry fails re-scoring, the name is taken there, or as ``score_submission``.
    """
    check_out_free(config)
    split = load_ground_truth(config.root, config.answer_key)
    protocol = config.bootstrap
    stored = [e for e in load_entries(results, required=False) if e["task"] == split.task]
    board = rescore_entries(stored, {split.task: split}, protocol)
    taken = [e["path"] for e in board if e["submission"].lower() == config.name.lower()]
    if taken:
        raise ValueError(
            f"name {config.name!r} is already an entry for {split.task}: {taken[0]}; choose another --name"
        )
    result = score_submission(config, split=split)
    truths = {split.task: split}
    leader = next((e for e in rank(board, truths)[split.task] if e["leader"]), None) if board else None
    placed = rank([*board, result], truths)[split.task]
    mine = next(e for e in placed if e["submission"] == result["submission"])
    placing = {
        "task": split.task,
        "leader": leader["submission"] if leader else None,
        "leader_point": leader["aggregated"][PRIMARY_METRIC]["point"] if leader else None,
        "vs_leader": paired_difference(result, leader, split, protocol) if leader else None,
        "rank": mine["rank"],
        "n_ranked": len(placed),
        "n_sharing": sum(e["rank"] == mine["rank"] for e in placed) - 1,
    }
    return result, placing
