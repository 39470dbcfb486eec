"""One-class detectors: trained on true successes alone, they score how unlike those an episode is.

The success-only track (docs/tracks.md) gives a detector the training split's true successes and
nothing else: no false success, no label. Its detectors are scikit-learn outlier detectors over
episodes: ``fit(episodes)`` (``y`` accepted and ignored, scikit-learn's unsupervised convention),
``score_samples(episodes)`` higher for an episode more like the training successes, and
``decision_function``/``predict`` against the ``contamination`` quantile of the training scores
(+1 inlier, -1 outlier). The harness thresholds ``-score_samples``, the anomaly score
(:func:`anomaly_score`), by split conformal prediction instead of ``predict``
(:mod:`silentfail.eval.measure.conformal`), and refuses a detector whose ``fit`` needs labels
(:func:`check_one_class`).

Two baselines:

- :class:`GaussianProprioDetector` and :class:`GaussianForceDetector`: a Gaussian density on the
  paper's standardized features (the 39 joint-velocity statistics, and the same 39 of effort beside
  them), its covariance shrunk by Ledoit and Wolf's estimator, since a hundred-odd successes do not
  determine 78 x 78 covariances; the score is minus half the squared Mahalanobis distance, the log
  density up to a constant;
- :class:`SequenceAutoencoderDetector`: a small 1-D convolutional autoencoder over the episode's joint
  state, velocity and effort, trained with torch on the CPU to reconstruct the training successes;
  the score is minus the peak reconstruction error over time.

Absolute imports: ``--one-class eval/detectors/oneclass.py:CLASS`` may load this file by its path.
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence

import numpy as np
from sklearn.base import BaseEstimator, OutlierMixin

from silentfail.eval.data.load import Episode
from silentfail.eval.detectors.base import BlockFeaturizer, _is_episodes
from silentfail.eval.detectors.learned import (
    SEQUENCE_CHANNELS,
    TRAINING_INTEGERS,
    check_training_params,
    stack_sequences,
    torch_session,
    train_minibatches,
)

# Added to every feature's and channel's standard deviation, so a constant one standardizes to 0.
_SCALE_FLOOR = 1e-6


def asks_for_labels(detector) -> bool:
    """Whether a detector's ``fit`` needs labels: scikit-learn's target tag, or a required second argument.

    Args:
        detector: An unfitted detector.

    Returns:
        True for a classifier (``target_tags.required``) or any ``fit(episodes, y)`` without a
        default for ``y``.
    """
    from sklearn.utils import get_tags

    try:
        if get_tags(detector).target_tags.required:
            return True
    except (AttributeError, TypeError, ValueError):
        pass  # not a scikit-learn estimator: its signature decides
    try:
        parameters = list(inspect.signature(detector.fit).parameters.values())
    except (TypeError, ValueError):
        return True
    positional = [
        p for p in parameters if p.kind in (inspect.Parameter.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
    ]
    return len(positional) >= 2 and positional[1].default is inspect.Parameter.empty


def check_one_class(detector) -> None:
    """Refuse a detector that cannot run on the success-only track.

    Raises:
        ValueError: If it lacks ``fit`` or ``score_samples``, or its ``fit`` asks for labels
            (:func:`asks_for_labels`): the track trains on true successes only, without labels.
    """
    name = getattr(detector, "name", "") or type(detector).__name__
    # A classifier is refused for the labels it asks for, the clearer reason, before its missing method.
    if callable(getattr(detector, "fit", None)) and asks_for_labels(detector):
        raise ValueError(
            f"one-class detector {name} asks for labels (its fit needs y); the success-only track "
            "trains on true successes alone and gives none"
        )
    if not all(callable(getattr(detector, m, None)) for m in ("fit", "score_samples")):
        raise ValueError(
            f"one-class detector {name} must have fit(episodes) and score_samples(episodes), got "
            f"{type(detector).__name__}"
        )


def anomaly_score(detector, episodes) -> np.ndarray:
    """A fitted one-class detector's anomaly score: ``-score_samples``, higher for a likelier false success.

    Returns:
        (n,) finite floats.

    Raises:
        ValueError: If the detector returns another shape or a non-finite score.
    """
    score = -np.asarray(detector.score_samples(episodes), dtype=np.float64)
    if score.ndim != 1 or not np.isfinite(score).all():
        raise ValueError(f"score_samples must give finite (n,) scores, got shape {score.shape}")
    return score


class _OutlierBase(OutlierMixin, BaseEstimator):
    """``decision_function`` and ``predict`` from ``score_samples`` and the training ``offset_``."""

    name = ""

    def _check_contamination(self) -> None:
        c = self.contamination
        if isinstance(c, bool) or not isinstance(c, int | float) or not 0 < c <= 0.5:
            raise ValueError(f"contamination must be in (0, 0.5], got {c!r}")

    def _set_offset(self, train_scores: np.ndarray) -> None:
        # scikit-learn's outlier convention: a share ``contamination`` of the training set lies below 0.
        self.offset_ = float(np.quantile(train_scores, self.contamination))

    def decision_function(self, episodes) -> np.ndarray:
        """``score_samples`` less ``offset_``: negative for an outlier."""
        return self.score_samples(episodes) - self.offset_

    def predict(self, episodes) -> np.ndarray:
        """+1 for an inlier, -1 for an outlier (scikit-learn's convention)."""
        return np.where(self.decision_function(episodes) < 0, -1, 1)


class GaussianDensityDetector(BlockFeaturizer, _OutlierBase):
    """A Gaussian density with a Ledoit-Wolf covariance on standardized feature blocks.

    Args:
        contamination: Share of the training successes that :meth:`predict` calls outliers (it sets
            ``offset_``; the harness's conformal threshold does not use it).

    Attributes:
        name: Report name.
        blocks: Feature blocks of :func:`~silentfail.eval.detectors.features.feature_blocks`.
        mean_, scale_: (n_features,) standardization fitted on the training successes.
        location_, precision_: Mean and inverse shrunk covariance of the standardized features.
        shrinkage_: Ledoit-Wolf's shrinkage coefficient in [0, 1].
        offset_: The ``contamination`` quantile of the training scores.
    """

    def __init__(self, contamination=0.05):
        self.contamination = contamination

    def fit(self, episodes, y=None):
        """Fit the density on true successes (or their feature matrix); ``y`` is ignored.

        Args:
            episodes: ``n >= 2`` episodes, or an (n, n_features) array.
            y: Ignored (scikit-learn's unsupervised convention); the track never passes one.

        Returns:
            self.

        Raises:
            ValueError: On fewer than two episodes, non-finite features or a bad ``contamination``.
        """
        from sklearn.covariance import LedoitWolf
        from sklearn.utils.validation import validate_data

        self._check_contamination()
        x = validate_data(self, self._features(episodes), ensure_min_samples=2, dtype=np.float64)
        self.mean_ = x.mean(axis=0)
        self.scale_ = x.std(axis=0) + _SCALE_FLOOR
        estimator = LedoitWolf().fit((x - self.mean_) / self.scale_)
        self.location_, self.precision_ = estimator.location_, estimator.precision_
        self.shrinkage_ = float(estimator.shrinkage_)
        self._set_offset(self.score_samples(x))
        return self

    def score_samples(self, episodes) -> np.ndarray:
        """Minus half the squared Mahalanobis distance to the training successes (higher: more typical).

        Returns:
            (n,) scores, the log density up to a constant.
        """
        from sklearn.utils.validation import check_is_fitted, validate_data

        check_is_fitted(self, "precision_")
        x = validate_data(self, self._features(episodes), reset=False, dtype=np.float64)
        z = (x - self.mean_) / self.scale_ - self.location_
        return -0.5 * np.einsum("ij,jk,ik->i", z, self.precision_, z)


class GaussianProprioDetector(GaussianDensityDetector):
    """Gaussian density on the paper's 39 joint-velocity features."""

    name = "gaussian_proprio"
    blocks = ("proprio",)


class GaussianForceDetector(GaussianDensityDetector):
    """Gaussian density on the 39 joint-velocity features and the same 39 statistics of effort."""

    name = "gaussian_force"
    blocks = ("proprio", "effort")


class SequenceAutoencoderDetector(_OutlierBase):
    """A 1-D convolutional autoencoder of the episode's state, velocity and effort.

    The 42 channels are averaged over blocks of ``pool`` steps (400 frames by 4 give 100), standardized
    by the training successes' mean and SD per channel, and squeezed through two strided convolutions
    (32, then 16 channels, a quarter of the steps) and back through two transposed ones. The anomaly
    score is the peak over time of the channel-averaged squared reconstruction error: a bump lasts
    20 ms, and a mean over the episode would dilute it a hundredfold.

    Args:
        random_state: Seed of the initialization and minibatch order.
        pool: Steps averaged into one input step.
        n_epochs: Passes over the training successes.
        batch_size: Episodes per Adam step.
        learning_rate: Adam's step size.
        n_threads: Torch CPU threads while fitting and scoring.
        contamination: Share of the training successes that :meth:`predict` calls outliers.

    Attributes:
        mean_, scale_: (42, 1) standardization of each channel.
        input_shape_: (42, T // pool) input shape seen in :meth:`fit`.
        model_: The trained ``torch.nn.Module``.
        n_iter_: Optimizer steps taken.
        offset_: The ``contamination`` quantile of the training scores.
    """

    name = "autoencoder_sequence"

    def __init__(
        self,
        random_state=42,
        pool=4,
        n_epochs=150,
        batch_size=32,
        learning_rate=1e-3,
        n_threads=1,
        contamination=0.05,
    ):
        self.random_state = random_state
        self.pool = pool
        self.n_epochs = n_epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.n_threads = n_threads
        self.contamination = contamination

    def featurize(self, episodes: Sequence[Episode]) -> np.ndarray:
        """(n, 42, T // pool) block-averaged state, velocity and effort, channels first."""
        x = stack_sequences(episodes, SEQUENCE_CHANNELS)
        steps = x.shape[2] // self.pool
        return x[:, :, : steps * self.pool].reshape(*x.shape[:2], steps, self.pool).mean(axis=3)

    def _inputs(self, episodes) -> np.ndarray:
        x = self.featurize(list(episodes)) if _is_episodes(episodes) else np.asarray(episodes, np.float32)
        # Two stride-2 layers and their transposes give back the length only for a multiple of 4.
        if x.ndim != 3 or x.shape[0] == 0 or x.shape[2] < 4 or x.shape[2] % 4:
            raise ValueError(
                f"{type(self).__name__} needs episodes or an (n, channels, steps) array with steps a "
                f"multiple of 4, got shape {x.shape!r}"
            )
        if not np.isfinite(x).all():
            raise ValueError(f"{type(self).__name__} inputs must be finite")
        return x.astype(np.float32, copy=False)

    def _network(self, channels: int):
        from torch import nn

        return nn.Sequential(
            nn.Conv1d(channels, 32, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv1d(32, 16, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.ConvTranspose1d(16, 32, 4, stride=2, padding=1),
            nn.ReLU(),
            nn.ConvTranspose1d(32, channels, 4, stride=2, padding=1),
        )

    def fit(self, episodes, y=None):
        """Train to reconstruct true successes (or their input array); ``y`` is ignored.

        Args:
            episodes: ``n >= 2`` episodes, or the array :meth:`featurize` returns.
            y: Ignored; the track never passes one.

        Returns:
            self.

        Raises:
            ValueError: On bad parameters or inputs.
        """
        import torch
        from sklearn.utils import check_random_state

        check_training_params(self, ("pool", *TRAINING_INTEGERS))
        self._check_contamination()
        x = self._inputs(episodes)
        if x.shape[0] < 2:
            raise ValueError(f"fit needs at least 2 episodes, got {x.shape[0]}")
        self.mean_ = x.mean(axis=(0, 2), keepdims=True)[0]
        self.scale_ = x.std(axis=(0, 2), keepdims=True)[0] + _SCALE_FLOOR
        self.input_shape_ = tuple(x.shape[1:])
        self.n_iter_ = 0
        rng = check_random_state(self.random_state)
        xt = torch.from_numpy((x - self.mean_) / self.scale_)
        # torch's generator and thread count are process-wide (eval/detectors/learned.py).
        with torch_session(self.n_threads, seed=int(rng.randint(2**31 - 1))):
            model = self._network(x.shape[1])
            optim = torch.optim.Adam(model.parameters(), lr=self.learning_rate, weight_decay=1e-5)
            self.n_iter_ = train_minibatches(
                model,
                optim,
                lambda idx: torch.mean((model(xt[idx]) - xt[idx]) ** 2),
                len(xt),
                self.n_epochs,
                self.batch_size,
                rng,
            )
        self.model_ = model
        self._set_offset(self.score_samples(x))
        return self

    def score_samples(self, episodes) -> np.ndarray:
        """Minus the peak over time of the channel-averaged squared reconstruction error.

        Returns:
            (n,) scores, higher for an episode the autoencoder reconstructs well.
        """
        import torch
        from sklearn.utils.validation import check_is_fitted

        check_is_fitted(self, "model_")
        x = self._inputs(episodes)
        if x.shape[1:] != self.input_shape_:
            raise ValueError(f"inputs must have shape (n, *{self.input_shape_!r}), got {x.shape!r}")
        with torch_session(self.n_threads), torch.no_grad():
            xt = torch.from_numpy((x - self.mean_) / self.scale_)
            error = torch.cat([((self.model_(b) - b) ** 2).mean(dim=1) for b in torch.split(xt, 256)])
        return -error.max(dim=1).values.numpy().astype(np.float64)


ONE_CLASS_DETECTORS = (GaussianProprioDetector, GaussianForceDetector, SequenceAutoencoderDetector)
