"""The leaderboard's two extra tracks: what each asks of a submission, and the rules they share.

Besides the main track (a detector trained on labelled false successes scores the finished episode:
:mod:`silentfail.eval.leaderboard.main_track.scoring`), two tracks score what practitioners more often
have, on every published regime and on the same test split and scorer (docs/tracks.md):

* **success-only** (:data:`SUCCESS_ONLY`): the detector is trained on the training split's true
  successes alone (``gt_success`` true), without labels and without any false success. Its anomaly
  scores are thresholded by split conformal prediction on *held-out* true successes, the
  **calibration set** (:func:`calibration_episodes`), at each false-alarm rate of :data:`ALPHAS`;
* **early detection** (:data:`EARLY`): a score per test episode at each of :data:`PREFIXES` (every 50
  frames, 50 to 400), each from the frames before that prefix only.

A track submission is a predictions table plus a **protocol**, a small JSON file that declares the
track and the data the detector was trained on (:func:`parse_protocol`)::

    {"format": "silentfail-protocol/1", "track": "success_only",
     "training_data": "train_true_successes", "calibration_held_out": true}
    {"format": "silentfail-protocol/1", "track": "early_detection",
     "training_data": "train", "prefix_only": true}

The scorer refuses a success-only protocol that declares other training data, or calibration
episodes that were not held out; the harness (:mod:`silentfail.eval.tracks`) enforces the same for
the detectors it runs. The calibration set is part of the track, the same for every submission: a
fixed share of the training split's true successes, drawn from a fixed seed, so anyone with the
labelled training data can list it (and ``silentfail tracks`` writes it).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from silentfail import contract

from ...data import schema
from ...measure import conformal, early
from ...measure.metrics import EARLY_TRACK, SUCCESS_ONLY_TRACK

SUCCESS_ONLY, EARLY = SUCCESS_ONLY_TRACK, EARLY_TRACK
TRACK_NAMES = (SUCCESS_ONLY, EARLY)
PROTOCOL_FORMAT = "silentfail-protocol/1"
# Marks a JSON file as a scored track submission; the main leaderboard skips it (its format differs).
TRACK_RESULT_FORMAT = "silentfail-track-score/1"
# The false-alarm rates of the success-only track and the prefixes of the early-detection track.
ALPHAS = conformal.DEFAULT_ALPHAS
PREFIXES = early.prefix_lengths()
# What a success-only detector may be trained on: the train split's true successes, the calibration
# set held out. What an early-detection one may: the labelled train split (either class), or its
# true successes alone.
SUCCESS_ONLY_TRAINING = "train_true_successes"
TRAINING_DATA = {SUCCESS_ONLY: (SUCCESS_ONLY_TRAINING,), EARLY: ("train", SUCCESS_ONLY_TRAINING)}
# The share of the train split's true successes held out as the calibration set, and the seed it is
# drawn with. Two fifths: the one-class fit keeps about 120 successes on a 500-episode dataset, and the
# threshold at alpha = 0.05 becomes the 4th-highest of about 80 calibration scores rather than the 2nd
# of 40, whose false-alarm rate would spread twice as wide from one calibration draw to the next.
CALIBRATION_FRACTION = 0.4
CALIBRATION_SEED = 42
_PROTOCOL_KEYS = {
    SUCCESS_ONLY: ("format", "track", "training_data", "calibration_held_out", "description"),
    EARLY: ("format", "track", "training_data", "prefix_only", "description"),
}


@dataclass(frozen=True)
class Protocol:
    """A track submission's declaration of what its detector was trained on and how it scored.

    Attributes:
        track: :data:`SUCCESS_ONLY` or :data:`EARLY`.
        training_data: One of the track's :data:`TRAINING_DATA`.
        description: Free text (the detector, its settings), shown nowhere but kept in the result.
    """

    track: str
    training_data: str
    description: str = ""

    def to_dict(self) -> dict:
        """The protocol's JSON, with the declaration its track requires."""
        declared = {"calibration_held_out": True} if self.track == SUCCESS_ONLY else {"prefix_only": True}
        out = {"format": PROTOCOL_FORMAT, "track": self.track, "training_data": self.training_data}
        return {**out, **declared, **({"description": self.description} if self.description else {})}


def parse_protocol(content, source: str | Path) -> Protocol:
    """Check a protocol declaration (module docstring).

    Args:
        content: The parsed JSON.
        source: Where it came from, named in messages.

    Returns:
        The protocol.

    Raises:
        ValueError: In one line, if it is not a protocol, names no known track, has an unknown key,
            declares training data the track does not allow, or lacks the track's declaration
            (``calibration_held_out: true`` or ``prefix_only: true``).
    """
    if not isinstance(content, dict) or content.get("format") != PROTOCOL_FORMAT:
        raise ValueError(f"{source} is not a track protocol (format {PROTOCOL_FORMAT!r})")
    track = content.get("track")
    if track not in TRACK_NAMES:
        raise ValueError(f"{source}: track must be one of {', '.join(TRACK_NAMES)}, got {track!r}")
    unknown = sorted(set(content) - set(_PROTOCOL_KEYS[track]))
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {', '.join(unknown)} for the {track} track")
    training = content.get("training_data")
    if training not in TRAINING_DATA[track]:
        allowed = " or ".join(repr(t) for t in TRAINING_DATA[track])
        raise ValueError(f"{source}: training_data must be {allowed} on the {track} track, got {training!r}")
    if track == SUCCESS_ONLY and content.get("calibration_held_out") is not True:
        raise ValueError(
            f"{source}: the success-only track needs calibration_held_out: true (the calibration "
            f"episodes kept out of the fit), got {content.get('calibration_held_out')!r}"
        )
    if track == EARLY and content.get("prefix_only") is not True:
        raise ValueError(
            f"{source}: the early-detection track needs prefix_only: true (each score from the frames "
            f"before its prefix only), got {content.get('prefix_only')!r}"
        )
    description = content.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"{source}: description must be text, got {type(description).__name__}")
    return Protocol(track=track, training_data=training, description=description)


def read_protocol(path: str | Path) -> Protocol:
    """Read and check a protocol file (:func:`parse_protocol`).

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If it is not JSON, or as :func:`parse_protocol`.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"protocol file {path} not found")
    try:
        content = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"protocol file {path} is not valid JSON: {err}") from err
    return parse_protocol(content, path)


def calibration_episodes(train_episode_index, train_gt_success) -> np.ndarray:
    """The success-only track's calibration set: held-out true successes of the train split.

    A share :data:`CALIBRATION_FRACTION` (rounded) of the train split's true successes, taken in
    episode-index order and drawn by a permutation from :data:`CALIBRATION_SEED`; at least one is held
    out and at least one left to fit on.

    Args:
        train_episode_index: (n,) the train split's episode indices.
        train_gt_success: (n,) their ``gt_success``.

    Returns:
        The calibration episodes' indices, ascending.

    Raises:
        ValueError: If the arrays differ in length, or the split has fewer than two true successes.
    """
    index = np.asarray(train_episode_index, dtype=np.int64)
    success = np.asarray(train_gt_success, dtype=bool)
    if index.shape != success.shape or index.ndim != 1:
        raise ValueError(
            f"episode indices and labels must be equal (n,) arrays, got {index.shape}, {success.shape}"
        )
    true = np.sort(index[success])
    if true.size < 2:
        raise ValueError(f"the train split must hold at least 2 true successes, got {true.size}")
    n_held = min(true.size - 1, max(1, round(CALIBRATION_FRACTION * true.size)))
    rng = np.random.default_rng(np.random.SeedSequence([CALIBRATION_SEED]))
    return np.sort(true[rng.permutation(true.size)[:n_held]])


@dataclass(frozen=True)
class CalibrationSet:
    """The success-only track's calibration set of one labelled training dataset.

    Attributes:
        source: The training dataset's root.
        task: Its task.
        episode_index: (n,) the calibration episodes, ascending (:func:`calibration_episodes`).
        n_train_true: True successes in the train split (calibration included).
        fingerprint: sha256 of the task and the calibration episodes, recorded in each result.
    """

    source: Path
    task: str
    episode_index: np.ndarray
    n_train_true: int
    fingerprint: str


def calibration_fingerprint(task: str, episode_index) -> str:
    """sha256 of the task and the calibration episodes' indices (64 hex digits)."""
    content = {"task": str(task), "calibration": [int(i) for i in episode_index]}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def load_calibration(root: str | Path) -> CalibrationSet:
    """The calibration set of a labelled dataset's train split (a build, or a release's ``<repo>_train``).

    Raises:
        FileNotFoundError: If the dataset or its build record is missing.
        ValueError: If the train split or a label column is missing, or as :func:`calibration_episodes`.
    """
    root = Path(root)
    labels = schema.read_episode_labels(root)
    record = schema.read_build_record(root)
    train = schema.read_splits(schema.read_info(root), root, required=(contract.TRAIN_SPLIT,))[
        contract.TRAIN_SPLIT
    ]
    absent = sorted(set(train) - set(labels.index))
    if absent:
        raise ValueError(f"dataset at {root}: train episode(s) {absent[:5]} have no data rows")
    gt = labels.loc[list(train), contract.GT_SUCCESS_KEY].to_numpy()
    held = calibration_episodes(list(train), gt)
    return CalibrationSet(
        source=root,
        task=record.task,
        episode_index=held,
        n_train_true=int(gt.sum()),
        fingerprint=calibration_fingerprint(record.task, held),
    )
