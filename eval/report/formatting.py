"""How the report writes a number, a share, an interval and a table, as Markdown text.

A missing or undefined number is a dash, everywhere in the report.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .results import Interval


def fmt(value, digits: int = 3) -> str:
    """A number for a table; a dash where it is missing or undefined."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{digits}f}"


def fmt_pct(share: float | None, digits: int = 1) -> str:
    """A share as a percentage number (no sign); a dash where it is undefined."""
    return fmt(None if share is None else 100 * share, digits)


def fmt_ci(metric: Interval, digits: int = 3) -> str:
    """``value [low, high]``."""
    if metric.ci_low is None or not math.isfinite(metric.ci_low):
        return fmt(metric.point, digits)
    return f"{fmt(metric.point, digits)} [{fmt(metric.ci_low, digits)}, {fmt(metric.ci_high, digits)}]"


def fmt_pct_ci(metric: Interval) -> str:
    """A rate with its interval, in percent: ``12.3% [9.8, 14.9]``."""
    if metric.point is None:
        return "—"
    if metric.ci_low is None:
        return f"{100 * metric.point:.1f}%"
    return f"{100 * metric.point:.1f}% [{100 * metric.ci_low:.1f}, {100 * metric.ci_high:.1f}]"


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table's lines.

    Args:
        header: Column titles.
        rows: One list of cell texts per row, as long as ``header``.

    Returns:
        The header line, the rule and one line per row.
    """
    return [
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(r) + " |" for r in rows),
    ]
