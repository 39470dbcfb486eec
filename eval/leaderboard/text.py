"""How a leaderboard table words a paired difference and the test set it was scored on.

Shared by the main track's tables (:mod:`.table`) and the other tracks' (:mod:`.track_table`).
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
            (:data:`~silentfail.eval.leaderboard.answer_key.TEST_SETS`).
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
