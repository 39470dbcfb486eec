"""Metrics on hand-checked examples, their agreement with scikit-learn, and bootstrap intervals."""

import math

import numpy as np
import pytest
from sklearn import metrics as skm

from silentfail.eval.measure import metrics

# Hand-checked: TP=2 (0.9, 0.8), FN=1 (0.2), TN=1 (0.1), FP=1 (0.6).
Y = np.array([1, 1, 1, 0, 0])
S = np.array([0.9, 0.8, 0.2, 0.1, 0.6])
ALL = [
    metrics.accuracy,
    metrics.false_success_recall,
    metrics.true_success_recall,
    metrics.macro_f1,
    metrics.balanced_accuracy,
    metrics.auroc,
    metrics.precision_at_recall,
]


def test_hand_checked_values():
    """Every metric on a five-episode example worked out by hand."""
    assert metrics.false_success_recall(Y, S) == pytest.approx(2 / 3)
    assert metrics.true_success_recall(Y, S) == pytest.approx(1 / 2)
    assert metrics.accuracy(Y, S) == pytest.approx(3 / 5)
    assert metrics.macro_f1(Y, S) == pytest.approx((2 / 3 + 1 / 2) / 2)  # F1: 4/6 and 2/4
    assert metrics.balanced_accuracy(Y, S) == pytest.approx(7 / 12)
    assert metrics.auroc(Y, S) == pytest.approx(5 / 6)  # 5 of the 6 (false, true) pairs ordered right
    # Flagging all three false successes needs threshold 0.2, which also flags 0.6: precision 3/4.
    assert metrics.precision_at_recall(Y, S) == pytest.approx(3 / 4)
    assert metrics.precision_at_recall(Y, S, recall=0.5) == pytest.approx(1.0)


def test_predictions_and_ties():
    """0/1 predictions pass through; a score of exactly 0.5 is a true-success call; AUROC ties count half."""
    assert metrics.false_success_recall(Y, (S > 0.5).astype(int)) == pytest.approx(2 / 3)
    assert metrics.false_success_recall([1, 0], [0.5, 0.5]) == 0.0
    assert metrics.auroc([1, 0], [0.5, 0.5]) == 0.5


def test_undefined_is_nan():
    """With one class present, AUROC, precision at recall and the other recall are NaN."""
    y, s = np.zeros(4, int), np.array([0.1, 0.7, 0.2, 0.4])
    assert math.isnan(metrics.auroc(y, s))
    assert math.isnan(metrics.false_success_recall(y, s))
    assert math.isnan(metrics.precision_at_recall(y, s))
    assert metrics.true_success_recall(y, s) == pytest.approx(3 / 4)
    assert metrics.balanced_accuracy(y, s) == pytest.approx(3 / 4)


def test_agrees_with_sklearn():
    """On random examples with ties, each metric equals scikit-learn's."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        y = rng.integers(0, 2, 30)
        y[:2] = [0, 1]
        s = np.round(rng.random(30), 1)
        pred = (s > 0.5).astype(int)
        assert metrics.auroc(y, s) == pytest.approx(skm.roc_auc_score(y, s))
        assert metrics.macro_f1(y, s) == pytest.approx(skm.f1_score(y, pred, average="macro"))
        assert metrics.balanced_accuracy(y, s) == pytest.approx(skm.balanced_accuracy_score(y, pred))
        assert metrics.false_success_recall(y, s) == pytest.approx(skm.recall_score(y, pred))
        precision, recall, _ = skm.precision_recall_curve(y, s)
        assert metrics.precision_at_recall(y, s) == pytest.approx(precision[recall >= 0.95].max())


def test_bad_inputs():
    """Mismatched lengths, labels other than 0/1 and non-finite scores are ValueErrors."""
    with pytest.raises(ValueError, match="equal-length"):
        metrics.accuracy([1, 0], [0.5])
    with pytest.raises(ValueError, match="only 0 and 1"):
        metrics.accuracy([2, 0], [0.5, 0.5])
    with pytest.raises(ValueError, match="finite"):
        metrics.auroc([1, 0], [np.nan, 0.5])
    with pytest.raises(ValueError, match="recall must be"):
        metrics.precision_at_recall(Y, S, recall=0)


@pytest.mark.parametrize("metric", ALL, ids=lambda m: m.__name__)
def test_bootstrap_interval_contains_point(metric):
    """Every interval contains its point estimate and is reproducible for a seed."""
    rng = np.random.default_rng(1)
    for n in (5, 40, 150):
        y = rng.integers(0, 2, n)
        y[:2] = [0, 1]
        s = np.clip(0.3 * y + 0.7 * rng.random(n), 0, 1)
        point, low, high = metrics.bootstrap_ci(metric, y, s, n_resamples=300)
        assert point == pytest.approx(metric(y, s))
        assert low <= point <= high
        assert metrics.bootstrap_ci(metric, y, s, n_resamples=300) == (point, low, high)


def test_bootstrap_vectorized_matches_plain_callable():
    """The vectorized path gives the same interval as calling the metric on each resample."""
    rng = np.random.default_rng(2)
    y, s = rng.integers(0, 2, 60), rng.random(60)
    for metric in (metrics.auroc, metrics.macro_f1, metrics.precision_at_recall):
        fast = metrics.bootstrap_ci(metric, y, s, n_resamples=200, random_state=3)
        slow = metrics.bootstrap_ci(lambda a, b, m=metric: m(a, b), y, s, n_resamples=200, random_state=3)
        np.testing.assert_allclose(fast, slow)


def test_bootstrap_degrades_to_nan():
    """Undefined point estimates or a single episode give NaN bounds, not an error."""
    point, low, high = metrics.bootstrap_ci(metrics.auroc, [0, 0, 0], [0.1, 0.2, 0.3])
    assert math.isnan(point) and math.isnan(low) and math.isnan(high)
    point, low, high = metrics.bootstrap_ci(metrics.accuracy, [1], [0.9])
    assert point == 1.0 and math.isnan(low) and math.isnan(high)


def test_cohens_d():
    """d uses the pooled SD: [1,2,3] vs [2,3,4] is -1; constant samples give 0 or inf; NaNs are dropped."""
    assert metrics.cohens_d([1, 2, 3], [2, 3, 4]) == pytest.approx(-1.0)
    assert metrics.cohens_d([2, 3, 4, np.nan], [1, 2, 3]) == pytest.approx(1.0)
    # Unequal sizes: pooled variance ((3-1)*1 + (2-1)*0.5) / 3 = 5/6.
    assert metrics.cohens_d([1, 2, 3], [0, 1]) == pytest.approx(1.5 / np.sqrt(5 / 6))
    assert metrics.cohens_d([1, 1], [1, 1]) == 0.0
    assert metrics.cohens_d([2, 2], [1, 1]) == math.inf
    assert math.isnan(metrics.cohens_d([1], [1, 2]))


@pytest.mark.parametrize("metric", metrics.METRICS, ids=lambda m: m.key)
def test_bootstrap_equals_scipy_paired_percentile_bootstrap(metric):
    """Every registry metric's interval is scipy.stats.bootstrap's (paired, percentile, same seed)."""
    import warnings

    from scipy.stats import bootstrap

    rng = np.random.default_rng(5)
    y = (rng.random(120) < 0.35).astype(int)
    score = np.round(rng.random(120), 2)  # with ties
    x = metrics.decide(score).astype(int) if metric.takes == "label" else score
    point, low, high = metrics.bootstrap_ci(
        metric.function, y, x, n_resamples=400, random_state=7, **metric.kwargs
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = bootstrap(
            (y, x),
            lambda a, b: metric(a, b),
            n_resamples=400,
            paired=True,
            vectorized=False,
            method="percentile",
            rng=np.random.default_rng(7),
        ).confidence_interval
    assert point == metric(y, x)
    np.testing.assert_allclose([low, high], [min(ref.low, point), max(ref.high, point)], rtol=0, atol=1e-12)


def test_decision_rule_is_strictly_above_the_threshold():
    """decide() calls a 0.5 tie a true success (as sklearn's argmax does); aggregate uses it."""
    np.testing.assert_array_equal(metrics.decide([0.49, 0.5, 0.51]), [False, False, True])
    agg = metrics.aggregate(np.array([1, 0, 1, 0]), np.full(4, 0.5), n_resamples=100)
    assert agg["fs_recall"]["point"] == 0.0 and agg["ts_recall"]["point"] == 1.0
    assert set(metrics.METRIC_KEYS) <= set(agg) and metrics.metric_label("auroc") == "AUROC"
    with pytest.raises(ValueError, match="metric must be one of"):
        metrics.metric_label("f2")


def test_track_metrics_are_entries_of_the_one_registry():
    """The tracks' metrics live in the registry beside the main ones; METRICS stays the main track's."""
    assert [m.key for m in metrics.track_metrics("success_only")] == [
        "fs_recall",
        "auroc",
        "false_alarm_rate",
    ]
    assert [m.key for m in metrics.track_metrics("early_detection")] == [
        "auroc",
        "fs_recall_at_10_false_alarm",
    ]
    assert metrics.track_metrics("main") == metrics.METRICS and "false_alarm_rate" not in metrics.METRIC_KEYS
    assert metrics.metric_label("false_alarm_rate") == "False-alarm rate"
    with pytest.raises(ValueError, match="track must be one of"):
        metrics.track_metrics("nightly")
    with pytest.raises(ValueError, match="tracks must be a non-empty subset"):
        metrics.Metric("x", "X", metrics.accuracy, "label", tracks=("nightly",))


def test_false_alarm_rate_hand_checked_and_bootstrapped():
    """FP / (FP + TN) on the five-episode example (one of two true successes flagged); its vectorized
    bootstrap equals the plain one."""
    assert metrics.false_alarm_rate(Y, S) == pytest.approx(1 / 2)
    assert metrics.false_alarm_rate(Y, S) == pytest.approx(1 - metrics.true_success_recall(Y, S))
    assert math.isnan(metrics.false_alarm_rate([1, 1], [0.9, 0.1]))
    rng = np.random.default_rng(4)
    y, s = rng.integers(0, 2, 50), rng.random(50)
    fast = metrics.bootstrap_ci(metrics.false_alarm_rate, y, s, n_resamples=200)
    slow = metrics.bootstrap_ci(lambda a, b: metrics.false_alarm_rate(a, b), y, s, n_resamples=200)
    np.testing.assert_allclose(fast, slow)
