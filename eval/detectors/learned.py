"""Learned baselines: small networks trained from scratch with torch on the CPU.

Two detectors that learn their own features instead of the paper's hand-built ones:

- :class:`FrameCNNDetector`: a four-layer convolutional network on the final top-camera frame,
  downsampled by block averaging;
- :class:`TemporalConvDetector`: a 1-D convolution over the whole episode's joint state, velocity and
  effort (3 x 14 channels, one step per sample).

Both follow the scikit-learn contract of :class:`silentfail.eval.detectors.base.Detector`: ``__init__`` stores
its arguments, ``fit`` validates, trains and returns self, learned state ends in ``_``, and
``random_state`` seeds the weights' initialization and the minibatch order inside ``fit`` (torch's
global generator is forked, so nothing outside changes). Training is Adam on minibatches, on the
CPU with ``n_threads`` torch threads (one by default). Classes are balanced by weighting the loss,
as the paper's trees balance theirs. Run them through the harness as a plug-in::

    silentfail eval --root datasets/insertion --noise clean \
        --detector eval/detectors/learned.py:FrameCNNDetector --out /tmp/cnn
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Sequence

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin

# Absolute imports: ``--detector eval/detectors/learned.py:CLASS`` loads this file by its path, outside
# the package, where relative imports fail.
from silentfail.eval.data.load import Episode
from silentfail.eval.measure.metrics import decide

# torch's generator and thread count are process-wide: fits run from a thread pool (the curation's
# cross-fitting) would interleave their draws, so every fit and scoring holds this lock.
_TORCH_LOCK = threading.Lock()
# Observable channels of the temporal model, each (T, 14).
SEQUENCE_CHANNELS = ("state", "velocity", "effort")
# The training settings of a torch detector that must be positive integers.
TRAINING_INTEGERS = ("n_epochs", "batch_size", "n_threads")


def _is_episodes(x) -> bool:
    return isinstance(x, (list, tuple)) and len(x) > 0 and all(isinstance(e, Episode) for e in x)


def downsample_frame(frame: np.ndarray, factor: int) -> np.ndarray:
    """Block-average an RGB frame by an integer factor, to [0, 1] floats.

    Args:
        frame: (H, W, 3) uint8 image.
        factor: Block size in pixels; a trailing partial block is dropped.

    Returns:
        (3, H // factor, W // factor) float32, channels first.
    """
    f = np.asarray(frame, dtype=np.float32) / 255.0
    h, w = f.shape[0] // factor, f.shape[1] // factor
    blocks = f[: h * factor, : w * factor].reshape(h, factor, w, factor, 3).mean(axis=(1, 3))
    return np.ascontiguousarray(blocks.transpose(2, 0, 1))


def stack_sequences(episodes: Sequence[Episode], channels: Sequence[str] = SEQUENCE_CHANNELS) -> np.ndarray:
    """Episodes' joint channels, channels first.

    Args:
        episodes: ``n`` episodes of equal length ``T``.
        channels: Episode fields, each (T, 14).

    Returns:
        (n, 14 * len(channels), T) float32.
    """
    return np.stack(
        [np.concatenate([np.asarray(getattr(ep, c), np.float32).T for c in channels]) for ep in episodes]
    )


def check_training_params(estimator, integers: Sequence[str] = TRAINING_INTEGERS) -> None:
    """Validate a torch detector's training settings (in ``fit``, as scikit-learn asks).

    Args:
        estimator: The detector, with ``learning_rate`` and each attribute named in ``integers``.
        integers: The settings that must be positive integers.

    Raises:
        ValueError: If one of ``integers`` is not a positive integer, or ``learning_rate`` is not > 0.
    """
    for key in integers:
        value = getattr(estimator, key)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{key} must be a positive integer, got {value!r}")
    if not estimator.learning_rate > 0:
        raise ValueError(f"learning_rate must be > 0, got {estimator.learning_rate!r}")


@contextlib.contextmanager
def torch_session(n_threads: int, seed: int | None = None):
    """Hold torch's process-wide state for one fit or scoring, and give it back after.

    Takes :data:`_TORCH_LOCK`, runs torch on ``n_threads`` CPU threads and, with a ``seed``, on a forked
    generator seeded with it, so nothing outside the block sees a changed thread count or draw.

    Args:
        n_threads: Torch CPU threads inside the block.
        seed: Seed of torch's generator inside the block (a fit's); None leaves the generator alone.
    """
    import torch

    with _TORCH_LOCK, contextlib.ExitStack() as stack:
        if seed is not None:
            stack.enter_context(torch.random.fork_rng(devices=[]))
        threads = torch.get_num_threads()
        torch.set_num_threads(n_threads)
        try:
            if seed is not None:
                torch.manual_seed(seed)
            yield
        finally:
            torch.set_num_threads(threads)


def train_minibatches(model, optim, loss_of: Callable, n: int, n_epochs: int, batch_size: int, rng) -> int:
    """Train ``model`` for ``n_epochs`` passes over ``n`` samples in shuffled minibatches.

    Args:
        model: The ``torch.nn.Module``; left in eval mode.
        optim: Its optimizer.
        loss_of: ``(index) -> loss``, the loss of a minibatch given its samples' (b,) int64 tensor index.
        n: Training samples.
        n_epochs: Passes over them.
        batch_size: Samples per optimizer step.
        rng: The fit's ``numpy.random.RandomState``, which draws each pass's order.

    Returns:
        The optimizer steps taken.
    """
    import torch

    steps = 0
    model.train()
    for _ in range(n_epochs):
        order = torch.from_numpy(rng.permutation(n))
        for start in range(0, n, batch_size):
            optim.zero_grad()
            loss = loss_of(order[start : start + batch_size])
            loss.backward()
            optim.step()
            steps += 1
    model.eval()
    return steps


class _TorchDetector(ClassifierMixin, BaseEstimator):
    """Shared training loop: standardize inputs, train a binary network, score with a sigmoid.

    Subclasses define :meth:`featurize` (episodes to an (n, ...) float array) and :meth:`_network`.
    """

    name = ""

    def featurize(self, episodes: Sequence[Episode]) -> np.ndarray:
        """Episodes to the network's input array."""
        raise NotImplementedError

    def _network(self, input_shape: tuple[int, ...]):
        raise NotImplementedError

    def _inputs(self, x) -> np.ndarray:
        arr = self.featurize(list(x)) if _is_episodes(x) else np.asarray(x, dtype=np.float32)
        if arr.ndim != self._input_ndim or arr.shape[0] == 0:
            raise ValueError(
                f"{type(self).__name__} needs episodes or an array of {self._input_ndim} dimensions, "
                f"got shape {arr.shape!r}"
            )
        if not np.isfinite(arr).all():
            raise ValueError(f"{type(self).__name__} inputs must be finite")
        return arr.astype(np.float32, copy=False)

    def fit(self, episodes, y):
        """Train on episodes (or their input array) and 0/1 labels.

        Args:
            episodes: ``n`` episodes, or the (n, ...) array :meth:`featurize` returns.
            y: (n,) labels; 1 marks a false success.

        Returns:
            self.

        Raises:
            ValueError: On bad parameters, inputs or labels.
        """
        import torch
        from sklearn.utils import check_random_state

        check_training_params(self)
        x = self._inputs(episodes)
        y = np.asarray(y)
        if y.shape != (x.shape[0],):
            raise ValueError(f"y must have shape ({x.shape[0]},), got {y.shape!r}")
        self.classes_, y_index = np.unique(y, return_inverse=True)
        if len(self.classes_) > 2:
            raise ValueError(f"y must hold at most two classes, got {self.classes_!r}")
        axes = self._stat_axes
        self.mean_ = x.mean(axis=axes, keepdims=True)[0]
        self.scale_ = x.std(axis=axes, keepdims=True)[0] + 1e-6
        self.input_shape_ = tuple(x.shape[1:])
        self.model_ = None
        self.n_iter_ = 0
        if len(self.classes_) < 2:
            return self
        rng = check_random_state(self.random_state)
        counts = np.bincount(y_index, minlength=2)
        pos_weight = torch.tensor(counts[0] / counts[1], dtype=torch.float32)
        xt = torch.from_numpy((x - self.mean_) / self.scale_)
        yt = torch.from_numpy(y_index.astype(np.float32))
        with torch_session(self.n_threads, seed=int(rng.randint(2**31 - 1))):
            model = self._network(tuple(x.shape[1:]))
            optim = torch.optim.Adam(model.parameters(), lr=self.learning_rate, weight_decay=1e-4)
            loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=pos_weight)
            self.n_iter_ = train_minibatches(
                model,
                optim,
                lambda idx: loss_fn(model(xt[idx]).squeeze(1), yt[idx]),
                len(yt),
                self.n_epochs,
                self.batch_size,
                rng,
            )
        self.model_ = model
        return self

    def predict_proba(self, episodes) -> np.ndarray:
        """Class probabilities in ``classes_`` order.

        Args:
            episodes: ``n`` episodes, or their input array.

        Returns:
            (n, n_classes) probabilities.
        """
        import torch
        from sklearn.utils.validation import check_is_fitted

        check_is_fitted(self)
        x = self._inputs(episodes)
        if x.shape[1:] != self.input_shape_:
            raise ValueError(f"inputs must have shape (n, *{self.input_shape_!r}), got {x.shape!r}")
        if self.model_ is None:
            return np.ones((x.shape[0], 1))
        with torch_session(self.n_threads), torch.no_grad():
            xt = torch.from_numpy((x - self.mean_) / self.scale_)
            batches = [self.model_(xt[i : i + 256]) for i in range(0, len(xt), 256)]
            p = torch.sigmoid(torch.cat(batches)).squeeze(1).numpy()
        p = p.astype(np.float64)
        return np.stack([1 - p, p], axis=1)

    def predict(self, episodes) -> np.ndarray:
        """Predicted labels: the second class where :func:`silentfail.eval.measure.metrics.decide` says so."""
        proba = self.predict_proba(episodes)
        if proba.shape[1] == 1:
            return np.repeat(self.classes_, proba.shape[0])
        return self.classes_[decide(proba[:, 1]).astype(int)]


class FrameCNNDetector(_TorchDetector):
    """A small CNN on the final top-camera frame, trained from scratch.

    Four 3x3 convolutions (16, 32, 32, 32 channels, each followed by ReLU and 2x2 max pooling), then a
    linear layer on the flattened map, so the network keeps where in the image the object lies (the
    paper's vision baseline reads the object's centroid). Each pixel channel is standardized by the
    training frames' own mean and SD.

    Args:
        random_state: Seed of the initialization and minibatch order.
        downsample: Block size of the frame's average pooling (480x640 by 8 gives 60x80).
        n_epochs: Passes over the training set.
        batch_size: Frames per Adam step.
        learning_rate: Adam's step size.
        n_threads: Torch CPU threads while fitting and scoring.

    Attributes:
        classes_: Labels seen in :meth:`fit`.
        mean_, scale_: (3, h, w) standardization of the input.
        input_shape_: (3, h, w) input shape seen in :meth:`fit`.
        model_: The trained ``torch.nn.Module`` (None when ``fit`` saw one class).
        n_iter_: Optimizer steps taken.
    """

    name = "cnn_frame"
    _input_ndim = 4
    _stat_axes = 0

    def __init__(
        self, random_state=42, downsample=8, n_epochs=30, batch_size=32, learning_rate=1e-3, n_threads=1
    ):
        self.random_state = random_state
        self.downsample = downsample
        self.n_epochs = n_epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.n_threads = n_threads

    def featurize(self, episodes: Sequence[Episode]) -> np.ndarray:
        """(n, 3, H // downsample, W // downsample) final frames in [0, 1]."""
        if not isinstance(self.downsample, int) or isinstance(self.downsample, bool) or self.downsample < 1:
            raise ValueError(f"downsample must be a positive integer, got {self.downsample!r}")
        return np.stack([downsample_frame(ep.final_frame, self.downsample) for ep in episodes])

    def _network(self, input_shape: tuple[int, ...]):
        from torch import nn

        layers, channels, (h, w) = [], input_shape[0], input_shape[1:]
        for out in (16, 32, 32, 32):
            layers += [nn.Conv2d(channels, out, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2)]
            channels, h, w = out, h // 2, w // 2
        if h < 1 or w < 1:
            raise ValueError(f"frames must be at least 16x16 after downsampling, got {input_shape[1:]!r}")
        return nn.Sequential(*layers, nn.Flatten(), nn.Dropout(0.3), nn.Linear(channels * h * w, 1))


class TemporalConvDetector(_TorchDetector):
    """A 1-D convolution over the episode's joint state, velocity and effort.

    Three strided convolutions over time (kernels 7, 5, 5; stride 2; 32 channels, ReLU), then the
    time axis pooled to 8 bins by averaging and a linear layer, so the model can tell the grasp from
    the hold. Each of the 42 channels is standardized by its mean and SD over the training episodes
    and steps.

    Args:
        random_state: Seed of the initialization and minibatch order.
        n_epochs: Passes over the training set.
        batch_size: Episodes per Adam step.
        learning_rate: Adam's step size.
        n_threads: Torch CPU threads while fitting and scoring.

    Attributes:
        classes_: Labels seen in :meth:`fit`.
        mean_, scale_: (42, 1) standardization of each channel.
        input_shape_: (42, T) input shape seen in :meth:`fit`.
        model_: The trained ``torch.nn.Module`` (None when ``fit`` saw one class).
        n_iter_: Optimizer steps taken.
    """

    name = "tcn_proprio"
    _input_ndim = 3
    _stat_axes = (0, 2)

    def __init__(self, random_state=42, n_epochs=60, batch_size=32, learning_rate=1e-3, n_threads=1):
        self.random_state = random_state
        self.n_epochs = n_epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.n_threads = n_threads

    def featurize(self, episodes: Sequence[Episode]) -> np.ndarray:
        """(n, 42, T) state, velocity and effort, channels first."""
        return stack_sequences(episodes)

    def _network(self, input_shape: tuple[int, ...]):
        from torch import nn

        width = 32
        return nn.Sequential(
            nn.Conv1d(input_shape[0], width, 7, stride=2, padding=3),
            nn.ReLU(),
            nn.Conv1d(width, width, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv1d(width, width, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.AdaptiveAvgPool1d(8),
            nn.Flatten(),
            nn.Dropout(0.3),
            nn.Linear(width * 8, 1),
        )


LEARNED_DETECTORS = (FrameCNNDetector, TemporalConvDetector)
