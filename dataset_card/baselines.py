"""The card's tables of eval results: the baselines, the noise ladder, tolerance sensitivity, curation.

Read from an eval results.json through :func:`silentfail.eval.report.results.read_results`, and a
second one for the learned baselines (the plug-in detectors of ``eval/detectors/learned.py``).
"""

from __future__ import annotations

from pathlib import Path

from silentfail.eval.measure.metrics import METRIC_KEYS, metric_label
from silentfail.eval.report.results import DatasetResult, Interval, Results, TaskEntry

# Metrics of the tolerance-sensitivity table, in the registry's order
# (silentfail.eval.measure.metrics.METRICS).
SENSITIVITY_METRICS = ("fs_recall", "balanced_accuracy", "auroc")


def _metric_cell(value: Interval) -> str | None:
    """A metric with its interval as ``point [low, high]``; None where it is undefined."""
    point, low, high = value.point, value.ci_low, value.ci_high
    if point is None:
        return None
    if low is None or high is None:
        return f"{point:.3f}"
    return f"{point:.3f} [{low:.3f}, {high:.3f}]"


def _pct_cell(value: Interval) -> str:
    """A share with its interval, in percent: ``"3.8% [1.8, 6.2]"``; ``n/a`` where it is undefined."""
    if value.point is None:
        return "n/a"
    if value.ci_low is None or value.ci_high is None:
        return f"{100 * value.point:.1f}%"
    return f"{100 * value.point:.1f}% [{100 * value.ci_low:.1f}, {100 * value.ci_high:.1f}]"


def _shown(results: Results, root: Path, task: str) -> tuple[list[DatasetResult], set[str]]:
    """This task's datasets in the results, and the names of those the card shows.

    Of this task's datasets only this root's are shown when the file names it (a study of several
    seeds or slip), else all of them.
    """
    datasets = [d for d in results.datasets if d.task == task]
    mine = [d.name for d in datasets if Path(d.root).resolve() == root.resolve()]
    return datasets, set(mine or [d.name for d in datasets])


def _labeller(names: set[str]):
    """A row's detector label: the detector, with its dataset when several datasets are shown."""
    if len(names) > 1:
        return lambda e: f"{e.detector} ({e.dataset})"
    return lambda e: str(e.detector)


def _metric_rows(entries: list[TaskEntry], label) -> tuple[list[dict], list[tuple[str, str]]]:
    """Table rows of every metric, and the columns of the metrics defined in at least one row."""
    rows = [
        {"detector": label(e), "cells": {k: _metric_cell(e.aggregated[k]) for k in METRIC_KEYS}}
        for e in entries
    ]
    columns = [(key, metric_label(key)) for key in METRIC_KEYS if any(r["cells"][key] for r in rows)]
    return rows, columns


def _curation_rows(datasets: list[DatasetResult], names: set[str]) -> list[dict]:
    """Each detector's default cut on the curation scores of every episode (one dataset's, else none).

    The eval's ``curation`` entry of a dataset holds, per detector, its operating points; the one with
    a ``threshold`` is the default cut (``silentfail filter --threshold``).
    """
    shown = [d for d in datasets if d.name in names]
    if len(shown) != 1 or shown[0].curation is None:
        return []
    rows = []
    for det in shown[0].curation.detectors:
        point = next((op for op in det.operating_points if op.threshold is not None), None)
        if point is None:
            continue
        rows.append(
            {
                "detector": det.detector,
                "threshold": point.threshold,
                "n_dropped": point.n_dropped,
                "fs_before": _pct_cell(point.fs_rate_before),
                "fs_after": _pct_cell(point.fs_rate_after),
                "true_lost": point.true_lost,
                "true_lost_share": _pct_cell(point.true_lost_share),
                "ece": det.reliability.ece,
            }
        )
    return rows


def result_rows(results: Results, path: Path, root: Path, task: str) -> dict:
    """Baseline rows for this dataset from an eval results.json.

    Only this task's datasets are shown (:func:`_shown`); the first noise level gives the main table,
    and every level the noise ladder.
    """
    datasets, names = _shown(results, root, task)
    entries = [e for e in results.per_task if e.dataset in names]
    sensitivity = [e for e in results.tolerance_sensitivity if e.dataset in names]
    levels = results.level_names
    first = levels[0]
    label = _labeller(names)
    base = [e for e in entries if e.noise == first]
    rows, columns = _metric_rows(base, label)
    ladder, proprio = [], []
    if len(levels) > 1:
        for e in base:
            at = {x.noise: x.aggregated for x in entries if label(x) == label(e)}
            cells = [_metric_cell(at[level]["fs_recall"]) if level in at else None for level in levels]
            ladder.append({"detector": label(e), "cells": [c or "n/a" for c in cells]})
            if e.detector == "proprio":
                proprio.append(
                    {"detector": label(e), "first": ladder[-1]["cells"][0], "last": ladder[-1]["cells"][-1]}
                )
    n_test = base[0].aggregated.n_test if base else None
    tolerance = [
        {
            "detector": label(e),
            "scale": e.scale,
            "n_changed": e.n_changed,
            "fs_rate_pct": None if e.false_success_rate is None else 100 * e.false_success_rate,
            "cells": {k: _metric_cell(e.aggregated[k]) for k in SENSITIVITY_METRICS},
        }
        for e in sensitivity
    ]
    shown = [k for k in SENSITIVITY_METRICS if any(r["cells"][k] for r in tolerance)]
    for row in tolerance:
        row["cells"] = [row["cells"][k] or "n/a" for k in shown]
    return {
        "curation": _curation_rows(datasets, names),
        "sensitivity": tolerance,
        "sensitivity_headers": [metric_label(k) for k in shown],
        "path": path.name,
        "rows": rows,
        "columns": columns,
        "n_test": n_test,
        "noise": first,
        "levels": levels,
        "ladder": ladder,
        "proprio_noise": proprio,
    }


def learned_rows(results: Results, path: Path, root: Path, task: str) -> dict:
    """The learned baselines for this dataset: the plug-in detectors of a second results.json.

    The plug-ins are the run's ``config.detectors`` (``path/to/file.py:Class``); their rows are those of
    the run's first noise level, for the datasets :func:`_shown` picks.
    """
    _, names = _shown(results, root, task)
    plugins = results.plugins
    first = results.first_level
    base = [e for e in results.entries(first) if e.dataset in names and e.detector in plugins]
    rows, columns = _metric_rows(base, _labeller(names))
    for row, e in zip(rows, base, strict=True):
        row["spec"] = plugins[e.detector]
    return {
        "path": f"{path.parent.name}/{path.name}",
        "rows": rows,
        "columns": columns,
        "n_test": base[0].aggregated.n_test if base else None,
        "noise": first,
    }
