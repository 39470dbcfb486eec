"""The report's sections on what each dataset holds: Table I, its outcomes and labels, Table III.

Table I (composition, the paper's counts beside ours) covers every dataset in one table; each dataset
then gets its outcome and label-criteria section (from its ``outcomes`` entry, :mod:`silentfail.eval.
measure.outcomes` and :mod:`silentfail.eval.data.criteria`) and its Table III (per-window separability
at one noise level). Each function returns the section's Markdown lines.
"""

from __future__ import annotations

import math

from .formatting import fmt, fmt_pct, table
from .paper import PAPER_TABLE_I, PAPER_TABLE_III
from .results import DatasetResult, Results


def table_i_section(results: Results) -> list[str]:
    """Table I: each dataset's attempts, flagged, kept, true and false successes, beside the paper's.

    Args:
        results: The run's results.

    Returns:
        The section's lines, from a blank line and its heading.
    """
    rows = []
    for d in results.datasets:
        c, paper = d.composition, PAPER_TABLE_I.get(d.task, {})
        modes = ", ".join(f"{k} {v}" for k, v in sorted(c.failure_modes.items()))
        p = c.perturbation or {}  # the build's perturbation config, as the builder stored it
        rows.append(
            [
                d.name,
                str(c.attempts),
                str(c.flagged),
                str(c.kept),
                str(c.true_success),
                str(c.false_success),
                fmt_pct(c.false_success_rate) + "%",
                " / ".join(str(paper.get(k, "—")) for k in ("kept", "true_success", "false_success"))
                + (f" / {100 * paper['false_success_rate']:.1f}%" if paper else ""),
                modes,
                f"{p.get('planar_jitter_m', 0) * 100:g} cm, {p.get('yaw_jitter_deg', 0):g}°, "
                f"{p.get('friction_range')}, slip {p.get('slip', False)}",
            ]
        )
    header = [
        "Dataset",
        "Attempts",
        "Flagged",
        "Kept",
        "True",
        "False",
        "FS rate",
        "Paper kept/true/false/rate",
        "Modes (kept)",
        "Jitter, yaw, friction, slip",
    ]
    return ["", "## Table I: composition (from the attempts table)", "", *table(header, rows)]


def outcomes_section(d: DatasetResult, figures: bool, frames: set[str]) -> list[str]:
    """One dataset's outcomes: its label criteria, how near the kept episodes lie to them, and examples.

    Args:
        d: The dataset's results, with ``outcomes``.
        figures: Link its outcome figure (Fig. 5).
        frames: File names of the example final frames written beside the report; only these are linked.

    Returns:
        The section's lines, from a blank line and its heading.
    """
    o = d.outcomes
    band = round(100 * o.band)
    rows = [
        [
            f"`{c.column}`",
            f"`{c.op}`",
            f"{c.tolerance:g}",
            c.unit or "—",
            f"{fmt_pct(c.near_share)}% ({c.n_near} of {c.n_kept})",
        ]
        for c in o.criteria
    ]
    lines = [
        "",
        f"## Outcomes and label criteria ({d.name})",
        "",
        "`gt_success` is the conjunction of these criteria over the attempts table's outcome columns "
        f"(`gt_criteria` of the build); the last column is the share of kept episodes within ±{band}% "
        "of the tolerance, whose label a threshold moved that far could flip.",
        "",
        *table(["Column", "Op", "Tolerance", "Unit", f"Kept within ±{band}%"], rows),
        "",
        f"- False-success rate: {fmt_pct(o.false_success_rate)}% "
        f"({o.n_false_success} of {o.n_kept} kept episodes).",
        "- Failure modes (kept): " + ", ".join(f"`{k}` {v}" for k, v in o.failure_modes.items()) + ".",
        f"- The criteria reproduce `gt_success` on {o.n_flagged - o.n_criteria_mismatch} of "
        f"{o.n_flagged} flagged attempts.",
        _later_line(d),
    ]
    if figures:
        from .figures import outcome_figure_name

        lines += ["", f"![Fig. 5 ({d.name})]({outcome_figure_name(d.name)})"]
    return lines + _example_frames(d, frames)


def _later_line(d: DatasetResult) -> str:
    """How ``gt_success_later`` (judged after a further hold) agrees with ``gt_success``."""
    later = d.outcomes.later
    if later is None:
        return "- `gt_success_later` is not in the attempts table."
    return (
        f"- `gt_success_later` (judged after a further unrecorded hold) agrees with `gt_success` on "
        f"{later.n_agree} of {later.n} kept episodes ({fmt_pct(later.agreement)}%): "
        f"{later.n_true_to_false} true successes fail later, {later.n_false_to_true} false "
        "successes recover."
    )


def _example_frames(d: DatasetResult, frames: set[str]) -> list[str]:
    """Links to the final frame of one example of each outcome, those written beside the report."""
    shown = [x for x in d.examples if x.file in frames]
    if not shown:
        return []
    lines = ["", "Final top-camera frame (full resolution) of one example of each outcome:", ""]
    for x in shown:
        what = "true success" if x.kind == "true_success" else f"false success, `{x.failure_mode}`"
        lines += [f"- {what}, episode {x.episode_index}:", "", f"  ![{what}]({x.file})", ""]
    return lines


def table_iii_section(d: DatasetResult, level: str) -> list[str]:
    """Table III for one dataset: per-window separability at one noise level, and the top features.

    Args:
        d: The dataset's results.
        level: The noise level whose diagnostics are shown.

    Returns:
        The section's lines, from a blank line and its heading.
    """
    paper = PAPER_TABLE_III.get(d.task, {}) if not d.slip else {}
    rows = []
    for w in d.diagnostics[level].per_window:
        p = paper.get(w.window)
        rows.append(
            [
                w.window,
                fmt(w.mean_true, 4),
                fmt(w.mean_false, 4),
                fmt(w.abs_gap, 4),
                fmt(abs(w.d) if w.d is not None else None),
                f"{p[0]:.4f} / {p[1]:.4f} / {p[2]:.3f}" if p else "—",
            ]
        )
    header = ["Window", "mean (true)", "mean (false)", "abs gap", "|d|", "Paper true/false/d"]
    return [
        "",
        f"## Table III ({d.name}): per-window separability, noise {level}",
        "",
        "Window feature: mean arm joint speed (norm of the 12 arm joints' velocity) in the window, "
        "divided by the episode's peak speed. d is Cohen's d with pooled SD (shown as |d|).",
        "",
        *table(header, rows),
        "",
        f"Largest per-feature |d|: {_top_features(d, level)}",
    ]


def _top_features(d: DatasetResult, level: str, n: int = 8) -> str:
    """The ``n`` features with the largest |d|, with it."""
    feats = [f for f in d.diagnostics[level].per_feature if f.d is not None and math.isfinite(f.d)]
    feats.sort(key=lambda f: -abs(f.d))
    return ", ".join(f"`{f.feature}` {abs(f.d):.2f}" for f in feats[:n]) or "—"
