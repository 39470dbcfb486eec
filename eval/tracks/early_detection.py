"""The early-detection track's harness: detectors fit and scored on prefixes of the episodes.

At each prefix length ``p`` of :data:`silentfail.eval.leaderboard.tracks.protocol.PREFIXES`, every episode is
cut to its first ``p`` frames (:func:`prefix_episode`), and each detector is fit on the train split's
prefixes with their labels and scores the test split's: a monitor at time ``p`` that was trained on
what monitors at time ``p`` see. A prefix keeps no camera frame (only each episode's final frame is
decoded, and it lies beyond every prefix but the last), so the baselines are the telemetry ones: the
paper's proprioception and force features, and the temporal convolution over the sequence.

Fits run on the evaluation's :class:`~silentfail.eval.fitting.FitPool`; a detector with a
``featurize`` method is handed its feature array, so that the fit can run in a worker process.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pandas as pd

from ..data.load import Episode, TaskData
from ..detectors import (
    LEARNED_DETECTORS,
    Detector,
    ForceDetector,
    ProprioDetector,
    TemporalConvDetector,
    detector_name,
)
from ..detectors.features import feature_blocks
from ..fitting import factory, make_detector, submit_split
from ..leaderboard.tracks.protocol import PREFIXES

logger = logging.getLogger(__name__)

# The telemetry baselines of the track (issue 31: the paper's proprio and force features, and the TCN).
EARLY_DETECTORS = (ProprioDetector, ForceDetector)
LEARNED_EARLY_DETECTORS = (TemporalConvDetector,)
# A prefix's camera frame: none (an empty image, so a vision feature cannot read the episode's end).
_NO_FRAME = np.zeros((0, 0, 3), np.uint8)
_NO_FRAME.flags.writeable = False


def prefix_episode(episode: Episode, n_frames: int) -> Episode:
    """The first ``n_frames`` frames of an episode, without a camera frame.

    Args:
        episode: A whole episode.
        n_frames: Frames to keep, 1 to the episode's length.

    Returns:
        An :class:`~silentfail.eval.data.load.Episode` whose joint arrays are (n_frames, 14) and whose
        ``final_frame`` is an empty (0, 0, 3) image.

    Raises:
        ValueError: If ``n_frames`` is outside 1 .. the episode's length.
    """
    length = episode.state.shape[0]
    if isinstance(n_frames, bool) or not isinstance(n_frames, int) or not 1 <= n_frames <= length:
        raise ValueError(f"n_frames must be an integer in [1, {length}], got {n_frames!r}")
    cut = {k: getattr(episode, k)[:n_frames] for k in ("state", "velocity", "effort", "action")}
    return dataclasses.replace(episode, **cut, final_frame=_NO_FRAME)


def _inputs(detector, episodes: list, blocks: dict):
    """A detector's inputs: shared block features, its own feature array, or the episodes.

    The shared blocks go to a built-in detector; its own ``featurize`` array to a detector whose ``fit``
    takes one (the project's :class:`Detector` subclasses and learned detectors); the episodes to any
    other.
    """
    own = type(detector).featurize is Detector.featurize if isinstance(detector, Detector) else False
    if own and detector.blocks and set(detector.blocks) <= set(blocks):
        return np.hstack([blocks[b] for b in detector.blocks])
    if isinstance(detector, (Detector, *LEARNED_DETECTORS)):
        return detector.featurize(episodes)
    return episodes


def run_early(data: TaskData, classes, seed: int, pool) -> list[dict]:
    """Fit every detector at every prefix and score the test split there.

    Args:
        data: The dataset.
        classes: Detector classes (the main track's API: ``fit(episodes, y)``, ``predict_proba``).
        seed: ``random_state`` of those that take one.
        pool: Where the fits run (a :class:`~silentfail.eval.fitting.FitPool` or ``Inline``).

    Returns:
        Per detector: ``detector``, ``predictions`` (``episode_index``, ``prefix``, ``score`` for every
        test episode and prefix) and ``seconds`` (its fits' total).
    """
    names = [detector_name(make_detector(cls, seed)) for cls in classes]
    jobs = {}
    for prefix in PREFIXES:
        episodes = [prefix_episode(e, prefix) for e in data.episodes]
        blocks = feature_blocks(episodes, ("proprio", "effort"))
        for cls, name in zip(classes, names, strict=True):
            inputs = _inputs(make_detector(cls, seed), episodes, blocks)
            jobs[(name, prefix)] = submit_split(pool, factory(cls, seed), inputs, data)
    test_index = [data.episodes[i].episode_index for i in data.test]
    out = []
    for name in names:
        rows, seconds = [], 0.0
        for prefix in PREFIXES:
            score, spent = jobs[(name, prefix)].result()
            seconds += spent
            rows += [(e, prefix, float(s)) for e, s in zip(test_index, score, strict=True)]
        logger.info("%s: %s fit at %d prefixes in %.1f s", data.root, name, len(PREFIXES), seconds)
        frame = pd.DataFrame(rows, columns=["episode_index", "prefix", "score"])
        out.append({"detector": name, "predictions": frame, "seconds": seconds})
    return out
