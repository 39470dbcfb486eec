"""Split conformal thresholds on constructed scores: the order statistic and the false-alarm rate."""

import math

import numpy as np
import pytest
from scipy.stats import binomtest

from silentfail.eval.measure import conformal, metrics


def test_threshold_is_the_conformal_order_statistic():
    """The threshold is the ceil((n+1)(1-alpha))-th smallest score; too few scores give no threshold."""
    scores = np.array([9.0, 1, 8, 2, 7, 3, 6, 4, 5])  # n = 9, shuffled
    assert conformal.conformal_rank(9, 0.1) == 9  # ceil(10 * 0.9) = 9, exactly an integer
    assert conformal.conformal_threshold(scores, 0.1) == 9.0
    assert conformal.conformal_threshold(scores, 0.2) == 8.0  # ceil(10 * 0.8) = 8
    assert conformal.conformal_threshold(scores, 0.25) == 8.0  # ceil(7.5) = 8
    assert conformal.conformal_rank(99, 0.05) == 95  # (99 + 1) * 0.95 = 95, not 96 from rounding
    assert conformal.conformal_threshold(np.arange(3.0), 0.05) == math.inf  # needs n >= 1/alpha - 1 = 19
    assert conformal.conformal_threshold(np.arange(19.0), 0.05) == 18.0


@pytest.mark.parametrize("alpha", conformal.DEFAULT_ALPHAS)
def test_realized_false_alarm_rate_is_within_its_binomial_interval_of_alpha(alpha):
    """On true successes exchangeable with the calibration set, the realized false-alarm rate's exact
    interval covers alpha, and false successes from a shifted distribution are flagged."""
    rng = np.random.default_rng(31)
    calibration = rng.normal(size=999)
    true, false = rng.normal(size=4000), rng.normal(3.0, 1.0, size=400)
    y = np.r_[np.zeros(true.size, int), np.ones(false.size, int)]
    threshold = conformal.conformal_threshold(calibration, alpha)
    found = conformal.evaluate_threshold(y, np.r_[true, false], threshold, alpha)
    far = found["false_alarm_rate"]
    assert far["n"] == 4000 and far["k"] == int(np.sum(true > threshold))
    assert far["ci_low"] <= alpha <= far["ci_high"] and found["covers_alpha"]
    assert far["point"] == pytest.approx(
        metrics.false_alarm_rate(y, (np.r_[true, false] > threshold).astype(int))
    )
    assert found["fs_recall"]["point"] > 0.8


def test_marginal_false_alarm_rate_over_calibration_draws():
    """Averaged over calibration draws, the false-alarm rate lies between alpha - 1/(n+1) and alpha
    (the split-conformal guarantee), within the Monte Carlo error of 2000 draws."""
    rng = np.random.default_rng(7)
    n, alpha, draws = 39, 0.1, 2000
    rates = []
    for _ in range(draws):
        threshold = conformal.conformal_threshold(rng.normal(size=n), alpha)
        rates.append(np.mean(rng.normal(size=200) > threshold))
    mean, error = float(np.mean(rates)), 3 * float(np.std(rates)) / math.sqrt(draws)
    assert alpha - 1 / (n + 1) - error <= mean <= alpha + error


def test_binomial_interval_is_clopper_pearson():
    """The exact interval equals scipy's Clopper-Pearson one, with the closed ends at k = 0 and k = n."""
    for k, n in ((0, 10), (3, 10), (10, 10), (7, 150)):
        ref = binomtest(k, n).proportion_ci(0.95, method="exact")
        np.testing.assert_allclose(metrics.binomial_interval(k, n), (ref.low, ref.high), atol=1e-12)
    assert metrics.binomial_interval(0, 10)[0] == 0.0 and metrics.binomial_interval(10, 10)[1] == 1.0
    assert all(math.isnan(v) for v in metrics.binomial_interval(0, 0))
    with pytest.raises(ValueError, match="k and n must be counts"):
        metrics.binomial_interval(5, 3)


def test_bad_inputs_are_one_line_errors():
    """An alpha outside (0, 1), empty or non-finite calibration scores are refused, naming the value."""
    with pytest.raises(ValueError, match=r"alpha must be a number in \(0, 1\), got 1.5"):
        conformal.conformal_threshold([1.0, 2.0], 1.5)
    with pytest.raises(ValueError, match="non-empty 1-D"):
        conformal.conformal_threshold([], 0.1)
    with pytest.raises(ValueError, match="finite"):
        conformal.conformal_threshold([1.0, np.inf], 0.1)
    with pytest.raises(ValueError, match="n_calibration must be a positive integer"):
        conformal.conformal_rank(0, 0.1)
