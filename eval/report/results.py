"""The eval's ``results.json``, read into frozen dataclasses: the one reader of the report and the card.

:func:`silentfail.eval.evaluate.evaluate` writes one results dict (and ``results.json``, NaN written as
null). Its parts, as the report (:mod:`.markdown`, :mod:`.measurement`) and the dataset card read them:

==========================  ===============================================================================
key                         part
==========================  ===============================================================================
``config``                  the run, :class:`silentfail.eval.config.EvalConfig`
``noise_levels``            :class:`NoiseLevelInfo`, the sensor-noise ladder in the run's order
``detectors``               detector names: the built-in ones, then the plug-ins of ``config.detectors``
``datasets``                :class:`DatasetResult`: composition, diagnostics, outcomes, controls, measurement,
                            curation
``per_task``                :class:`TaskEntry`: one (dataset, detector, noise level) with :class:`Aggregated`
``tolerance_sensitivity``   :class:`SensitivityEntry`: the same at each tolerance scale
``across_seeds``            :class:`SeedSummary`: mean and spread over datasets of one task
``notes``, ``timing_s``     the run's notes, and :class:`Timing`
==========================  ===============================================================================

Every field name is the file's key; a metric ``{"point", "ci_low", "ci_high"}`` is an :class:`Interval`.
A number that can be undefined is ``float | None``: None where the file has null, and where an in-memory
dict has NaN, so both read alike. :func:`read_results` and :meth:`Results.from_dict` check every key and
type, and raise ``ValueError`` (``FileNotFoundError`` for a missing file) in one line that names the
file and the key: ``… is not an eval results.json: per_task[3].aggregated lacks the key 'auroc'``.
:meth:`Results.to_dict` gives the file's dict back.

The generic reading and writing of every part is :mod:`.parts`; the parts that describe a dataset's own
episodes (composition, diagnostics, outcomes, examples) are :mod:`.dataset_profile`.
"""

from __future__ import annotations

import json
import types
import typing
from dataclasses import dataclass
from pathlib import Path

from ..config import EvalConfig
from ..measure.metrics import METRIC_KEYS
from .dataset_profile import Composition, Diagnostics, Example, Outcomes
from .parts import Part, ShapeError, absent_field, dump_value, key_path, parse_value


@dataclass(frozen=True)
class Interval(Part):
    """A point estimate with its bootstrap interval; None where undefined."""

    point: float | None
    ci_low: float | None
    ci_high: float | None


@dataclass(frozen=True)
class Aggregated(Part):
    """Every metric of the registry (:data:`silentfail.eval.measure.metrics.METRIC_KEYS`) on one test split.

    In the file the metrics sit beside ``n_test`` and ``n_false_success``; ``aggregated[key]`` reads one.
    """

    n_test: int  # test episodes
    n_false_success: int  # false successes among them
    metrics: types.MappingProxyType  # metric key -> Interval, every key of METRIC_KEYS

    def __getitem__(self, key: str) -> Interval:
        """The metric ``key`` (a key of the registry)."""
        return self.metrics[key]

    @classmethod
    def _read(cls, value, where: str):
        if not isinstance(value, typing.Mapping):
            raise ShapeError(f"{where} must be a mapping, got {type(value).__name__}")
        for key in ("n_test", "n_false_success", *METRIC_KEYS):
            if key not in value:
                raise ShapeError(f"{where} lacks the key {key!r}")
        counts = {k: parse_value(int, value[k], key_path(where, k)) for k in ("n_test", "n_false_success")}
        metrics = {k: Interval._read(v, key_path(where, k)) for k, v in value.items() if k not in counts}
        return cls(**counts, metrics=types.MappingProxyType(metrics))

    def to_dict(self) -> dict:
        """The file's flat dict: the counts, then each metric's interval."""
        return {"n_test": self.n_test, "n_false_success": self.n_false_success, **dump_value(self.metrics)}


@dataclass(frozen=True)
class NoiseLevelInfo(Part):
    """One rung of the sensor-noise ladder (:mod:`silentfail.eval.measure.noise`)."""

    name: str  # "clean", "fd", "quantized", "dynamixel" or a velocity sigma such as "0.03"
    sigma_rad_s: float | None  # added velocity noise (rad/s); None for the stored values
    description: str


@dataclass(frozen=True)
class EpisodeScore(Part):
    """A test episode's false-success score."""

    episode_index: int
    score: float


@dataclass(frozen=True)
class TaskEntry(Part):
    """One detector on one dataset's test split at one noise level."""

    dataset: str  # the dataset's report name (DatasetResult.name)
    task: str
    slip: bool
    seed: int  # the dataset's build seed
    detector: str
    noise: str  # NoiseLevelInfo.name
    fit_score_s: float  # wall time of fit and scoring (s)
    aggregated: Aggregated
    per_episode: tuple[EpisodeScore, ...]


@dataclass(frozen=True)
class SensitivityEntry(Part):
    """A detector refit and scored on labels re-derived with every tolerance scaled."""

    dataset: str
    task: str
    slip: bool
    seed: int
    detector: str
    noise: str  # the first noise level
    scale: float  # factor on every gt_criteria tolerance
    n_changed: int  # kept episodes whose label differs from the recorded gt_success
    false_success_rate: float | None  # over all kept episodes, with the re-derived labels
    aggregated: Aggregated


@dataclass(frozen=True)
class Spread(Part):
    """Mean, sample SD, min and max of some values (NaN ones left out); None where too few."""

    mean: float | None
    std: float | None
    min: float | None
    max: float | None
    n: int  # values counted


@dataclass(frozen=True)
class SeedSummary(Part):
    """A metric's spread over datasets of one task built with different seeds."""

    task: str
    slip: bool
    detector: str
    noise: str
    datasets: tuple[str, ...]
    metrics: dict[str, Spread]  # metric key -> spread of its point estimates


@dataclass(frozen=True)
class Controls(Part):
    """The chance-level controls: shuffled labels and the leak audit's train-CV AUROC."""

    shuffled_labels: Aggregated
    leak_audit_train_cv_auroc: float | None
    noise: str


@dataclass(frozen=True)
class PairedDifference(Part):
    """A metric's difference a - b on the same resampled test episodes."""

    dataset: str
    noise: str
    comparison: str
    a: str
    b: str
    metric: str
    point: float | None
    ci_low: float | None
    ci_high: float | None
    separated: bool  # the interval excludes zero


@dataclass(frozen=True)
class SeedSpreadRow(Part):
    """A detector's metric over model seeds."""

    dataset: str
    noise: str
    detector: str
    metric: str
    seeds: tuple[int, ...]
    seed_used: bool  # False: the fit draws on no seed, so only the first was fit
    values: tuple[float | None, ...]
    spread: Spread
    test_ci: Interval | None  # the first seed's test-set interval


@dataclass(frozen=True)
class StudySize(Part):
    """Test episodes one dataset seed needs to separate an FS-recall difference."""

    dataset: str
    noise: str
    comparison: str
    a: str
    b: str
    difference: float | None
    per_episode_sd: float | None
    n_test_now: int
    n_test_needed: float | None  # None: never (no difference)


@dataclass(frozen=True)
class WindowDefinition(Part):
    """One reading of a Table III window feature."""

    definition: str
    window: str
    mean_true: float | None
    mean_false: float | None
    abs_gap: float | None
    d: float | None


@dataclass(frozen=True)
class Measurement(Part):
    """A dataset's measurement sections (:func:`silentfail.eval.measure.compare.measure_dataset`)."""

    paired_differences: tuple[PairedDifference, ...]
    model_seed_spread: tuple[SeedSpreadRow, ...]
    seed_study_sizes: tuple[StudySize, ...]
    window_definitions: tuple[WindowDefinition, ...]


@dataclass(frozen=True)
class ReliabilityBin(Part):
    """One equal-width score bin."""

    lo: float
    hi: float
    n: int
    mean_score: float | None
    fs_rate: float | None


@dataclass(frozen=True)
class Reliability(Part):
    """Calibration of a detector's scores."""

    ece: float | None  # expected calibration error
    brier: float | None
    bins: tuple[ReliabilityBin, ...]


@dataclass(frozen=True)
class OperatingPoint(Part):
    """What a cut on the curation scores drops: by ``drop_fraction`` or above ``threshold``."""

    n_dropped: int
    false_removed: int
    true_lost: int
    fs_rate_before: Interval
    fs_rate_after: Interval
    false_removed_share: Interval
    true_lost_share: Interval
    drop_fraction: float | None = absent_field()  # share of episodes dropped, highest scores first
    threshold: float | None = absent_field()  # drop where the score exceeds it (the default cut)


@dataclass(frozen=True)
class CurationScores(Part):
    """Every episode's out-of-fold calibrated score, as columns."""

    episode_index: tuple[int, ...]
    score: tuple[float, ...]
    fold: tuple[int, ...]


@dataclass(frozen=True)
class CurationDetector(Part):
    """One detector's curation scores, their reliability and the cuts on them."""

    detector: str
    auroc: float | None
    reliability: Reliability  # of the calibrated scores
    reliability_raw: Reliability  # of the uncalibrated out-of-fold scores
    operating_points: tuple[OperatingPoint, ...]
    per_episode: CurationScores


@dataclass(frozen=True)
class Curation(Part):
    """Out-of-fold calibrated scores for every episode (:mod:`silentfail.eval.curation`)."""

    n_folds: int
    inner_folds: int
    n_calibrators: int
    calibration: str
    default_threshold: float
    drop_fractions: tuple[float, ...]
    n_episodes: int
    n_false_success: int
    detectors: tuple[CurationDetector, ...]
    seconds: float


@dataclass(frozen=True)
class DatasetResult(Part):
    """One dataset of the run."""

    name: str  # report name: the task, with _slip and _seedS where needed
    root: str
    task: str
    seed: int  # build seed
    slip: bool
    n_episodes: int
    n_train: int
    n_test: int
    composition: Composition
    diagnostics: dict[str, Diagnostics]  # noise level -> diagnostics
    outcomes: Outcomes | None  # None for a build without gt_criteria
    examples: tuple[Example, ...]
    controls: Controls
    measurement: Measurement | None = absent_field()
    curation: Curation | None = absent_field()  # absent when the run skipped the curation scores


@dataclass(frozen=True)
class Timing(Part):
    """Wall times of the run (s)."""

    load: float
    curation: float
    total_before_writing: float
    total: float | None = absent_field()  # known only after writing, so never in the file


@dataclass(frozen=True)
class Results(Part):
    """An eval run: what :func:`silentfail.eval.evaluate.evaluate` returns and writes as results.json."""

    config: EvalConfig
    noise_levels: tuple[NoiseLevelInfo, ...]
    detectors: tuple[str, ...]
    datasets: tuple[DatasetResult, ...]
    per_task: tuple[TaskEntry, ...]
    tolerance_sensitivity: tuple[SensitivityEntry, ...]
    notes: tuple[str, ...]
    across_seeds: tuple[SeedSummary, ...]
    timing_s: Timing

    @property
    def first_level(self) -> str:
        """The first noise level's name: the main tables' level."""
        return self.noise_levels[0].name

    @property
    def level_names(self) -> list[str]:
        """Every noise level's name, in the run's order."""
        return [lv.name for lv in self.noise_levels]

    @property
    def plugins(self) -> dict[str, str]:
        """The plug-in detectors (``config.detectors``) by name: name -> ``path/to/file.py:Class``.

        They follow the built-in ones in ``detectors``, in ``config.detectors``' order.
        """
        specs = self.config.detectors
        return dict(zip(self.detectors[len(self.detectors) - len(specs) :], specs, strict=True))

    def entries(self, noise: str | None = None, slip: bool | None = None) -> list[TaskEntry]:
        """The ``per_task`` entries at one noise level (every level when None), of slip builds or not."""
        return [
            e
            for e in self.per_task
            if (noise is None or e.noise == noise) and (slip is None or e.slip == slip)
        ]

    @classmethod
    def from_dict(cls, d: typing.Mapping, source: str = "results") -> Results:
        """Read and check a results dict: the JSON one, or the one evaluate returns (NaN read as None).

        Args:
            d: The dict.
            source: What it came from, for the message (the file's path).

        Raises:
            ValueError: In one line naming ``source`` and the first missing or malformed key.
        """
        try:
            results = cls._read(d, "")
            if not results.noise_levels:
                raise ShapeError("noise_levels must name at least one level, got []")
            if len(results.detectors) < len(results.config.detectors):
                raise ShapeError(
                    f"detectors must end with the {len(results.config.detectors)} plug-ins of "
                    f"config.detectors, got {list(results.detectors)!r}"
                )
        except ShapeError as err:
            raise ValueError(f"{source} is not an eval results.json: {err}") from None
        return results


def read_results(path: str | Path) -> Results:
    """Read an eval ``results.json``.

    Raises:
        FileNotFoundError: If there is no such file.
        ValueError: If it is not JSON or not an eval results.json; one line naming the file and the key.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: an eval results.json (silentfail eval writes one)")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON: {err}") from None
    return Results.from_dict(d, str(path))
