"""False-success detectors as scikit-learn estimators over episodes.

A detector is fit on a list of :class:`..data.load.Episode` (observable channels only) and 0/1 labels,
1 for a false success, and scores episodes with ``predict_proba`` in ``classes_`` order. The built-in
detectors turn episodes into the paper's features and classify them with gradient-boosted trees with
balanced class weights. Every detector also accepts a ready 2-D feature array in place of the
episodes, which is how scikit-learn's estimator checks drive them and how the harness reuses
features it has computed once.

A user detector is any class with ``fit(episodes, labels)`` and ``predict_proba(episodes)``;
subclass :class:`Detector` and override :meth:`Detector.featurize` for the common case.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin

from ..data.load import Episode
from ..measure.metrics import decide
from .features import feature_blocks


def _one_thread():
    """Run the boosted trees on one OpenMP thread.

    With a few hundred episodes the trees are too small to share out: on a busy 2-core machine one
    fit of 350 x 81 features took 3.2 s with OpenMP's default threads and 0.22 s with one.
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="openmp")


def _is_episodes(episodes) -> bool:
    return (
        isinstance(episodes, (list, tuple))
        and len(episodes) > 0
        and all(isinstance(e, Episode) for e in episodes)
    )


# scikit-learn's default leaf size for its histogram gradient boosting.
DEFAULT_MIN_SAMPLES_LEAF = 20


def min_samples_leaf(n_train: int) -> int:
    """The trees' minimum leaf size: scikit-learn's 20, or a tenth of a small training set.

    With fewer than 40 training episodes a leaf size of 20 leaves no split to make and every tree is
    a constant, so small studies (a few dozen episodes per seed) would all score exactly at chance.
    From 200 training episodes on this is scikit-learn's default unchanged.
    """
    return max(2, min(DEFAULT_MIN_SAMPLES_LEAF, n_train // 10))


class BlockFeaturizer:
    """Features from named blocks: :meth:`featurize` joins :attr:`blocks`; a feature array passes through.

    Shared by the classifiers (:class:`Detector`) and the one-class densities
    (:mod:`silentfail.eval.detectors.oneclass`) that work on the paper's feature blocks.

    Attributes:
        blocks: Feature blocks of :func:`silentfail.eval.detectors.features.feature_blocks`, in the order
            :meth:`featurize` joins them.
    """

    blocks: tuple[str, ...] = ()

    def featurize(self, episodes: Sequence[Episode]) -> np.ndarray:
        """Episodes to a feature matrix.

        Args:
            episodes: ``n`` observable episodes.

        Returns:
            (n, n_features) float array; NaN marks a missing value.
        """
        if not self.blocks:
            raise NotImplementedError(f"{type(self).__name__} must define blocks or override featurize")
        found = feature_blocks(episodes, self.blocks)
        return np.hstack([found[b] for b in self.blocks])

    def _features(self, episodes) -> np.ndarray:
        return self.featurize(list(episodes)) if _is_episodes(episodes) else episodes


class Detector(BlockFeaturizer, ClassifierMixin, BaseEstimator):
    """Base detector: features from :meth:`featurize`, then a class-balanced gradient-boosted classifier.

    Args:
        random_state: Seed of the classifier, stored as given and resolved in :meth:`fit`.
        max_iter: Boosting iterations of ``HistGradientBoostingClassifier``.

    Attributes:
        name: Short name used in reports and prediction files.
        blocks: Feature blocks of :func:`silentfail.eval.detectors.features.feature_blocks` that
        :meth:`featurize` joins.
        classes_: Labels seen in :meth:`fit`.
        model_: The fitted classifier (None when ``fit`` saw a single class).
        n_iter_: Boosting iterations run (0 for a single class).
    """

    name = ""

    def __init__(self, random_state=42, max_iter=100):
        self.random_state = random_state
        self.max_iter = max_iter

    def fit(self, episodes, y):
        """Fit on episodes (or a feature array) and labels.

        Args:
            episodes: ``n`` episodes, or an (n, n_features) array.
            y: (n,) labels; 1 marks a false success (scikit-learn requires the name ``y``).

        Returns:
            self.

        Raises:
            ValueError: On inconsistent or non-classification inputs.
        """
        from sklearn.ensemble import HistGradientBoostingClassifier
        from sklearn.utils import check_random_state
        from sklearn.utils.multiclass import check_classification_targets
        from sklearn.utils.validation import validate_data

        features, y = validate_data(self, self._features(episodes), y, ensure_all_finite="allow-nan")
        check_classification_targets(y)
        self.classes_, y_index = np.unique(y, return_inverse=True)
        self.model_ = None
        if len(self.classes_) > 1:
            model = HistGradientBoostingClassifier(
                class_weight="balanced",
                max_iter=self.max_iter,
                min_samples_leaf=min_samples_leaf(len(y_index)),
                random_state=check_random_state(self.random_state),
            )
            with _one_thread():
                self.model_ = model.fit(features, y_index)
        self.n_iter_ = self.model_.n_iter_ if self.model_ is not None else 0
        return self

    def predict_proba(self, episodes) -> np.ndarray:
        """Class probabilities in ``classes_`` order.

        Args:
            episodes: ``n`` episodes, or an (n, n_features) array.

        Returns:
            (n, n_classes) probabilities.
        """
        from sklearn.utils.validation import check_is_fitted, validate_data

        check_is_fitted(self)
        features = validate_data(self, self._features(episodes), reset=False, ensure_all_finite="allow-nan")
        if self.model_ is None:
            return np.ones((features.shape[0], 1))
        with _one_thread():
            return self.model_.predict_proba(features)

    def predict(self, episodes) -> np.ndarray:
        """Predicted labels: the most probable class (with two, by :func:`..measure.metrics.decide`)."""
        proba = self.predict_proba(episodes)
        if proba.shape[1] == 2:
            return self.classes_[decide(proba[:, 1]).astype(int)]
        return self.classes_[np.argmax(proba, axis=1)]

    def __sklearn_tags__(self):
        """Trees take NaN as missing (the vision centroid of an empty mask)."""
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = True
        return tags


# scikit-learn's histogram boosting draws on its seed only for early stopping's validation split
# (``early_stopping="auto"`` turns it on above 10,000 samples), for binning's subsample (above
# 200,000) and for feature subsampling (``max_features`` < 1, never set here).
SEEDLESS_UP_TO = 10_000


def uses_seed(detector, n_train: int) -> bool:
    """Whether refitting ``detector`` on ``n_train`` episodes with another ``random_state`` can change it.

    The built-in trees (:class:`Detector`'s own ``fit``) take no randomness up to
    :data:`SEEDLESS_UP_TO` training episodes; any other detector with a ``random_state`` may.
    """
    if not (hasattr(detector, "get_params") and "random_state" in detector.get_params()):
        return False
    if isinstance(detector, Detector) and type(detector).fit is Detector.fit:
        return n_train > SEEDLESS_UP_TO
    return True


def detector_name(detector) -> str:
    """A detector's report name: its ``name`` attribute, else its class name."""
    return getattr(detector, "name", "") or type(detector).__name__


def false_success_score(detector, episodes) -> np.ndarray:
    """The fitted detector's probability of a false success (label 1) for each episode.

    Args:
        detector: A fitted detector.
        episodes: ``n`` episodes, or the feature array the detector was fit on.

    Returns:
        (n,) scores in [0, 1]; 0 everywhere when the detector never saw a false success.
    """
    proba = np.asarray(detector.predict_proba(episodes), dtype=float)
    classes = [int(c) for c in np.asarray(detector.classes_).ravel()]
    return proba[:, classes.index(1)] if 1 in classes else np.zeros(proba.shape[0])


def load_detector(spec: str) -> type:
    """Import a user's detector class from a Python file.

    Args:
        spec: ``"path/to/file.py:ClassName"``.

    Returns:
        The class (instantiate it with no arguments).

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If ``spec`` is malformed or the class is missing or lacks ``fit``/``predict_proba``.
    """
    path_str, _, class_name = spec.rpartition(":")
    if not path_str.endswith(".py") or not class_name:
        raise ValueError(f"detector must be 'path/to/file.py:ClassName', got {spec!r}")
    path = Path(path_str).expanduser().resolve()
    if not path.is_file():
        raise FileNotFoundError(f"detector file {str(path)!r} does not exist")
    # A unique module name per file, registered so that pickling and dataclasses in it work.
    module_name = f"silentfail_user_{path.stem}_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}"
    module = sys.modules.get(module_name)
    if module is None:
        module_spec = importlib.util.spec_from_file_location(module_name, path)
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[module_name] = module
        try:
            module_spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[module_name]
            raise
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type) or not all(
        callable(getattr(cls, m, None)) for m in ("fit", "predict_proba")
    ):
        raise ValueError(f"{spec!r} must name a class with fit and predict_proba, got {cls!r}")
    return cls
