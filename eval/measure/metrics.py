"""Detection metrics, the decision rule, the metric registry, effect sizes and bootstrap intervals.

Conventions: ``y_true`` is 1 for a false success (``gt_success`` False) and 0 for a true success;
``score`` is the predicted probability of a false success. The one decision rule,
:func:`decide`, calls an episode a false success where its score exceeds :data:`THRESHOLD` (a 0/1
prediction passes through unchanged); a score of exactly 0.5, the output of a detector that learned
nothing, counts as a true success, as scikit-learn's ``argmax`` over ``predict_proba`` decides a tie,
and a curation filter keeps such an episode. Eval, the leaderboard's scorer and ``silentfail filter``
all decide through it. A metric that is undefined on the given episodes (a recall without any
episode of its class, AUROC on one class) is NaN.

:data:`REGISTRY` is the one registry every table and results file reads: each metric's key in
results.json, its function, its column label, whether it takes the decision (``"label"``) or ranks
the scores (``"score"``), and the leaderboard tracks that report it (:data:`TRACKS`). :data:`METRICS`
is its main-track part, the metrics of Table II and the main leaderboard; :func:`aggregate` computes
them all with one bootstrap setting (:data:`N_RESAMPLES` resamples by default, for eval and the scorer
alike), so one predictions file gives one interval wherever it is scored. The other tracks' metrics
(the false-alarm rate of the success-only track, recall at a false-alarm rate of the early-detection
track) are entries of the same registry, and :func:`binomial_interval` gives the exact interval of a
rate at a fixed threshold.

Each metric has a private batched twin over the last axis, which lets :func:`bootstrap_ci` evaluate
all resamples in one vectorized call.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

# The decision threshold on a false-success probability (see decide()).
THRESHOLD = 0.5
# Bootstrap resamples per interval, by default, wherever a metric gets one (eval and the scorer).
N_RESAMPLES = 2000
# Confidence level of the intervals, by default.
CONFIDENCE = 0.95


def decide(score, threshold: float = THRESHOLD) -> np.ndarray:
    """The decision rule: an episode is called a false success where its score exceeds ``threshold``.

    Args:
        score: (..., n) false-success probabilities (or 0/1 predictions, which pass unchanged).
        threshold: Decision threshold; the default is :data:`THRESHOLD`.

    Returns:
        (..., n) bool, True for a predicted false success.
    """
    return np.asarray(score, dtype=np.float64) > threshold


def _check(y_true, score) -> tuple[np.ndarray, np.ndarray]:
    y, s = np.asarray(y_true), np.asarray(score, dtype=np.float64)
    if y.ndim != 1 or y.shape != s.shape or y.size == 0:
        raise ValueError(
            f"y_true and score must be equal-length non-empty 1-D arrays, got {y.shape} and {s.shape}"
        )
    if not np.isin(y, (0, 1)).all():
        raise ValueError(f"y_true must hold only 0 and 1, got values {np.unique(y)!r}")
    if not np.isfinite(s).all():
        raise ValueError("score must be finite")
    return y.astype(bool), s


def _ratio(num, den):
    num, den = np.asarray(num, float), np.asarray(den, float)
    return np.divide(num, den, out=np.full(np.broadcast(num, den).shape, np.nan), where=den > 0)


def _mean2(a, b):
    # Mean of two values, ignoring a NaN one (sklearn's macro averages skip undefined classes).
    return np.where(np.isnan(a), b, np.where(np.isnan(b), a, (a + b) / 2))


def _counts(y, s):
    y, pred = np.asarray(y) > 0.5, decide(s)
    return (y & pred).sum(-1), (~y & ~pred).sum(-1), (~y & pred).sum(-1), (y & ~pred).sum(-1)


def _fs_recall(y, s, axis=-1):
    tp, _, _, fn = _counts(y, s)
    return _ratio(tp, tp + fn)


def _ts_recall(y, s, axis=-1):
    _, tn, fp, _ = _counts(y, s)
    return _ratio(tn, tn + fp)


def _accuracy(y, s, axis=-1):
    tp, tn, fp, fn = _counts(y, s)
    return _ratio(tp + tn, tp + tn + fp + fn)


def _macro_f1(y, s, axis=-1):
    tp, tn, fp, fn = _counts(y, s)
    return _mean2(_ratio(2 * tp, 2 * tp + fp + fn), _ratio(2 * tn, 2 * tn + fn + fp))


def _balanced_accuracy(y, s, axis=-1):
    return _mean2(_fs_recall(y, s), _ts_recall(y, s))


def _auroc(y, s, axis=-1):
    from scipy.stats import rankdata

    # Mann-Whitney U: the probability that a false success outscores a true one, ties counting half.
    y = np.asarray(y) > 0.5
    n_pos, n_neg = y.sum(-1), (~y).sum(-1)
    rank_sum = (rankdata(s, axis=-1) * y).sum(-1)
    return _ratio(rank_sum - n_pos * (n_pos + 1) / 2, n_pos * n_neg)


def _false_alarm_rate(y, s, axis=-1):
    _, tn, fp, _ = _counts(y, s)
    return _ratio(fp, tn + fp)


def _recall_at_false_alarm(y, s, axis=-1, false_alarm=0.1):
    y, s = np.asarray(y) > 0.5, np.asarray(s, float)
    order = np.argsort(-s, axis=-1, kind="stable")
    ys, ss = np.take_along_axis(y, order, -1), np.take_along_axis(s, order, -1)
    tp, fp = np.cumsum(ys, axis=-1), np.cumsum(~ys, axis=-1)
    n_pos, n_neg = tp[..., -1:], fp[..., -1:]
    # Operating points exist only where the threshold separates two distinct scores; flagging nothing
    # (recall 0) is always one.
    tie_end = np.concatenate([ss[..., :-1] != ss[..., 1:], np.ones_like(ss[..., :1], bool)], axis=-1)
    allowed = tie_end & (fp <= false_alarm * n_neg + 1e-9)
    best = np.where(allowed, tp, 0).max(-1)
    return np.where((n_pos[..., 0] > 0) & (n_neg[..., 0] > 0), best / np.maximum(n_pos[..., 0], 1), np.nan)


def _precision_at_recall(y, s, axis=-1, recall=0.95):
    y, s = np.asarray(y) > 0.5, np.asarray(s, float)
    order = np.argsort(-s, axis=-1, kind="stable")
    ys, ss = np.take_along_axis(y, order, -1), np.take_along_axis(s, order, -1)
    tp = np.cumsum(ys, axis=-1)
    n_pos = tp[..., -1:]
    # Operating points exist only where the threshold separates two distinct scores.
    tie_end = np.concatenate([ss[..., :-1] != ss[..., 1:], np.ones_like(ss[..., :1], bool)], axis=-1)
    reached = tie_end & (tp >= recall * n_pos - 1e-9)
    precision = tp / np.arange(1, y.shape[-1] + 1)
    best = np.where(reached, precision, -np.inf).max(-1)
    return np.where(n_pos[..., 0] > 0, best, np.nan)


def false_success_recall(y_true, score_or_pred) -> float:
    """Share of false successes the detector flags (the paper's headline metric).

    Args:
        y_true: (n,) 1 for a false success, 0 for a true success.
        score_or_pred: (n,) scores in [0, 1] or 0/1 predictions.

    Returns:
        TP / (TP + FN); NaN without any false success.
    """
    return float(_fs_recall(*_check(y_true, score_or_pred)))


def true_success_recall(y_true, score_or_pred) -> float:
    """Share of true successes the detector passes: TN / (TN + FP); NaN without any (shapes as above)."""
    return float(_ts_recall(*_check(y_true, score_or_pred)))


def accuracy(y_true, score_or_pred) -> float:
    """Share of episodes classified correctly; (n,) inputs as :func:`false_success_recall`."""
    return float(_accuracy(*_check(y_true, score_or_pred)))


def macro_f1(y_true, score_or_pred) -> float:
    """Mean F1 of the two classes (a class absent from both truth and prediction is skipped)."""
    return float(_macro_f1(*_check(y_true, score_or_pred)))


def balanced_accuracy(y_true, score_or_pred) -> float:
    """Mean of false- and true-success recall (a class absent from ``y_true`` is skipped)."""
    return float(_balanced_accuracy(*_check(y_true, score_or_pred)))


def auroc(y_true, score) -> float:
    """Area under the ROC curve of ``score`` for false successes.

    Args:
        y_true: (n,) labels, 1 for a false success.
        score: (n,) scores; ties count one half.

    Returns:
        AUROC in [0, 1]; NaN unless both classes are present.
    """
    return float(_auroc(*_check(y_true, score)))


def false_alarm_rate(y_true, score_or_pred) -> float:
    """Share of true successes the detector flags: FP / (FP + TN), one minus true-success recall.

    Args:
        y_true: (n,) 1 for a false success, 0 for a true success.
        score_or_pred: (n,) scores decided by :func:`decide`, or 0/1 predictions (a track's own
            decision at its threshold).

    Returns:
        The rate in [0, 1]; NaN without any true success.
    """
    return float(_false_alarm_rate(*_check(y_true, score_or_pred)))


def recall_at_false_alarm(y_true, score, false_alarm: float = 0.1) -> float:
    """Best false-success recall among thresholds that flag at most ``false_alarm`` of the true successes.

    The operating point a monitor would be run at: its threshold is set so that no more than a share
    ``false_alarm`` of good episodes raise an alarm, and the recall is what it then catches.

    Args:
        y_true: (n,) labels, 1 for a false success.
        score: (n,) scores, higher for a likelier false success (any finite values: only their order counts).
        false_alarm: Largest allowed false-alarm rate, in [0, 1).

    Returns:
        Recall in [0, 1]; NaN unless both classes are present.

    Raises:
        ValueError: If ``false_alarm`` is outside [0, 1).
    """
    if not 0 <= false_alarm < 1:
        raise ValueError(f"false_alarm must be in [0, 1), got {false_alarm!r}")
    return float(_recall_at_false_alarm(*_check(y_true, score), false_alarm=false_alarm))


def precision_at_recall(y_true, score, recall: float = 0.95) -> float:
    """Best precision among thresholds that flag at least ``recall`` of the false successes.

    Args:
        y_true: (n,) labels, 1 for a false success.
        score: (n,) scores.
        recall: Required false-success recall in (0, 1].

    Returns:
        Precision in [0, 1]; NaN without any false success.

    Raises:
        ValueError: If ``recall`` is outside (0, 1].
    """
    if not 0 < recall <= 1:
        raise ValueError(f"recall must be in (0, 1], got {recall!r}")
    return float(_precision_at_recall(*_check(y_true, score), recall=recall))


def _confusion_from_counts(y, s, counts):
    """(R,) TP, TN, FP, FN of resamples given as (R, n) multiplicities of the n episodes."""
    y, pred = np.asarray(y) > 0.5, decide(s)
    return tuple(counts @ mask.astype(float) for mask in (y & pred, ~y & ~pred, ~y & pred, y & ~pred))


def _label_from_counts(metric: Callable):
    def from_counts(y, s, counts):
        tp, tn, fp, fn = _confusion_from_counts(y, s, counts)
        if metric is false_success_recall:
            return _ratio(tp, tp + fn)
        if metric is true_success_recall:
            return _ratio(tn, tn + fp)
        if metric is accuracy:
            return _ratio(tp + tn, tp + tn + fp + fn)
        if metric is macro_f1:
            return _mean2(_ratio(2 * tp, 2 * tp + fp + fn), _ratio(2 * tn, 2 * tn + fn + fp))
        if metric is false_alarm_rate:
            return _ratio(fp, tn + fp)
        return _mean2(_ratio(tp, tp + fn), _ratio(tn, tn + fp))  # balanced accuracy

    return from_counts


def _score_groups(y, s, counts, descending: bool):
    """Per resample, the positive and negative counts of each distinct score, in score order."""
    s = np.asarray(s, float)
    order = np.argsort(-s if descending else s, kind="stable")
    sorted_s = s[order]
    starts = np.flatnonzero(np.r_[True, sorted_s[1:] != sorted_s[:-1]])
    c, pos = counts[:, order], (np.asarray(y) > 0.5)[order].astype(float)
    return np.add.reduceat(c * pos, starts, axis=1), np.add.reduceat(c * (1 - pos), starts, axis=1)


def _auroc_from_counts(y, s, counts):
    # Mann-Whitney U over the resample: pairs (false, true success) ordered right, ties one half.
    g_pos, g_neg = _score_groups(y, s, counts, descending=False)
    below = np.cumsum(g_neg, axis=1) - g_neg
    u = (g_pos * (below + 0.5 * g_neg)).sum(1)
    return _ratio(u, g_pos.sum(1) * g_neg.sum(1))


def _precision_at_recall_from_counts(y, s, counts, recall=0.95):
    g_pos, g_neg = _score_groups(y, s, counts, descending=True)
    tp, flagged = np.cumsum(g_pos, axis=1), np.cumsum(g_pos + g_neg, axis=1)
    n_pos = tp[:, -1:]
    # Thresholds sit between distinct scores; a score absent from a resample repeats the one before.
    reached = (flagged > 0) & (tp >= recall * n_pos - 1e-9)
    precision = np.divide(tp, flagged, out=np.zeros_like(tp), where=flagged > 0)
    best = np.where(reached, precision, -np.inf).max(1)
    return np.where(n_pos[:, 0] > 0, best, np.nan)


def _recall_at_false_alarm_from_counts(y, s, counts, false_alarm=0.1):
    g_pos, g_neg = _score_groups(y, s, counts, descending=True)
    tp, fp = np.cumsum(g_pos, axis=1), np.cumsum(g_neg, axis=1)
    n_pos, n_neg = tp[:, -1], fp[:, -1]
    # Thresholds sit between distinct scores, as in the plain function; flagging nothing is allowed.
    allowed = fp <= false_alarm * n_neg[:, None] + 1e-9
    best = np.where(allowed, tp, 0).max(1)
    return np.where((n_pos > 0) & (n_neg > 0), best / np.maximum(n_pos, 1), np.nan)


# Each metric evaluated on every bootstrap resample at once, from the resamples' multiplicities of
# the n episodes ((R, n) counts): O(R n) and no (R, n) sort, where the resampled arrays would need one.
_FROM_COUNTS: dict[Callable, Callable] = {
    **{
        m: _label_from_counts(m)
        for m in (false_success_recall, true_success_recall, accuracy, macro_f1, false_alarm_rate)
    },
    balanced_accuracy: _label_from_counts(balanced_accuracy),
    auroc: _auroc_from_counts,
    precision_at_recall: _precision_at_recall_from_counts,
    recall_at_false_alarm: _recall_at_false_alarm_from_counts,
}

# The leaderboard's tracks (eval/leaderboard/tracks/protocol.py, docs/tracks.md): the main one (detectors
# trained on labelled false successes, scoring the finished episode), the success-only one (trained on
# true successes alone, thresholded by split conformal prediction) and the early-detection one (a score
# at each prefix of the episode).
MAIN_TRACK, SUCCESS_ONLY_TRACK, EARLY_TRACK = "main", "success_only", "early_detection"
TRACKS = (MAIN_TRACK, SUCCESS_ONLY_TRACK, EARLY_TRACK)


@dataclass(frozen=True)
class Metric:
    """One entry of the metric registry.

    Attributes:
        key: Its key in results.json and score files.
        label: Its column header in reports, cards and the leaderboard.
        function: ``function(y_true, score_or_pred, **kwargs) -> float``.
        takes: ``"label"`` for a metric of the decision (:func:`decide`, or a submission's own
            ``predicted_label``), ``"score"`` for one that ranks the scores.
        kwargs: Fixed keyword arguments of ``function``.
        tracks: The leaderboard tracks (:data:`TRACKS`) that report it.
    """

    key: str
    label: str
    function: Callable
    takes: str
    kwargs: dict = field(default_factory=dict)
    tracks: tuple[str, ...] = (MAIN_TRACK,)

    def __post_init__(self):
        """Validate values."""
        if self.takes not in ("label", "score"):
            raise ValueError(f"takes must be 'label' or 'score', got {self.takes!r}")
        if not self.tracks or any(t not in TRACKS for t in self.tracks):
            raise ValueError(f"tracks must be a non-empty subset of {TRACKS}, got {self.tracks!r}")

    def __call__(self, y_true, score_or_pred) -> float:
        """The metric's value on (n,) labels and (n,) scores (or 0/1 predictions)."""
        return self.function(y_true, score_or_pred, **self.kwargs)


# The early-detection track's operating point: the false-alarm rate its recall is read at.
EARLY_FALSE_ALARM = 0.1
REGISTRY: tuple[Metric, ...] = (
    Metric("accuracy", "Accuracy", accuracy, "label"),
    Metric("fs_recall", "FS recall", false_success_recall, "label", tracks=(MAIN_TRACK, SUCCESS_ONLY_TRACK)),
    Metric("ts_recall", "TS recall", true_success_recall, "label"),
    Metric("macro_f1", "Macro F1", macro_f1, "label"),
    Metric("balanced_accuracy", "Balanced acc.", balanced_accuracy, "label"),
    Metric("auroc", "AUROC", auroc, "score", tracks=TRACKS),
    Metric("precision_at_95_recall", "Prec. @ 95% FS recall", precision_at_recall, "score", {"recall": 0.95}),
    Metric("false_alarm_rate", "False-alarm rate", false_alarm_rate, "label", tracks=(SUCCESS_ONLY_TRACK,)),
    Metric(
        "fs_recall_at_10_false_alarm",
        "FS recall @ 10% false alarms",
        recall_at_false_alarm,
        "score",
        {"false_alarm": EARLY_FALSE_ALARM},
        tracks=(EARLY_TRACK,),
    ),
)
METRIC_BY_KEY: dict[str, Metric] = {m.key: m for m in REGISTRY}


def track_metrics(track: str) -> tuple[Metric, ...]:
    """The registry's metrics that one track reports, in registry order.

    Raises:
        ValueError: If ``track`` is not one of :data:`TRACKS`.
    """
    if track not in TRACKS:
        raise ValueError(f"track must be one of {TRACKS}, got {track!r}")
    return tuple(m for m in REGISTRY if track in m.tracks)


# The main track's metrics: Table II, the main leaderboard and every results file's ``aggregated``.
METRICS: tuple[Metric, ...] = track_metrics(MAIN_TRACK)
METRIC_KEYS: tuple[str, ...] = tuple(m.key for m in METRICS)


def metric_label(key: str) -> str:
    """A metric's column header from the registry.

    Raises:
        ValueError: If ``key`` is not a registered metric.
    """
    if key not in METRIC_BY_KEY:
        raise ValueError(f"metric must be one of {list(METRIC_BY_KEY)}, got {key!r}")
    return METRIC_BY_KEY[key].label


def aggregate(
    y_true,
    score,
    predicted_label=None,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
    random_state: int = 42,
    track: str = MAIN_TRACK,
) -> dict:
    """Every registered metric of a track with its bootstrap interval.

    Args:
        y_true: (n,) labels, 1 for a false success.
        score: (n,) false-success scores.
        predicted_label: (n,) 0/1 decisions for the label metrics; None applies :func:`decide` to
            ``score``.
        n_resamples: Bootstrap resamples.
        confidence: Confidence level in (0, 1).
        random_state: Seed of the resampling.
        track: Whose metrics (:func:`track_metrics`); the main track's are :data:`METRICS`.

    Returns:
        ``{key: {"point", "ci_low", "ci_high"}}`` for every metric of the track (NaN where
        undefined), plus ``n_test`` and ``n_false_success``.
    """
    y = np.asarray(y_true)
    decision = decide(score) if predicted_label is None else np.asarray(predicted_label)
    out: dict = {"n_test": int(len(y)), "n_false_success": int(np.sum(y))}
    # Every metric sees the same resamples (bootstrap_ci draws them from the same seed); drawn once.
    counts = resample_counts(len(y), n_resamples, random_state) if len(y) >= 2 else None
    for m in track_metrics(track):
        point, low, high = bootstrap_ci(
            m.function,
            y,
            decision.astype(int) if m.takes == "label" else score,
            n_resamples=n_resamples,
            confidence=confidence,
            random_state=random_state,
            _counts=counts,
            **m.kwargs,
        )
        out[m.key] = {"point": point, "ci_low": low, "ci_high": high}
    return out


def resample_counts(n: int, n_resamples: int, random_state: int) -> np.ndarray:
    """(n_resamples, n) multiplicities of each episode in each bootstrap resample.

    The resampled indices are drawn as ``scipy.stats.bootstrap(paired=True)`` draws them,
    ``default_rng(random_state).integers(0, n, (n_resamples, n))``, so the intervals are the ones it gives.
    """
    idx = np.random.default_rng(random_state).integers(0, n, (n_resamples, n))
    counts = np.bincount((idx + np.arange(n_resamples)[:, None] * n).ravel(), minlength=n_resamples * n)
    return counts.reshape(n_resamples, n).astype(float)


def on_resamples(metric: Callable, y: np.ndarray, s: np.ndarray, counts: np.ndarray, **metric_kwargs):
    """A metric on every bootstrap resample, the resamples given as (R, n) episode multiplicities.

    This module's metrics run vectorized over all resamples at once; any other metric is called once
    per resample on the resampled episodes.

    Args:
        metric: ``metric(y_true, score, **metric_kwargs) -> float``.
        y: (n,) 0/1 labels.
        s: (n,) scores.
        counts: (R, n) multiplicities, from :func:`resample_counts`.
        **metric_kwargs: Passed to ``metric``.

    Returns:
        (R,) float values; NaN where the metric is undefined on a resample.
    """
    from_counts = _FROM_COUNTS.get(metric)
    if from_counts is not None:
        return np.asarray(from_counts(y, s, counts, **metric_kwargs), dtype=float)
    rows = [np.repeat(np.arange(y.size), c.astype(int)) for c in counts]
    return np.array([metric(y[r], s[r], **metric_kwargs) for r in rows], dtype=float)


def bootstrap_ci(
    metric: Callable,
    y_true,
    score,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
    random_state: int = 42,
    _counts: np.ndarray | None = None,
    **metric_kwargs,
) -> tuple[float, float, float]:
    """Point estimate and percentile bootstrap interval of a metric over test episodes.

    Episodes are resampled with their labels and scores together, as ``scipy.stats.bootstrap`` with
    ``paired=True`` and ``method="percentile"`` resamples them (the same draws from the same seed, the
    same interval). Resamples on which the metric is undefined are left out of the percentiles.
    Where a skewed bootstrap distribution puts the point estimate outside the percentile interval,
    the interval is widened to include it, so an interval always contains its estimate.

    Args:
        metric: ``metric(y_true, score, **metric_kwargs) -> float``; this module's metrics run vectorized.
        y_true: (n,) labels, 1 for a false success.
        score: (n,) scores.
        n_resamples: Bootstrap resamples.
        confidence: Confidence level in (0, 1).
        random_state: Seed of the resampling.
        _counts: The resamples' (n_resamples, n) episode multiplicities, if already drawn from
            ``random_state`` (:func:`aggregate` draws them once for all its metrics).
        **metric_kwargs: Passed to ``metric`` (e.g. ``recall`` for :func:`precision_at_recall`).

    Returns:
        ``(point, low, high)``; the bounds are NaN when the point is NaN or fewer than two episodes
        are given.
    """
    y, s = _check(y_true, score)
    point = float(metric(y.astype(int), s, **metric_kwargs))
    if not np.isfinite(point) or y.size < 2:
        return point, float("nan"), float("nan")
    # Every resample is evaluated at once from its episode multiplicities (eval computes a few hundred
    # intervals of 2000 resamples each; scipy.stats.bootstrap, same draws, took 40 ms an interval).
    counts = _counts if _counts is not None else resample_counts(y.size, n_resamples, random_state)
    theta = on_resamples(metric, y.astype(int), s, counts, **metric_kwargs)
    return (point, *percentile_interval(theta, point, confidence))


def percentile_interval(values, point: float, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The percentile bootstrap interval of ``values``, widened where needed to contain ``point``.

    Resamples on which the statistic is undefined (NaN: one class only) are left out. Where a skewed
    bootstrap distribution puts the point estimate outside the percentile interval, the interval is
    widened to include it, so an interval always contains its estimate.

    Returns:
        ``(low, high)``; NaN when no value is finite.
    """
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return math.nan, math.nan
    tail = (1 - confidence) / 2
    low, high = np.quantile(values, [tail, 1 - tail])
    return float(min(low, point)), float(max(high, point))


def binomial_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The exact (Clopper-Pearson) interval of a rate of ``k`` events in ``n`` trials.

    The interval of a rate at a fixed threshold, such as the false-alarm rate of a conformal threshold
    on the test split's true successes: each of the ``n`` episodes is flagged or not, independently
    given the threshold, so the count is binomial. Exact rather than bootstrapped, because the rates
    of interest sit near 0, where a percentile bootstrap of a few events collapses to a point.

    Args:
        k: Events (flagged episodes), 0 <= k <= n.
        n: Trials (episodes).
        confidence: Confidence level in (0, 1).

    Returns:
        ``(low, high)`` in [0, 1]; NaN for ``n == 0``.

    Raises:
        ValueError: If ``k``, ``n`` are not counts with ``0 <= k <= n`` or ``confidence`` is outside (0, 1).
    """
    from scipy.stats import beta

    if isinstance(k, bool) or isinstance(n, bool) or int(k) != k or int(n) != n or not 0 <= k <= n:
        raise ValueError(f"k and n must be counts with 0 <= k <= n, got {k!r} and {n!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    if n == 0:
        return math.nan, math.nan
    tail = (1 - confidence) / 2
    low = 0.0 if k == 0 else float(beta.ppf(tail, k, n - k + 1))
    high = 1.0 if k == n else float(beta.ppf(1 - tail, k + 1, n - k))
    return low, high


def cohens_d(a, b) -> float:
    """Cohen's d of two samples with the pooled standard deviation.

    Args:
        a: (n_a,) first sample (here: true successes); NaNs are dropped.
        b: (n_b,) second sample (false successes).

    Returns:
        ``(mean(a) - mean(b)) / s_pooled`` with ``s_pooled**2 = ((n_a-1) var_a + (n_b-1) var_b) /
        (n_a + n_b - 2)``; 0 for equal constant samples, +-inf for different constant samples, NaN
        with fewer than two values in either sample.
    """
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size < 2 or b.size < 2:
        return float("nan")
    gap = a.mean() - b.mean()
    pooled = np.sqrt(((a.size - 1) * a.var(ddof=1) + (b.size - 1) * b.var(ddof=1)) / (a.size + b.size - 2))
    if pooled == 0:
        return 0.0 if gap == 0 else float(np.copysign(np.inf, gap))
    return float(gap / pooled)
