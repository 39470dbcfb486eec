"""Paired closed-loop comparisons of policies evaluated on the same attempts: pure functions.

A policy's closed-loop outcomes are one bool per held-out attempt; two policies evaluated on the same
attempts (the same initial states) are compared pair by pair. :func:`wilson` gives a success rate's
interval, :func:`paired_counts` the 2x2 table, :func:`mcnemar_exact` the exact test on its discordant
cells, :func:`paired_episodes_to_separate` the evaluation size that would separate the observed
difference (through :func:`silentfail.eval.measure.compare.episodes_to_separate`, the eval's own
sizing rule), and :func:`mcnemar_power` / :func:`power_against` the power a study of a given size has.
:func:`paired_table` makes the study's table from per-set outcomes. Used by ``downstream.py``.
"""

from __future__ import annotations

import math

from scipy.stats import binom

from silentfail.eval.measure.compare import episodes_to_separate as episodes_for_z

REFERENCE = "all_flagged"  # the training set every other is compared with, on the same attempts
Z_95 = 1.959963984540054
ALPHA = 0.05  # McNemar's test level, for the power
# Discordant-pair counts whose probability is below this add nothing to the power.
_NEGLIGIBLE = 1e-12


def wilson(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% by default); (0, 1) for n = 0."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def episodes_to_separate(p1: float, p2: float, z: float = Z_95) -> int:
    """Evaluation episodes per policy at which 95% intervals around ``p1`` and ``p2`` stop overlapping.

    Unpaired: uses the normal half-width ``z * sqrt(p (1 - p) / n)`` of each; 0 if the rates are equal.
    """
    if p1 == p2:
        return 0
    spread = math.sqrt(p1 * (1 - p1)) + math.sqrt(p2 * (1 - p2))
    return math.ceil((z * spread / abs(p1 - p2)) ** 2)


def paired_counts(reference: list[bool], other: list[bool]) -> dict:
    """The 2x2 table of two policies' outcomes on the same attempts.

    Args:
        reference: (n,) outcomes of the reference policy, attempt by attempt.
        other: (n,) outcomes of the compared policy on the same attempts.

    Returns:
        ``both``, ``neither``, ``b`` (reference succeeded, other failed), ``c`` (the reverse), ``n``.

    Raises:
        ValueError: If the lists differ in length.
    """
    if len(reference) != len(other):
        raise ValueError(f"outcomes must be paired, got {len(reference)} and {len(other)} episodes")
    pairs = list(zip(map(bool, reference), map(bool, other), strict=True))
    return {
        "both": sum(r and o for r, o in pairs),
        "neither": sum(not r and not o for r, o in pairs),
        "b": sum(r and not o for r, o in pairs),
        "c": sum(o and not r for r, o in pairs),
        "n": len(pairs),
    }


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value of ``b`` and ``c`` discordant pairs.

    Twice the probability of ``min(b, c)`` or fewer under Bin(b + c, 1/2), at most 1; 1.0 without
    discordant pairs.

    Raises:
        ValueError: If a count is negative.
    """
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got {b!r} and {c!r}")
    n = b + c
    if n == 0:
        return 1.0
    return min(1.0, 2.0 * float(binom.cdf(min(b, c), n, 0.5)))


def paired_episodes_to_separate(b: int, c: int, n: int, z: float = Z_95) -> float:
    """Paired evaluation episodes that put the observed difference ``(c - b) / n`` ``z`` SEs from zero.

    The per-attempt difference is -1, 0 or 1; its SD over the ``n`` attempts is
    ``sqrt((b + c) / n - ((c - b) / n) ** 2)``. inf where the observed difference is 0.
    """
    if n == 0:
        return math.inf
    mean = (c - b) / n
    sd = math.sqrt(max(0.0, (b + c) / n - mean * mean))
    return episodes_for_z(sd, mean, z)


def mcnemar_power(n: int, p_b: float, p_c: float, alpha: float = ALPHA) -> float:
    """Power of the exact McNemar test at level ``alpha`` on ``n`` paired attempts.

    Args:
        n: Paired attempts.
        p_b: Probability that an attempt is discordant for the reference (it succeeds, the other fails).
        p_c: Probability of the reverse.
        alpha: Test level.

    Returns:
        P(p-value <= alpha), summed exactly over the number of discordant pairs and their split.
    """
    p_disc = p_b + p_c
    if n == 0 or p_disc == 0:
        return 0.0
    share = p_b / p_disc
    power = 0.0
    for m in range(1, n + 1):
        weight = float(binom.pmf(m, n, p_disc))
        if weight < _NEGLIGIBLE:
            continue
        rejected = [k for k in range(m + 1) if mcnemar_exact(k, m - k) <= alpha]
        power += weight * sum(float(binom.pmf(k, m, share)) for k in rejected)
    return power


def power_against(p_reference: float, delta: float, n: int, alpha: float = ALPHA) -> float:
    """Power to detect a policy whose success rate is ``p_reference + delta`` (clipped to [0, 1]).

    Assumes the two policies' outcomes independent given the attempt's rates, so an attempt is
    discordant with probability ``p (1 - q) + q (1 - p)``; policies that succeed on the same attempts
    are discordant less often, which gives the test more power than this.
    """
    q = min(1.0, max(0.0, p_reference + delta))
    return mcnemar_power(n, p_reference * (1 - q), q * (1 - p_reference), alpha)


def paired_table(rows: list[dict], delta: float, reference: str = REFERENCE) -> list[dict]:
    """One row per training set: its successes and Wilson interval, and the comparison with ``reference``.

    Args:
        rows: Per set, ``set`` and ``outcomes`` (one bool per held-out attempt, the same attempts).
        delta: Success-rate change whose detection power is reported.
        reference: The set compared against; its own row carries no comparison.

    Returns:
        Rows with ``set, successes, n, rate, wilson_95`` and, but for the reference, ``both, neither,
        b, c, difference, mcnemar_p, paired_episodes_to_separate`` (None for no difference) ``, power``.

    Raises:
        ValueError: If ``reference`` is not among the rows, or the outcomes are not paired.
    """
    by_set = {r["set"]: r["outcomes"] for r in rows}
    if reference not in by_set:
        raise ValueError(f"reference must be one of {sorted(by_set)}, got {reference!r}")
    ref = by_set[reference]
    table = []
    for name, outcomes in by_set.items():
        k, n = sum(map(bool, outcomes)), len(outcomes)
        row = {"set": name, "successes": k, "n": n, "rate": k / n if n else math.nan}
        row["wilson_95"] = list(wilson(k, n))
        if name != reference:
            counts = paired_counts(ref, outcomes)
            row.update(counts)
            row["difference"] = (counts["c"] - counts["b"]) / n if n else math.nan
            row["mcnemar_p"] = mcnemar_exact(counts["b"], counts["c"])
            needed = paired_episodes_to_separate(counts["b"], counts["c"], n)
            row["paired_episodes_to_separate"] = None if math.isinf(needed) else needed  # JSON has no inf
            row["power"] = power_against(sum(map(bool, ref)) / n if n else 0.0, delta, n)
        table.append(row)
    return table
