"""``silentfail tracks``: the two extra tracks' baselines on each dataset, scored and tabled.

For each dataset (one per regime), the harness runs the success-only baselines
(:mod:`.success_only`) and the early-detection baselines (:mod:`.early_detection`), writes each as a
track submission (a predictions file and its protocol), scores it with the leaderboard's own scorer
against the dataset's test split (:func:`silentfail.eval.leaderboard.tracks.scoring.score_track_submission`),
and renders the tracks' tables from those results (:mod:`silentfail.eval.leaderboard.tracks.table`),
with where each regime's failure is decided (:mod:`silentfail.eval.data.decision`). Outputs under
``OUT``:

==============================  =====================================================================
``tracks.md``                   both tracks' tables per regime, with intervals and rank groups
``tracks.json``                 the run: config, per dataset its calibration set and decision step,
                                the result files, timings
``entries/*.json``              one scored result per (baseline, regime, track): what ``silentfail
                                leaderboard --results OUT/entries`` re-scores and ranks
``predictions/*.csv``           the submissions, in the tracks' formats
``protocols/*.json``            their protocols
``calibration/<task>.csv``      each regime's calibration set (the held-out true successes)
==============================  =====================================================================
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

from ..config import _DETECTOR_SPEC
from ..data.decision import decision_of
from ..data.load import load_tasks
from ..detectors import load_detector
from ..detectors.oneclass import (
    ONE_CLASS_DETECTORS,
    GaussianForceDetector,
    GaussianProprioDetector,
    check_one_class,
)
from ..fitting import FitPool, make_detector, shared_pool
from ..leaderboard.main_track.scoring import ScoreConfig, load_test_split
from ..leaderboard.tracks.protocol import (
    EARLY,
    SUCCESS_ONLY,
    SUCCESS_ONLY_TRAINING,
    Protocol,
    load_calibration,
)
from ..leaderboard.tracks.scoring import score_track_submission
from ..leaderboard.tracks.table import rank_tracks, render_tracks
from ..measure.metrics import CONFIDENCE, N_RESAMPLES
from .early_detection import EARLY_DETECTORS, LEARNED_EARLY_DETECTORS, run_early
from .success_only import run_success_only

logger = logging.getLogger(__name__)

# The success-only baselines without the learned one (``learned=False``): the Gaussian densities.
FEATURE_ONE_CLASS_DETECTORS = (GaussianProprioDetector, GaussianForceDetector)


@dataclass(frozen=True)
class TracksConfig:
    """One run of the tracks' baselines.

    Attributes:
        roots: Dataset roots (or Hub repo ids), one per regime (task).
        out: Output directory.
        one_class: Extra success-only detectors, ``"path/to/file.py:ClassName"`` (``fit(episodes)``,
            ``score_samples(episodes)``).
        detectors: Extra early-detection detectors, ``"path/to/file.py:ClassName"`` (the main track's
            API), fit and scored at every prefix.
        learned: Run the learned baselines too (the sequence autoencoder and the temporal convolution,
            torch on the CPU; about a minute a regime on two cores).
        seed: ``random_state`` of the detectors.
        n_bootstrap: Bootstrap resamples per interval.
        confidence: Interval confidence level, in (0, 1).
        overwrite: Replace the outputs of an earlier run in ``out``.
    """

    roots: tuple[str, ...]
    out: str
    one_class: tuple[str, ...] = ()
    detectors: tuple[str, ...] = ()
    learned: bool = True
    seed: int = 42
    n_bootstrap: int = N_RESAMPLES
    confidence: float = CONFIDENCE
    overwrite: bool = False

    def __post_init__(self):
        """Validate every field; normalize sequences to tuples."""
        for name in ("roots", "one_class", "detectors"):
            value = getattr(self, name)
            if isinstance(value, str):
                raise ValueError(f"{name} must be a sequence of strings, got {value!r}")
            object.__setattr__(self, name, tuple(str(v) for v in value))
        if (
            not self.roots
            or any(not r.strip() for r in self.roots)
            or len(set(self.roots)) != len(self.roots)
        ):
            raise ValueError(f"roots must be one or more distinct non-empty paths, got {self.roots!r}")
        if not str(self.out).strip():
            raise ValueError(f"out must be a directory path, got {self.out!r}")
        for spec in (*self.one_class, *self.detectors):
            if not _DETECTOR_SPEC.match(spec):
                raise ValueError(f"detectors must be 'path/to/file.py:ClassName', got {spec!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if (
            not isinstance(self.n_bootstrap, int)
            or isinstance(self.n_bootstrap, bool)
            or self.n_bootstrap < 100
        ):
            raise ValueError(f"n_bootstrap must be an integer >= 100, got {self.n_bootstrap!r}")
        if not 0 < self.confidence < 1:
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence!r}")

    def to_dict(self) -> dict:
        """JSON-ready dict of every field."""
        d = dataclasses.asdict(self)
        for name in ("roots", "one_class", "detectors"):
            d[name] = list(d[name])
        return d


def _classes(cfg: TracksConfig) -> tuple[list, list]:
    one_class = list(ONE_CLASS_DETECTORS if cfg.learned else FEATURE_ONE_CLASS_DETECTORS)
    early = list(EARLY_DETECTORS) + (list(LEARNED_EARLY_DETECTORS) if cfg.learned else [])
    return one_class + [load_detector(s) for s in cfg.one_class], early + [
        load_detector(s) for s in cfg.detectors
    ]


def _submit(out: Path, data, track: str, run: dict, cfg: TracksConfig) -> dict:
    """Write one baseline's predictions and protocol, and score them with the leaderboard's scorer."""
    stem = f"{run['detector']}_{data.task}_{track}"
    predictions = out / "predictions" / f"{stem}.csv"
    protocol = out / "protocols" / f"{stem}.json"
    result = out / "entries" / f"{stem}.json"
    for path in (predictions, protocol, result):
        path.parent.mkdir(parents=True, exist_ok=True)
        if cfg.overwrite:
            path.unlink(missing_ok=True)
    run["predictions"].assign(task=data.task).to_csv(predictions, index=False, float_format="%.17g")
    # The harness's own detectors are fit as the protocol says; the declaration is true by construction.
    training = SUCCESS_ONLY_TRAINING if track == SUCCESS_ONLY else "train"
    described = Protocol(track, training, f"silentfail tracks baseline {run['detector']}, seed {cfg.seed}")
    protocol.write_text(json.dumps(described.to_dict(), indent=1) + "\n")
    return score_track_submission(
        ScoreConfig(
            root=data.root,
            predictions=str(predictions),
            out=str(result),
            name=f"baseline-{run['detector'].replace('_', '-')}",
            n_resamples=cfg.n_bootstrap,
            confidence=cfg.confidence,
            random_state=cfg.seed,
            protocol=str(protocol),
        )
    )


def run_tracks(cfg: TracksConfig, fits: FitPool | None = None) -> dict:
    """Run, score and table both tracks' baselines on every dataset (module docstring).

    Args:
        cfg: The run.
        fits: Where the early-detection fits run; None for the process's shared pool.

    Returns:
        The run's record (also written to ``OUT/tracks.json``), with ``markdown`` the tables' text.

    Raises:
        FileExistsError: If ``OUT`` holds an earlier run and ``cfg.overwrite`` is False.
        FileNotFoundError: If a dataset or detector file is missing.
        ValueError: If two datasets are of one task, a dataset is unusable, or a one-class detector asks
            for labels (before anything is fit).
    """
    start = time.perf_counter()
    out = Path(cfg.out).expanduser()
    if (out / "tracks.json").exists() and not cfg.overwrite:
        raise FileExistsError(f"out {str(out)!r} already holds tracks.json; pass overwrite to replace it")
    one_class, early = _classes(cfg)
    for cls in one_class:  # a detector that asks for labels is refused before anything is read or written
        check_one_class(make_detector(cls, cfg.seed))
    fits = fits or shared_pool().start()  # the workers import scikit-learn while the datasets load
    datasets = load_tasks(cfg.roots)
    tasks = [d.task for d in datasets]
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"roots must be of distinct tasks (one table per regime), got tasks {tasks!r}")
    record = {"config": cfg.to_dict(), "datasets": [], "entries": []}
    results, decisions = [], {}
    for data in datasets:
        dataset_start = time.perf_counter()
        calibration = load_calibration(data.root)
        (out / "calibration").mkdir(parents=True, exist_ok=True)
        listed = "\n".join(["episode_index", *map(str, calibration.episode_index.tolist())]) + "\n"
        (out / "calibration" / f"{data.task}.csv").write_text(listed)
        success = run_success_only(data, one_class, cfg.seed)
        prefixed = run_early(data, early, cfg.seed, fits)
        for track, runs in ((SUCCESS_ONLY, success), (EARLY, prefixed)):
            for run in runs:
                results.append(_submit(out, data, track, run, cfg))
                record["entries"].append(str(out / "entries" / f"{run['detector']}_{data.task}_{track}.json"))
        decisions[data.task] = decision_of(data)
        record["datasets"].append(
            {
                "task": data.task,
                "root": data.root,
                "n_train": len(data.train),
                "n_test": len(data.test),
                "decision": decisions[data.task],
                "calibration": {
                    "n_episodes": len(calibration.episode_index),
                    "n_train_true": calibration.n_train_true,
                    "fingerprint": calibration.fingerprint,
                    "n_fit": success[0]["n_fit"] if success else None,
                },
                "fit_seconds": {
                    f"{track}/{r['detector']}": r["seconds"]
                    for track, runs in ((SUCCESS_ONLY, success), (EARLY, prefixed))
                    for r in runs
                },
                "seconds": time.perf_counter() - dataset_start,
            }
        )
    truths = {data.task: load_test_split(data.root) for data in datasets}  # the labels the tables rank on
    markdown = render_tracks(rank_tracks(results, truths), decisions)
    (out / "tracks.md").write_text(markdown)
    record["seconds"] = time.perf_counter() - start
    (out / "tracks.json").write_text(json.dumps(record, indent=1) + "\n")
    return {**record, "markdown": markdown}
