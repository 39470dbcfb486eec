"""Early-detection numbers on constructed scores: AUROC per prefix, the earliest prefix, the area."""

import math

import numpy as np
import pytest

from silentfail.eval.measure import early, metrics

PREFIXES = early.prefix_lengths()
# Four false successes, then six true ones.
Y = np.array([1, 1, 1, 1, 0, 0, 0, 0, 0, 0])


def _constructed() -> np.ndarray:
    """(10, 8) scores whose AUROC is 0.5, 0.5, 0.75, 1, 1, 1, 1, 1 at the eight prefixes."""
    scores = np.zeros((Y.size, len(PREFIXES)))  # prefixes 50 and 100: all tied, AUROC 0.5
    # Prefix 150: every false success (2) outscores four true successes (1) and is outscored by two (3):
    # 16 of the 4 x 6 pairs ordered right, AUROC 2/3.
    scores[:, 2] = [2, 2, 2, 2, 3, 3, 1, 1, 1, 1]
    scores[:, 3:] = Y[:, None] + 0.01 * np.arange(Y.size)[:, None]  # perfect from prefix 200 on
    return scores


def test_prefixes_are_every_50_frames():
    """Eight prefixes of the 400-frame episode: 50, 100, ..., 400."""
    assert PREFIXES == (50, 100, 150, 200, 250, 300, 350, 400)
    with pytest.raises(ValueError, match="step must be a positive divisor of 400"):
        early.prefix_lengths(step=30)


def test_constructed_submission_gives_known_aurocs_per_prefix():
    """AUROC per prefix, the earliest prefix with recall 0.8 at 10 % false alarms, and the area."""
    scores = _constructed()
    summary = early.summarize(Y, scores, PREFIXES, n_resamples=300)
    aurocs = [row["auroc"]["point"] for row in summary["per_prefix"]]
    np.testing.assert_allclose(aurocs, [0.5, 0.5, 2 / 3, 1, 1, 1, 1, 1])
    # At 150 the best threshold within one false alarm in six (0 allowed: 0.1 x 6 < 1) flags nothing.
    recalls = [row["fs_recall_at_10_false_alarm"]["point"] for row in summary["per_prefix"]]
    np.testing.assert_allclose(recalls, [0, 0, 0, 1, 1, 1, 1, 1])
    assert summary["earliest_prefix"]["point"] == 200
    # Trapezoids over 50..400: (0.5 + 0.5)/2 + (0.5 + 2/3)/2 + (2/3 + 1)/2 + 4 x 1, times 50, over 350.
    area = (0.5 + (0.5 + 2 / 3) / 2 + (2 / 3 + 1) / 2 + 4) * 50 / 350
    assert summary["auroc_area"]["point"] == pytest.approx(area)
    for key in ("auroc_area", "earliest_prefix"):
        assert summary[key]["ci_low"] <= summary[key]["point"] <= summary[key]["ci_high"]
    assert summary["auroc_final"]["point"] == 1.0


def test_earliest_prefix_not_reached_is_infinite():
    """A detector at chance throughout never reaches the recall: its earliest prefix is inf, its area 0.5."""
    summary = early.summarize(Y, np.zeros((Y.size, len(PREFIXES))), PREFIXES, n_resamples=200)
    assert summary["earliest_prefix"]["point"] == math.inf
    assert summary["auroc_area"]["point"] == pytest.approx(0.5)
    assert early.earliest_prefix([[0.5, 0.79, 0.8]], (50, 100, 150)).tolist() == [150.0]
    assert math.isnan(float(early.earliest_prefix([0.9, np.nan], (50, 100))))


def test_recall_at_false_alarm_matches_the_roc_curve():
    """The registry's recall at a false-alarm rate is the ROC curve's best TPR with FPR <= the rate."""
    from sklearn.metrics import roc_curve

    rng = np.random.default_rng(3)
    for _ in range(30):
        y = rng.integers(0, 2, 60)
        y[:2] = [0, 1]
        s = np.round(rng.random(60) + 0.3 * y, 1)  # with ties
        fpr, tpr, _ = roc_curve(y, s)
        assert metrics.recall_at_false_alarm(y, s, 0.1) == pytest.approx(tpr[fpr <= 0.1 + 1e-12].max())
        fast = metrics.bootstrap_ci(metrics.recall_at_false_alarm, y, s, n_resamples=200, false_alarm=0.1)
        slow = metrics.bootstrap_ci(
            lambda a, b: metrics.recall_at_false_alarm(a, b, 0.1), y, s, n_resamples=200
        )
        np.testing.assert_allclose(fast, slow)


def test_paired_area_difference_of_a_submission_with_itself_is_zero():
    """Against itself a submission differs by 0 on every resample; a better one is separated."""
    scores = _constructed()
    counts = metrics.resample_counts(Y.size, 300, 42)
    assert early.paired_area_difference(Y, scores, scores, PREFIXES, counts) == (0.0, 0.0, 0.0)
    chance = np.zeros_like(scores)
    point, low, high = early.paired_area_difference(Y, scores, chance, PREFIXES, counts)
    assert point > 0 and low > 0 and low <= point <= high


def test_scores_of_the_wrong_shape_are_refused():
    """Scores that are not (n_episodes, n_prefixes) are a one-line ValueError naming the shape."""
    with pytest.raises(
        ValueError, match=r"scores must be \(n_episodes, n_prefixes\) = \(10, 8\), got shape \(10, 7\)"
    ):
        early.summarize(Y, np.zeros((10, 7)), PREFIXES)
