"""False-success detectors: the estimator API, the paper's detectors and the learned baselines.

:mod:`.base` holds the API, :mod:`.paper` the built-in detectors, :mod:`.learned` the torch baselines
(run as ``--detector eval/detectors/learned.py:CLASS``), :mod:`.oneclass` the success-only track's
one-class detectors, fit on true successes alone (docs/tracks.md).
"""

from .base import (
    DEFAULT_MIN_SAMPLES_LEAF,
    SEEDLESS_UP_TO,
    Detector,
    detector_name,
    false_success_score,
    load_detector,
    min_samples_leaf,
    uses_seed,
)
from .learned import LEARNED_DETECTORS, FrameCNNDetector, TemporalConvDetector
from .oneclass import (
    ONE_CLASS_DETECTORS,
    GaussianForceDetector,
    GaussianProprioDetector,
    SequenceAutoencoderDetector,
)
from .paper import (
    BUILTIN_DETECTORS,
    EpisodeIndexDetector,
    ForceDetector,
    FusedDetector,
    ProprioDetector,
    VisionDetector,
)

__all__ = [
    "BUILTIN_DETECTORS",
    "DEFAULT_MIN_SAMPLES_LEAF",
    "SEEDLESS_UP_TO",
    "Detector",
    "EpisodeIndexDetector",
    "ForceDetector",
    "FrameCNNDetector",
    "FusedDetector",
    "GaussianForceDetector",
    "GaussianProprioDetector",
    "LEARNED_DETECTORS",
    "ONE_CLASS_DETECTORS",
    "ProprioDetector",
    "SequenceAutoencoderDetector",
    "TemporalConvDetector",
    "VisionDetector",
    "detector_name",
    "false_success_score",
    "load_detector",
    "min_samples_leaf",
    "uses_seed",
]
