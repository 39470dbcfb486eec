"""Report sections for :mod:`silentfail.eval.measure.compare`, from each dataset's ``measurement`` entry.

Paired differences, model-seed spread, seed-study sizes and the Table III definitions, read through
:mod:`.results`.
"""

from __future__ import annotations

import math

from ..detectors import SEEDLESS_UP_TO
from ..measure.compare import N_MODEL_SEEDS
from .formatting import fmt, table
from .results import DatasetResult, Results

METRIC_NAMES = {"fs_recall": "FS recall", "balanced_accuracy": "bal. acc.", "auroc": "AUROC"}
# The paper's Table III (transfer): window -> (mean true, mean false, Cohen's d).
PAPER_WINDOWS = {"t000-100": (0.8598, 0.8608, 0.987), "t100-200": (0.2002, 0.1929, 0.993)}


def _paired(datasets: list[DatasetResult], levels: list[str]) -> list[str]:
    rows = []
    for d in datasets:
        found = d.measurement.paired_differences
        keys = list(dict.fromkeys((r.comparison, r.metric) for r in found))
        cells = {(r.comparison, r.metric, r.noise): r for r in found}
        for comparison, metric in keys:
            row = [d.name, comparison, METRIC_NAMES.get(metric, metric)]
            for level in levels:
                r = cells.get((comparison, metric, level))
                if r is None:
                    row.append("—")
                    continue
                mark = " **\\***" if r.separated else ""
                b = f" ({r.b})" if comparison.endswith("best single") else ""
                row.append(f"{fmt(r.point)} [{fmt(r.ci_low)}, {fmt(r.ci_high)}]{mark}{b}")
            rows.append(row)
    return table(["Dataset", "Difference", "Metric", *levels], rows)


def _seed_spread(datasets: list[DatasetResult]) -> list[str]:
    rows = []
    for d in datasets:
        for r in d.measurement.model_seed_spread:
            s, ci = r.spread, r.test_ci
            point, low, high = (ci.point, ci.ci_low, ci.ci_high) if ci else (None, None, None)
            width = high - low if high is not None and low is not None else None
            rows.append(
                [
                    d.name,
                    r.detector,
                    METRIC_NAMES.get(r.metric, r.metric),
                    str(s.n) if r.seed_used else "1 (seed unused)",
                    f"{fmt(s.mean)} ± {fmt(s.std)}" if s.n > 1 else fmt(s.mean),
                    f"{fmt(s.min)} – {fmt(s.max)}",
                    f"{fmt(point)} [{fmt(low)}, {fmt(high)}]",
                    fmt(width),
                ]
            )
    header = ["Dataset", "Detector", "Metric", "seeds", "mean ± SD", "range", "test CI (first seed)", "width"]
    return table(header, rows)


def _sizes(datasets: list[DatasetResult]) -> list[str]:
    rows = []
    for d in datasets:
        for r in d.measurement.seed_study_sizes:
            needed = r.n_test_needed
            rows.append(
                [
                    d.name,
                    f"{r.a} - {r.b}",
                    fmt(r.difference),
                    fmt(r.per_episode_sd),
                    str(r.n_test_now),
                    "never (no difference)"
                    if needed is None or not math.isfinite(needed)
                    else f"{needed:.0f}",
                ]
            )
    return table(
        ["Dataset", "FS-recall difference", "value", "per-FS-episode SD", "test now", "test needed"], rows
    )


def _windows(d: DatasetResult) -> list[str]:
    found = d.measurement.window_definitions
    windows = list(dict.fromkeys(r.window for r in found))
    cells = {(r.definition, r.window): r for r in found}
    rows = []
    for definition in dict.fromkeys(r.definition for r in found):
        row = [f"`{definition}`"]
        for w in windows:
            r = cells[(definition, w)]
            d_abs = abs(r.d) if r.d is not None and math.isfinite(r.d) else None
            row.append(f"{fmt(r.mean_true, 4)} / {fmt(r.mean_false, 4)}, {fmt(d_abs, 2)}")
        rows.append(row)
    if d.task == "transfer" and not d.slip:
        rows.append(
            ["paper"]
            + [
                f"{PAPER_WINDOWS[w][0]:.4f} / {PAPER_WINDOWS[w][1]:.4f}, {PAPER_WINDOWS[w][2]:.2f}"
                if w in PAPER_WINDOWS
                else "—"
                for w in windows
            ]
        )
    return table(["Definition", *windows], rows)


def render_measurement(results: Results) -> list[str]:
    """Markdown lines of the measurement sections (empty when no dataset carries ``measurement``)."""
    datasets = [d for d in results.datasets if d.measurement is not None]
    if not datasets:
        return []
    levels = results.level_names
    first = levels[0]
    lines = [
        "",
        "## Paired differences (same resampled test episodes)",
        "",
        "Each cell is a − b on the test split with its 95% paired bootstrap interval: every resample draws "
        "one set of test episodes and scores both detectors on it. **\\*** marks an interval that excludes "
        "zero. `best single` is whichever of proprio and vision has the higher point estimate of that "
        "metric at that level (named in brackets).",
        "",
        *_paired(datasets, levels),
        "",
        f"## Model-seed spread (noise: {first})",
        "",
        f"Each detector refit with {N_MODEL_SEEDS} values of `random_state` (the run's seed and the next "
        "ones) on the same split, beside the test-set bootstrap interval of the first seed. A detector "
        "whose fit draws on no seed is not refit and shows its one seed: scikit-learn's histogram "
        "gradient boosting, which the built-in detectors use, draws on its seed only to subsample for "
        f"binning (above 200,000 samples), for early stopping's validation split (on above "
        f"{SEEDLESS_UP_TO:,} training episodes) and for feature subsampling (max_features, 1.0 here); "
        "`tests/eval/test_compare.py` refits them with another seed and checks the scores are equal.",
        "",
        *_seed_spread(datasets),
        "",
        f"## Dataset-seed study: test episodes per seed (noise: {first})",
        "",
        "Test episodes one seed needs for its 95% interval on an FS-recall difference to exclude zero, "
        "from the per-false-success SD of the paired hit difference measured here and the test split's "
        "false-success share: n = (1.96 SD / difference)² / share. Pooling k seeds divides it by k.",
        "",
        *_sizes(datasets),
    ]
    for d in datasets:
        lines += [
            "",
            f"## Table III definitions ({d.name}, stored signals)",
            "",
            "Every window-feature reading the paper's Table III leaves open (eval/detectors/features.py "
            "`window_definitions`); each cell is mean (true) / mean (false), |d|.",
            "",
            *_windows(d),
        ]
    return lines
