"""The success-only track's harness: one-class detectors fit on true successes, never shown a label.

For one dataset, the train split's true successes are cut into the track's calibration set
(:func:`silentfail.eval.leaderboard.tracks.protocol.calibration_episodes`) and the rest, the fit set. Each
detector is checked first (:func:`silentfail.eval.detectors.oneclass.check_one_class`: one whose
``fit`` asks for labels is refused before anything is fit), then fit on the fit set's episodes alone,
``fit(episodes)`` with no second argument, and scores the calibration set and the test split with
its anomaly score. No false success and no label reaches ``fit``: the episodes it is given are
:class:`~silentfail.eval.data.load.Episode` objects, which hold no label.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import pandas as pd

from ..data.load import TaskData
from ..detectors import detector_name
from ..detectors.features import feature_blocks
from ..detectors.oneclass import GaussianDensityDetector, anomaly_score, check_one_class
from ..fitting import make_detector, take
from ..leaderboard.tracks.protocol import calibration_episodes

logger = logging.getLogger(__name__)


def fit_split(data: TaskData) -> tuple[np.ndarray, np.ndarray]:
    """Positions in ``data.episodes`` of the fit set and of the calibration set.

    Returns:
        ``(fit, calibration)``: the train split's true successes outside the calibration set, and
        those in it, each ascending.

    Raises:
        ValueError: If the train split holds fewer than two true successes.
    """
    train = np.asarray(data.train)
    index = np.array([data.episodes[i].episode_index for i in train])
    true = data.y[train] == 0
    held = set(calibration_episodes(index, true).tolist())
    calibration = np.array([i for i, e in zip(train, index, strict=True) if e in held], dtype=int)
    fit = np.array([i for i, e, t in zip(train, index, true, strict=True) if t and e not in held], dtype=int)
    return fit, calibration


def _inputs(detector, episodes: list, blocks: dict):
    """The shared feature matrix for the built-in Gaussian detectors, else the episodes."""
    builtin = isinstance(detector, GaussianDensityDetector) and (
        type(detector).featurize is GaussianDensityDetector.featurize
    )
    if builtin and detector.blocks and set(detector.blocks) <= set(blocks):
        return np.hstack([blocks[b] for b in detector.blocks])
    return episodes


def run_success_only(data: TaskData, classes, seed: int) -> list[dict]:
    """Fit every one-class detector on the fit set and score the calibration set and the test split.

    Args:
        data: The dataset.
        classes: One-class detector classes, each constructible without arguments.
        seed: ``random_state`` of those that take one.

    Returns:
        Per detector: ``detector`` (its name), ``predictions`` (a frame in the track's submission
        format: ``split``, ``episode_index``, ``score``), ``n_fit`` (episodes it was fit on) and
        ``seconds``.

    Raises:
        ValueError: If a detector asks for labels or lacks ``score_samples`` (before any is fit), or
            the train split has too few true successes.
    """
    detectors = [make_detector(cls, seed) for cls in classes]
    for detector in detectors:
        check_one_class(detector)
    fit, calibration = fit_split(data)
    episodes = list(data.episodes)
    blocks = feature_blocks(episodes, ("proprio", "effort"))
    out = []
    for detector in detectors:
        start = time.perf_counter()
        inputs = _inputs(detector, episodes, blocks)
        detector.fit(take(inputs, fit))  # the episodes alone: no label, no false success
        scores = {
            split: anomaly_score(detector, take(inputs, positions))
            for split, positions in (("calibration", calibration), ("test", np.asarray(data.test)))
        }
        rows = [
            (split, data.episodes[i].episode_index, float(s))
            for split, positions in (("calibration", calibration), ("test", np.asarray(data.test)))
            for i, s in zip(positions, scores[split], strict=True)
        ]
        seconds = time.perf_counter() - start
        logger.info(
            "%s: %s fit on %d true successes in %.1f s", data.root, detector_name(detector), len(fit), seconds
        )
        out.append(
            {
                "detector": detector_name(detector),
                "predictions": pd.DataFrame(rows, columns=["split", "episode_index", "score"]),
                "n_fit": len(fit),
                "seconds": seconds,
            }
        )
    return out
