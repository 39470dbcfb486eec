"""Early detection: what a monitor could tell from the first frames of an episode, and from when.

A submission to the early-detection track scores every test episode at each of a fixed set of
prefixes (:func:`prefix_lengths`: every 50 frames, 50 to 400), each score computed from the frames
before that prefix only. Three numbers summarize it, each with a bootstrap interval over the test
episodes (one set of resamples for every prefix, so the prefixes are compared on the same draws):

- the AUROC at each prefix (the registry's :func:`~.metrics.auroc`);
- the **earliest prefix** at which false-success recall reaches :data:`EARLY_RECALL` (0.8) at a
  false-alarm rate of at most :data:`~.metrics.EARLY_FALSE_ALARM` (0.1; the registry's
  :func:`~.metrics.recall_at_false_alarm`); None where no prefix reaches it;
- the **area under the AUROC-versus-prefix curve** (trapezoids over the prefix lengths), divided by
  the prefix range, so that it is an AUROC averaged over time: 1.0 for a detector perfect from the
  first prefix on, 0.5 for one at chance throughout.

Arrays of scores are (n_episodes, n_prefixes), prefixes in increasing order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from silentfail.contract import EPISODE_FRAMES

from . import metrics

# Prefixes every this many frames (1 s at 50 fps): 8 of the 400-frame episode (issue 31).
PREFIX_STEP_FRAMES = 50
# The recall the earliest prefix must reach, at the registry's early false-alarm rate.
EARLY_RECALL = 0.8
# The registry's key of that recall (false-success recall at EARLY_FALSE_ALARM).
RECALL_METRIC = "fs_recall_at_10_false_alarm"


def prefix_lengths(n_frames: int = EPISODE_FRAMES, step: int = PREFIX_STEP_FRAMES) -> tuple[int, ...]:
    """The track's prefix lengths in frames: ``step, 2 step, ..., n_frames``.

    Raises:
        ValueError: If ``step`` is not a positive divisor of ``n_frames``.
    """
    if not isinstance(step, int) or step < 1 or n_frames % step:
        raise ValueError(f"step must be a positive divisor of {n_frames}, got {step!r}")
    return tuple(range(step, n_frames + 1, step))


def _check(y_true, scores, prefixes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    y = np.asarray(y_true).astype(int)
    s = np.asarray(scores, dtype=np.float64)
    p = np.asarray(prefixes, dtype=np.int64)
    if s.ndim != 2 or s.shape != (y.size, p.size) or p.size == 0:
        raise ValueError(
            f"scores must be (n_episodes, n_prefixes) = ({y.size}, {p.size}), got shape {s.shape}"
        )
    if np.any(np.diff(p) <= 0):
        raise ValueError(f"prefixes must increase, got {p.tolist()}")
    return y, s, p


def auroc_area(aurocs, prefixes: Sequence[int]) -> np.ndarray:
    """Area under the AUROC-versus-prefix curve over the prefix range (an AUROC averaged over time).

    Args:
        aurocs: (..., n_prefixes) AUROC at each prefix.
        prefixes: (n_prefixes,) increasing prefix lengths (frames).

    Returns:
        (...) trapezoid area divided by ``prefixes[-1] - prefixes[0]`` (the one AUROC for a single
        prefix); NaN where any AUROC is NaN.
    """
    a = np.asarray(aurocs, dtype=np.float64)
    p = np.asarray(prefixes, dtype=np.float64)
    if p.size == 1:
        return a[..., 0]
    return np.trapezoid(a, p, axis=-1) / (p[-1] - p[0])


def earliest_prefix(recalls, prefixes: Sequence[int], recall: float = EARLY_RECALL) -> np.ndarray:
    """The first prefix whose recall reaches ``recall``.

    Args:
        recalls: (..., n_prefixes) false-success recall at the track's false-alarm rate, per prefix.
        prefixes: (n_prefixes,) increasing prefix lengths.
        recall: The recall to reach.

    Returns:
        (...) float prefix lengths; ``inf`` where no prefix reaches it, NaN where a recall is NaN
        (one class only).
    """
    r = np.asarray(recalls, dtype=np.float64)
    p = np.asarray(prefixes, dtype=np.float64)
    reached = r >= recall - 1e-12
    first = np.where(reached.any(-1), p[np.argmax(reached, axis=-1)], np.inf)
    return np.where(np.isnan(r).any(-1), np.nan, first)


def _discrete_interval(values: np.ndarray, point: float, confidence: float) -> tuple[float, float]:
    """Percentile interval of a statistic that takes few values (prefixes, or ``inf``), widened to ``point``.

    The inverted-CDF quantile returns values the statistic takes, never an interpolation between
    a prefix and ``inf``.
    """
    values = values[~np.isnan(values)]
    if values.size == 0:
        return math.nan, math.nan
    tail = (1 - confidence) / 2
    low = float(np.quantile(values, tail, method="inverted_cdf"))
    high = float(np.quantile(values, 1 - tail, method="inverted_cdf"))
    return min(low, point), max(high, point)


def _interval(point: float, low: float, high: float) -> dict:
    return {"point": float(point), "ci_low": float(low), "ci_high": float(high)}


def summarize(
    y_true,
    scores,
    prefixes: Sequence[int],
    n_resamples: int = metrics.N_RESAMPLES,
    confidence: float = metrics.CONFIDENCE,
    random_state: int = 42,
) -> dict:
    """Every early-detection number with its bootstrap interval (module docstring).

    Args:
        y_true: (n,) labels, 1 for a false success.
        scores: (n, n_prefixes) scores, higher for a likelier false success.
        prefixes: (n_prefixes,) increasing prefix lengths (frames).
        n_resamples: Bootstrap resamples (the same draws for every prefix).
        confidence: Interval confidence level.
        random_state: Seed of the resampling.

    Returns:
        ``{"per_prefix": [{"prefix", <track metric>: {"point", "ci_low", "ci_high"}, ...}],
        "auroc_area": {...}, "earliest_prefix": {...}, "auroc_final": {...}}``; the earliest prefix is
        ``inf`` where no prefix reaches :data:`EARLY_RECALL` (NaN: undefined, one class only).
        ``auroc_final`` is the AUROC at the last prefix, the whole episode.

    Raises:
        ValueError: If the arrays' shapes disagree or the prefixes do not increase.
    """
    y, s, p = _check(y_true, scores, prefixes)
    track = metrics.track_metrics(metrics.EARLY_TRACK)
    counts = metrics.resample_counts(y.size, n_resamples, random_state) if y.size >= 2 else None
    per_prefix, theta = [], {}
    for j, prefix in enumerate(p.tolist()):
        row = {"prefix": int(prefix)}
        for m in track:
            point, low, high = metrics.bootstrap_ci(
                m.function, y, s[:, j], n_resamples, confidence, random_state, _counts=counts, **m.kwargs
            )
            row[m.key] = _interval(point, low, high)
            if counts is not None:
                theta.setdefault(m.key, []).append(
                    metrics.on_resamples(m.function, y, s[:, j], counts, **m.kwargs)
                )
        per_prefix.append(row)
    aurocs = np.array([r["auroc"]["point"] for r in per_prefix])
    recalls = np.array([r[RECALL_METRIC]["point"] for r in per_prefix])
    area, first = float(auroc_area(aurocs, p)), float(earliest_prefix(recalls, p))
    area_ci = first_ci = (math.nan, math.nan)
    if counts is not None and math.isfinite(area):
        area_ci = metrics.percentile_interval(auroc_area(np.stack(theta["auroc"], 1), p), area, confidence)
    if counts is not None and not math.isnan(first):
        first_draws = earliest_prefix(np.stack(theta[RECALL_METRIC], 1), p)
        first_ci = _discrete_interval(first_draws, first, confidence)
    return {
        "per_prefix": per_prefix,
        "auroc_area": _interval(area, *area_ci),
        "earliest_prefix": _interval(first, *first_ci),
        "auroc_final": per_prefix[-1]["auroc"],
    }


def paired_area_difference(
    y_true,
    scores_a,
    scores_b,
    prefixes: Sequence[int],
    counts: np.ndarray,
    confidence: float = metrics.CONFIDENCE,
) -> tuple[float, float, float]:
    """The paired bootstrap difference ``a - b`` in the area under the AUROC-versus-prefix curve.

    Both submissions are scored on every resample of the same test episodes, as
    :func:`~.compare.paired_bootstrap_ci` does for one score.

    Args:
        y_true: (n,) labels.
        scores_a: (n, n_prefixes) scores of submission a.
        scores_b: (n, n_prefixes) scores of submission b.
        prefixes: (n_prefixes,) prefix lengths.
        counts: (R, n) episode multiplicities of the resamples (:func:`~.metrics.resample_counts`).
        confidence: Interval confidence level.

    Returns:
        ``(point, low, high)``; NaN bounds where no resample holds both classes.
    """
    y, a, p = _check(y_true, scores_a, prefixes)
    _, b, _ = _check(y_true, scores_b, prefixes)

    def area(s: np.ndarray) -> tuple[float, np.ndarray]:
        point = float(auroc_area([metrics.auroc(y, s[:, j]) for j in range(p.size)], p))
        draws = np.stack([metrics.on_resamples(metrics.auroc, y, s[:, j], counts) for j in range(p.size)], 1)
        return point, auroc_area(draws, p)

    (point_a, draws_a), (point_b, draws_b) = area(a), area(b)
    point = point_a - point_b
    if not math.isfinite(point):
        return point, math.nan, math.nan
    return (point, *metrics.percentile_interval(draws_a - draws_b, point, confidence))
