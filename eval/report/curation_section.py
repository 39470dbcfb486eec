"""The report's curation section for one dataset: how reliable its curation scores are, what a cut buys.

Rendered from the dataset's ``curation`` entry (:mod:`silentfail.eval.curation`): the cross-fitted,
calibrated score of every episode, each detector's reliability, and the operating points of
``silentfail filter`` with bootstrap intervals.
"""

from __future__ import annotations

from .formatting import fmt, fmt_pct_ci, table
from .results import Curation, DatasetResult, OperatingPoint


def curation_section(d: DatasetResult, figures: bool, conf: int) -> list[str]:
    """The curation section of one dataset: reliability of its curation scores and the curator's table.

    Args:
        d: The dataset's results, with ``curation``.
        figures: Link its reliability figure (Fig. 6).
        conf: The bootstrap intervals' confidence, in percent.

    Returns:
        The section's lines, from a blank line and its heading.
    """
    c = d.curation
    n, n_fs = c.n_episodes, c.n_false_success
    lines = [
        "",
        f"## Curation ({d.name}): scores for every episode, and what a cut buys",
        "",
        f"Every one of the {n} episodes is scored by detectors that never saw it: {c.n_folds}-fold "
        f"cross-fitting over the whole dataset (folds stratified by label, fixed by seed "
        f"{d.seed}; `curation/{d.name}_<detector>.csv`, the predictions format plus `fold`). "
        f"Scores are calibrated probabilities: {_calibration_text(c)} Nothing of the held-out fold "
        "enters its fit or its calibration.",
        "",
        "Reliability (10 equal-width bins): expected calibration error and Brier score of the calibrated "
        "scores, the uncalibrated out-of-fold scores in brackets; AUROC of the calibrated scores.",
        "",
        *_reliability_table(c),
        "",
        f"The training pool is the whole dataset ({n} episodes, {n_fs} false successes). Each cut is what "
        "`silentfail filter` does with these files: `--drop-fraction F` drops the F highest-scoring "
        f"episodes, `--threshold {c.default_threshold:g}` those whose score exceeds it. The default "
        f"operating point is `--threshold {c.default_threshold:g}` on the calibrated scores: drop an "
        "episode when it is more likely a false success than a true one; it needs no guess of the "
        "false-success rate, and a drop fraction set above the real rate must throw good demonstrations "
        f"away. Brackets are {conf}% bootstrap intervals over episodes, the cut re-applied on each "
        "resample. FS removed: false successes dropped (share of all); TS lost: true successes dropped "
        "(share of all).",
        "",
        *_cut_table(c),
    ]
    if figures:
        from .figures import reliability_figure_name

        lines += ["", f"![Fig. 6 ({d.name})]({reliability_figure_name(d.name)})"]
    return lines


def _calibration_text(c: Curation) -> str:
    """How the curation scores were calibrated, in a sentence."""
    k, m = c.inner_folds, c.n_calibrators
    if m == 1:
        return (
            f"each fold's training episodes are split {k - 1}:1 (stratified); the detector is fit on the "
            "larger part and a Platt (sigmoid) map on the smaller, and scores the fold."
        )
    return (
        f"each fold's training episodes are split into {k} parts; {m} of them each calibrate (Platt) a "
        "detector fit on the other parts, and the fold's score is their mean."
    )


def _reliability_table(c: Curation) -> list[str]:
    """Each detector's out-of-fold AUROC, ECE and Brier score, calibrated (uncalibrated in brackets)."""
    rows = [
        [
            e.detector,
            fmt(e.auroc),
            f"{fmt(e.reliability.ece)} ({fmt(e.reliability_raw.ece)})",
            f"{fmt(e.reliability.brier)} ({fmt(e.reliability_raw.brier)})",
        ]
        for e in c.detectors
    ]
    return table(["Detector", "AUROC (out-of-fold)", "ECE", "Brier"], rows)


def _cut_table(c: Curation) -> list[str]:
    """What each detector's cuts drop: episodes, the false-success rate before and after, FS and TS."""
    rows = [
        [
            e.detector,
            _cut_name(row),
            str(row.n_dropped),
            fmt_pct_ci(row.fs_rate_before),
            fmt_pct_ci(row.fs_rate_after),
            f"{row.false_removed} ({fmt_pct_ci(row.false_removed_share)})",
            f"{row.true_lost} ({fmt_pct_ci(row.true_lost_share)})",
        ]
        for e in c.detectors
        for row in e.operating_points
    ]
    header = ["Detector", "Cut", "Dropped", "FS rate before", "FS rate after", "FS removed", "TS lost"]
    return table(header, rows)


def _cut_name(row: OperatingPoint) -> str:
    """A cut's name: the default threshold in bold, or the share dropped."""
    if row.threshold is not None:
        return f"**score > {row.threshold:g}** (default)"
    return f"drop {100 * row.drop_fraction:g}%"
