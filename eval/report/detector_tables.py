"""The report's sections on how the detectors score: Tables II, II-T, IV and V, and the controls.

Table II (each detector on each dataset's test split, the paper's numbers beside ours), Table II-T (the
same under rescaled label tolerances), the leak audit and shuffled-label control, Table IV (the
sensor-noise ladder) and Table V (the slip datasets). Every cell is read from the results dict through
:mod:`.results`; each function returns its section's Markdown lines, from a blank line and its heading,
or none where the run has nothing for it.
"""

from __future__ import annotations

from ..measure.metrics import METRIC_KEYS, metric_label
from .formatting import fmt, fmt_ci, fmt_pct, table
from .paper import PAPER_TABLE_II
from .results import Results, TaskEntry

# Table II shows every metric of the registry, in its order; the sensitivity table a subset.
TABLE_II_METRICS = METRIC_KEYS
SENSITIVITY_METRICS = ("fs_recall", "auroc", "balanced_accuracy")


def table_ii_section(results: Results, level: str) -> list[str]:
    """Table II: the detectors on the non-slip datasets' test splits at one noise level.

    Args:
        results: The run's results.
        level: The noise level shown (the run's first).

    Returns:
        The section's lines; none without a non-slip dataset.
    """
    plain = results.entries(level, slip=False)
    if not plain:
        return []
    return [
        "",
        f"## Table II: detectors on the test split (noise: {level})",
        "",
        *_metric_table(results, plain, with_paper=True),
    ]


def table_v_section(results: Results, level: str) -> list[str]:
    """Table V: the detectors on the slip datasets' test splits at one noise level.

    Args:
        results: The run's results.
        level: The noise level shown (the run's first).

    Returns:
        The section's lines; none without a slip dataset.
    """
    slip = results.entries(level, slip=True)
    if not slip:
        return []
    return ["", f"## Table V: slip failures (noise: {level})", "", *_metric_table(results, slip, False)]


def _metric_table(results: Results, entries: list[TaskEntry], with_paper: bool) -> list[str]:
    """One row per dataset and detector, then each task's mean and spread over its seeds."""
    rows = []
    for e in entries:
        paper = PAPER_TABLE_II.get((e.task, e.detector)) if with_paper and not e.slip else None
        cells = [e.dataset, e.detector] + [fmt_ci(e.aggregated[k]) for k in TABLE_II_METRICS]
        if with_paper:
            cells.append(" / ".join(fmt(paper[k]) for k in TABLE_II_METRICS[:4]) if paper else "—")
        rows.append(cells)
    names = {e.dataset for e in entries}
    for row in results.across_seeds:
        if row.noise == entries[0].noise and set(row.datasets) <= names:
            m = row.metrics
            rows.append(
                [
                    f"**{row.task}{'_slip' if row.slip else ''}: mean ± sd of {len(row.datasets)}**",
                    row.detector,
                ]
                + [f"{fmt(m[k].mean)} ± {fmt(m[k].std)}" for k in TABLE_II_METRICS]
                + (["—"] if with_paper else [])
            )
    header = ["Dataset", "Detector"] + [metric_label(k) for k in TABLE_II_METRICS]
    return table(header + (["Paper Acc/FS/TS/F1"] if with_paper else []), rows)


def sensitivity_section(results: Results, level: str) -> list[str]:
    """Table II-T: the detectors refit and rescored with every label tolerance rescaled.

    Args:
        results: The run's results.
        level: The noise level shown (the run's first).

    Returns:
        The section's lines; none where the run rescaled no tolerance.
    """
    if not results.tolerance_sensitivity:
        return []
    rows = [
        [
            e.dataset,
            e.detector,
            f"{e.scale:g}",
            str(e.n_changed),
            fmt_pct(e.false_success_rate) + "%",
            *(fmt_ci(e.aggregated[k]) for k in SENSITIVITY_METRICS),
        ]
        for e in results.tolerance_sensitivity
    ]
    header = ["Dataset", "Detector", "Tolerance scale", "Labels changed", "FS rate (kept)"]
    scales = ", ".join(f"{s:g}" for s in results.config.tolerance_scales)
    return [
        "",
        f"## Table II-T: tolerance sensitivity (noise: {level})",
        "",
        "Labels re-derived from the attempts table's outcome columns with every `gt_criteria` "
        f"tolerance multiplied by the scale (1, then {scales}; nothing re-simulated); the detectors "
        "are refit on the same train split with the same seeds and scored on the same test split. "
        "Scale 1 re-derives the recorded labels. Below 1 a `<=` criterion is stricter and a `>=` "
        "one looser. FS rate is over all kept episodes.",
        "",
        *table(header + [metric_label(k) for k in SENSITIVITY_METRICS], rows),
    ]


def controls_section(results: Results, level: str) -> list[str]:
    """The leak audit (``episode_index`` as a detector) and the shuffled-label control, per dataset.

    Args:
        results: The run's results.
        level: The noise level of the audit's entries (the run's first).

    Returns:
        The section's lines.
    """
    rows = []
    for d in results.datasets:
        audit = next(
            (e for e in results.entries(level) if e.dataset == d.name and e.detector == "episode_index"),
            None,
        )
        shuffled = d.controls.shuffled_labels
        rows.append(
            [
                d.name,
                fmt_ci(audit.aggregated["auroc"]) if audit else "—",
                fmt_ci(audit.aggregated["balanced_accuracy"]) if audit else "—",
                fmt(d.controls.leak_audit_train_cv_auroc),
                fmt_ci(shuffled["auroc"]),
                fmt_ci(shuffled["balanced_accuracy"]),
            ]
        )
    header = [
        "Dataset",
        "episode_index AUROC",
        "episode_index bal. acc.",
        "episode_index train-CV AUROC",
        "shuffled-label proprio AUROC",
        "shuffled-label bal. acc.",
    ]
    return [
        "",
        "## Leak audit and shuffled-label control",
        "",
        "`episode_index` sees only the episode index; the shuffled-label control trains proprioception "
        "on permuted train labels. Both should score at chance (AUROC and balanced accuracy near 0.5).",
        "",
        *table(header, rows),
    ]


def noise_ladder_section(results: Results) -> list[str]:
    """Table IV: false-success recall and AUROC of each detector at each rung of the noise ladder.

    Args:
        results: The run's results.

    Returns:
        The section's lines; none for a run at one noise level.
    """
    if len(results.noise_levels) <= 1:
        return []
    return [
        "",
        "## Table IV: sensor-noise ladder",
        "",
        "ViperX joints are Dynamixel X servos (XM540-W270, XM430-W350 at the wrist rotate). ROBOTIS "
        "e-Manual control tables: Present Position 0.088 deg/unit (12 bits, 1.534e-3 rad; at 50 Hz one "
        "tick per step is 0.077 rad/s), Present Velocity 0.229 rev/min/unit (0.024 rad/s), Present "
        "Current 2.69 mA/unit; torque from current by stall torque over stall current (4.1 N m / 2.3 A, "
        "10.6 N m / 4.4 A). The model touches arm joints only; action and images are unchanged."
        + _image_rungs_note(results),
        "",
        *(f"- `{lv.name}`: {lv.description}" for lv in results.noise_levels),
        "",
        "False-success recall:",
        "",
        *_ladder_table(results, "fs_recall"),
        "",
        "AUROC:",
        "",
        *_ladder_table(results, "auroc"),
    ]


def _ladder_table(results: Results, key: str) -> list[str]:
    """One metric of each dataset and detector (rows) at each noise level (columns)."""
    levels = results.level_names
    cells = {(e.dataset, e.detector, e.noise): e.aggregated[key] for e in results.per_task}
    pairs = list(dict.fromkeys((e.dataset, e.detector) for e in results.per_task))
    rows = [[ds, det] + [fmt_ci(cells[(ds, det, lv)]) for lv in levels] for ds, det in pairs]
    return table(["Dataset", "Detector", *levels], rows)


def _image_rungs_note(results: Results) -> str:
    """The sentence a ladder with image rungs adds to Table IV's preamble; empty without them."""
    from ..measure.noise import parse_level

    if not any(parse_level(lv.name).image for lv in results.noise_levels):
        return ""
    return (
        " Image rungs (`pixel*`, `blur*`, `exposure*`, `crf*`, each against `clean`) degrade the final frame "
        "only and leave the joints as stored; docs/noise.md gives their sources."
    )
