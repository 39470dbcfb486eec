"""Table I's counts for one dataset, from the builder's attempts table.

The one computation of :mod:`silentfail.eval.report`: the evaluation stores its result in each
dataset's ``composition`` entry of the results dict, and the report (:mod:`.dataset_sections`) renders
that entry.
"""

from __future__ import annotations

import math

_REQUIRED_ATTEMPT_COLUMNS = ("kept", "robot_flag", "gt_success", "failure_mode")


def composition(data) -> dict:
    """Table I for one dataset, from its attempts table.

    Args:
        data: An ``silentfail.eval.data.load.TaskData``.

    Returns:
        Counts of attempts, flagged, kept, true and false successes, the false-success rate, the
        failure modes of kept episodes, the perturbation settings and whether the attempts table
        agrees with the dataset's own labels.

    Raises:
        ValueError: If the attempts table lacks a needed column.
    """
    a = data.attempts
    missing = [c for c in _REQUIRED_ATTEMPT_COLUMNS if c not in a.columns]
    if missing:
        raise ValueError(f"attempts table of {data.root} lacks the columns {missing}")
    kept = a["kept"].astype(bool)
    gt = a["gt_success"].astype(bool)
    n_kept, n_false = int(kept.sum()), int((kept & ~gt).sum())
    return {
        "attempts": len(a),
        "flagged": int(a["robot_flag"].astype(bool).sum()),
        "kept": n_kept,
        "true_success": int((kept & gt).sum()),
        "false_success": n_false,
        "false_success_rate": n_false / n_kept if n_kept else math.nan,
        "failure_modes": {str(k): int(v) for k, v in a.loc[kept, "failure_mode"].value_counts().items()},
        "perturbation": data.build.get("perturbation"),
        "matches_dataset": n_kept == len(data.episodes) and n_false == int(data.y.sum()),
    }
