"""One-class detectors: the scikit-learn outlier contract, learning from successes alone, label refusal."""

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.utils.estimator_checks import parametrize_with_checks

from silentfail.eval import detectors
from silentfail.eval.data.load import Episode
from silentfail.eval.detectors.oneclass import (
    GaussianForceDetector,
    GaussianProprioDetector,
    SequenceAutoencoderDetector,
    anomaly_score,
    asks_for_labels,
    check_one_class,
)
from silentfail.eval.measure import metrics
from tests.eval.test_detectors import synthetic_episodes
from tests.eval.test_features import NAMES


@parametrize_with_checks([GaussianProprioDetector()])
def test_sklearn_estimator_checks(estimator, check):
    """The Gaussian density passes scikit-learn's outlier-detector checks on array input."""
    check(estimator)


@pytest.mark.parametrize("cls", [GaussianProprioDetector, GaussianForceDetector])
def test_gaussian_fit_on_successes_alone_flags_false_successes(cls):
    """Fit on true successes only, the anomaly score ranks the unseen false successes above the true ones."""
    train, y_train = synthetic_episodes(160, seed=1)
    test, y_test = synthetic_episodes(120, seed=2)
    successes = [e for e, label in zip(train, y_train, strict=True) if label == 0]
    detector = cls().fit(successes)
    assert detector.shrinkage_ >= 0 and detector.offset_ < 0
    assert metrics.auroc(y_test, anomaly_score(detector, test)) > 0.9
    features = detector.featurize(successes)
    np.testing.assert_allclose(
        clone(detector).fit(features).score_samples(features), detector.score_samples(successes)
    )


def _sequence(rng, steps=64, spike=False) -> Episode:
    t = np.arange(steps) / 50
    base = np.sin(2 * np.pi * 0.5 * t)[:, None] * np.ones(14) + 0.05 * rng.standard_normal((steps, 14))
    effort = base.copy()
    if spike:
        effort[40:43, 2] += 6.0  # a 60 ms knock on one joint, as a bump leaves in the effort
    z = base.astype(np.float32)
    return Episode(0, z, z, effort.astype(np.float32), z, np.zeros((4, 4, 3), np.uint8), NAMES, 50)


def test_autoencoder_contract_and_a_short_knock():
    """fit returns self with state ending in _, is seeded, and a brief effort spike scores as an anomaly."""
    rng = np.random.default_rng(0)
    train = [_sequence(rng) for _ in range(40)]
    normal, knocked = [_sequence(rng) for _ in range(10)], [_sequence(rng, spike=True) for _ in range(10)]
    detector = SequenceAutoencoderDetector(random_state=0, n_epochs=40, learning_rate=3e-3)
    params = detector.get_params()
    assert detector.fit(train) is detector and clone(detector).get_params() == params
    assert detector.input_shape_ == (42, 16) and detector.n_iter_ == 40 * 2
    score = anomaly_score(detector, normal + knocked)
    assert metrics.auroc(np.r_[np.zeros(10), np.ones(10)].astype(int), score) == 1.0
    again = SequenceAutoencoderDetector(random_state=0, n_epochs=40, learning_rate=3e-3).fit(train)
    np.testing.assert_array_equal(again.score_samples(normal), detector.score_samples(normal))
    assert set(np.unique(detector.predict(knocked))) <= {-1, 1}
    with pytest.raises(ValueError, match="n_epochs must be a positive integer, got 0"):
        SequenceAutoencoderDetector(n_epochs=0).fit(train)


class _NeedsLabels:
    def fit(self, episodes, y):
        return self

    def score_samples(self, episodes):
        return np.zeros(len(episodes))


class _NoLabels:
    def fit(self, episodes):
        return self

    def score_samples(self, episodes):
        return np.zeros(len(episodes))


def test_a_detector_that_asks_for_labels_is_refused():
    """A classifier or a fit(episodes, y) without a default is refused in one line; fit(episodes) passes."""
    assert asks_for_labels(detectors.ProprioDetector()) and asks_for_labels(_NeedsLabels())
    assert not asks_for_labels(_NoLabels()) and not asks_for_labels(GaussianForceDetector())
    for detector in (detectors.ProprioDetector(), _NeedsLabels()):
        with pytest.raises(ValueError, match="asks for labels") as refused:
            check_one_class(detector)
        assert "\n" not in str(refused.value)
    check_one_class(_NoLabels())
    with pytest.raises(ValueError, match="must have fit"):
        check_one_class(object())
