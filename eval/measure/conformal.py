"""Split conformal thresholds: a false-alarm rate chosen in advance, held on unseen true successes.

A detector trained on true successes alone gives each episode an anomaly score (higher: less like the
successes it saw). Split conformal prediction turns that score into a decision with a stated
false-alarm rate ``alpha`` and no model of the score's distribution: the threshold is an order
statistic of the scores of ``n`` *held-out* true successes, episodes the detector was not fit on.
With ``k = ceil((n + 1) (1 - alpha))``, the threshold is the ``k``-th smallest calibration score, and
an episode is flagged where its score exceeds it. If the calibration and test true successes are
exchangeable, a new true success then exceeds the threshold with probability at most ``alpha``
(and at least ``alpha - 1 / (n + 1)`` when scores do not tie): the split conformal method of Vovk,
Gammerman and Shafer, *Algorithmic Learning in a Random World* (2005), and of Lei et al.,
*Distribution-Free Predictive Inference for Regression* (JASA 2018), applied to a one-sided score.

The guarantee is marginal, over draws of the calibration set; the false-alarm rate realized on one
test split is a binomial count given the threshold, so it is reported with its exact interval
(:func:`~silentfail.eval.measure.metrics.binomial_interval`), which should cover ``alpha``.
"""

from __future__ import annotations

import math

import numpy as np

from . import metrics

# The false-alarm rates the success-only track thresholds at (issue 31: 0.05 and 0.10).
DEFAULT_ALPHAS = (0.05, 0.10)


def check_alpha(alpha) -> float:
    """Validate a false-alarm rate.

    Raises:
        ValueError: If ``alpha`` is not a number in (0, 1).
    """
    if isinstance(alpha, bool) or not isinstance(alpha, int | float) or not 0 < alpha < 1:
        raise ValueError(f"alpha must be a number in (0, 1), got {alpha!r}")
    return float(alpha)


def conformal_rank(n_calibration: int, alpha: float) -> int:
    """The order statistic the threshold is: ``ceil((n + 1) (1 - alpha))``, 1-based.

    Args:
        n_calibration: Held-out true successes, >= 1.
        alpha: Target false-alarm rate in (0, 1).

    Returns:
        The rank ``k``; ``k > n`` means that no calibration score is high enough, and the threshold is
        infinite (the detector never flags: ``n`` is too small for ``alpha``, ``n < 1 / alpha - 1``).

    Raises:
        ValueError: If ``n_calibration`` is not a positive integer or ``alpha`` is outside (0, 1).
    """
    alpha = check_alpha(alpha)
    if isinstance(n_calibration, bool) or not isinstance(n_calibration, int) or n_calibration < 1:
        raise ValueError(f"n_calibration must be a positive integer, got {n_calibration!r}")
    # The product is rounded to 9 digits first: (n + 1) (1 - alpha) is often an integer in exact
    # arithmetic (n = 99, alpha = 0.05 gives 95), which floating point lands a hair above.
    return math.ceil(round((n_calibration + 1) * (1 - alpha), 9))


def conformal_threshold(calibration_scores, alpha: float) -> float:
    """The split-conformal threshold of held-out true successes' anomaly scores (module docstring).

    Args:
        calibration_scores: (n,) finite anomaly scores of held-out true successes.
        alpha: Target false-alarm rate in (0, 1).

    Returns:
        The :func:`conformal_rank`-th smallest score; ``inf`` where that rank exceeds ``n``.

    Raises:
        ValueError: If the scores are empty, not 1-D or not finite, or ``alpha`` is outside (0, 1).
    """
    scores = np.asarray(calibration_scores, dtype=np.float64)
    if scores.ndim != 1 or scores.size == 0:
        raise ValueError(f"calibration_scores must be a non-empty 1-D array, got shape {scores.shape}")
    if not np.isfinite(scores).all():
        raise ValueError("calibration_scores must be finite")
    k = conformal_rank(int(scores.size), alpha)
    return math.inf if k > scores.size else float(np.sort(scores)[k - 1])


def rate(k: int, n: int, confidence: float = metrics.CONFIDENCE) -> dict:
    """A rate of ``k`` in ``n`` with its exact interval, in the results' shape.

    Returns:
        ``{"point", "ci_low", "ci_high", "k", "n"}``; NaN point and bounds for ``n == 0``.
    """
    low, high = metrics.binomial_interval(int(k), int(n), confidence)
    return {"point": k / n if n else math.nan, "ci_low": low, "ci_high": high, "k": int(k), "n": int(n)}


def evaluate_threshold(
    y_true, score, threshold: float, alpha: float, confidence: float = metrics.CONFIDENCE
) -> dict:
    """The false-alarm rate and false-success recall of one conformal threshold on test episodes.

    An episode is flagged where its score exceeds the threshold (:func:`~.metrics.decide` with that
    threshold), the rule under which the conformal guarantee holds.

    Args:
        y_true: (n,) labels of the test episodes, 1 for a false success.
        score: (n,) their anomaly scores.
        threshold: The threshold (:func:`conformal_threshold`; ``inf`` flags nothing).
        alpha: The false-alarm rate it was set for.
        confidence: Level of the exact intervals.

    Returns:
        ``{"alpha", "threshold", "false_alarm_rate", "fs_recall", "covers_alpha"}``: the two rates
        as :func:`rate` gives them (the realized false-alarm rate on the true successes, the recall on
        the false successes) and whether the false-alarm rate's interval contains ``alpha``.

    Raises:
        ValueError: As :func:`~.metrics.false_alarm_rate` on bad labels or scores.
    """
    alpha = check_alpha(alpha)
    y = np.asarray(y_true)
    flagged = metrics.decide(score, threshold)
    metrics.false_alarm_rate(y, flagged.astype(int))  # validates the labels and lengths
    true, false = y == 0, y == 1
    far = rate(int(flagged[true].sum()), int(true.sum()), confidence)
    recall = rate(int(flagged[false].sum()), int(false.sum()), confidence)
    covers = bool(far["n"] > 0 and far["ci_low"] <= alpha <= far["ci_high"])
    return {
        "alpha": alpha,
        "threshold": float(threshold),
        "false_alarm_rate": far,
        "fs_recall": recall,
        "covers_alpha": covers,
    }
