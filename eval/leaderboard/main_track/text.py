"""How a leaderboard table words its cells, a paired difference, its rank groups and its test set.

Shared by the main track's tables (:mod:`.table`), the other tracks'
(:mod:`silentfail.eval.leaderboard.tracks.table`) and the submission page.
"""

from __future__ import annotations


def _signed(value: float) -> str:
    return f"{value + 0.0:+.3f}"


def difference_text(difference: dict | None) -> str:
    """A paired difference as ``+0.012 [-0.020, +0.041]`` (``n/a`` where undefined)."""
    if not difference or difference.get("point") is None:
        return "n/a"
    if difference.get("ci_low") is None or difference.get("ci_high") is None:
        return _signed(difference["point"])
    low, high = _signed(difference["ci_low"]), _signed(difference["ci_high"])
    return f"{_signed(difference['point'])} [{low}, {high}]"


def scored_on(test_set: str, public_dataset: str = "") -> str:
    """The line that opens a task's section: the test set its table was scored on.

    Args:
        test_set: ``"private"``, ``"split"`` or ``"labelled"``
            (:data:`~silentfail.eval.leaderboard.truth.TEST_SETS`).
        public_dataset: Repo id of the public dataset the episodes are published as, or "" (a labelled
            dataset's is not shown).

    Raises:
        ValueError: If ``test_set`` is none of those.
    """
    named = f" `{public_dataset}`" if public_dataset else ""
    if test_set == "private":
        return f"Scored on **the private test set**{named} (labels withheld)."
    if test_set == "split":
        return (
            f"Scored on **the released test split**{named} (its source dataset is public, with the labels)."
        )
    if test_set == "labelled":
        # Not named: a table from entries that predate the record of their dataset then reads as the one
        # made with --root, and the task says which dataset.
        return (
            "Scored on **the test split of a labelled dataset** (labels public: for development and "
            "self-scoring)."
        )
    raise ValueError(f"test_set must be one of private, split, labelled, got {test_set!r}")


def interval_cell(value: dict | None, digits: int = 3) -> str:
    """A metric's cell: ``point [low, high]`` to ``digits`` decimals.

    The point alone where the interval is undefined, ``n/a`` where the point is.
    """
    if not value or value.get("point") is None:
        return "n/a"
    if value.get("ci_low") is None or value.get("ci_high") is None:
        return f"{value['point']:.{digits}f}"
    return f"{value['point']:.{digits}f} [{value['ci_low']:.{digits}f}, {value['ci_high']:.{digits}f}]"


def group_lines(group: list[dict], metric_text: str, tied: str = "") -> list[str]:
    """The lines below a table that list its rank groups and the difference that decided each.

    Args:
        group: One table's entries as :func:`~.groups.rank_groups` returns them.
        metric_text: The ranking metric as the heading line names it ("balanced accuracy").
        tied: Appended to an entry that is separated from its group's first entry yet in its group (an
            equal value of the metric: rule 3); "" appends nothing.
    """
    lines = [f"Rank groups, by the paired difference in {metric_text} against each group's first entry:", ""]
    for number in sorted({e["rank"] for e in group}):
        members = [e for e in group if e["rank"] == number]
        opener = next(e for e in members if e["opens_group"])
        if opener["leader"]:
            parts = [f"{opener['submission']} (the leader)"]
        else:
            apart = opener["separated_from"]
            parts = [
                f"{opener['submission']}, separated from {apart['submission']} by {difference_text(apart)}"
            ]
        for entry in members:
            if entry is not opener:
                note = tied if entry["vs_opener"]["separated"] else ""
                parts.append(f"{entry['submission']} {difference_text(entry['vs_opener'])}{note}")
        lines.append(f"- **Rank {number}**: " + "; ".join(parts) + ".")
    return lines


def section_opening(title: str, dataset: dict) -> list[str]:
    """The lines that open a table's section: its heading, then the set it was scored on.

    Args:
        title: The heading's text (the task, or the track and task).
        dataset: The ``dataset`` record of the section's entries (``test_set``, ``public_dataset``).
    """
    return ["", f"## {title}", "", scored_on(dataset.get("test_set"), dataset.get("public_dataset", ""))]


def settings_text(dataset: dict, protocol: dict) -> str:
    """The intervals, the resamples and the ground truth's fingerprint, as a section's summary names them."""
    return (
        f"{round(100 * protocol.get('confidence', 0.95))} % intervals, "
        f"{protocol.get('n_resamples', '?')} bootstrap resamples; ground truth "
        f"`{str(dataset.get('fingerprint', ''))[:12]}`"
    )
