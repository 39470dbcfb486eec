"""The ground truth a submission is scored against: one test split's labels, its set, its fingerprint.

Every part of the leaderboard scores against a :class:`TestSplit`. It comes from one of three places:

* a labelled dataset (``--root``): its ``test`` split, labels read from its frames
  (:func:`silentfail.eval.leaderboard.main_track.scoring.load_test_split`);
* an answer key (``--answer-key``): the JSON file ``silentfail release`` writes beside a public test
  dataset whose labels are withheld (:mod:`silentfail.eval.leaderboard.private_set.answer_key`);
* answer keys held in an environment variable (``serve --answer-keys-env VAR``, a Space secret).

Each split also says which set it is (:data:`TEST_SETS`): the leaderboard's private test set, a released
split of a public dataset, or a labelled dataset's own test split. Its fingerprint is computed here,
from the task and every scored episode's index and two labels, never read from a result file, so two
results carry the same fingerprint exactly when they were scored against the same ground truth.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Which set a ground truth is: the leaderboard's private test set (a build from a secret seed, released
# whole: its labels are withheld), a released test split of a public labelled dataset (withheld from the
# release, but public in its source), or a labelled dataset's own test split (labels public).
TEST_SETS = ("private", "split", "labelled")


@dataclass(frozen=True)
class TestSplit:
    """The ground truth a submission is scored against.

    Attributes:
        source: The dataset root or answer-key file the labels were read from.
        task: The task name.
        episode_index: (N,) int scored episode indices, ascending.
        robot_flag: (N,) bool, the robot's own success check.
        gt_success: (N,) bool, whether the task really succeeded.
        is_false_success: (N,) bool, robot flag set and ground truth failed.
        n_episodes: Episodes in the dataset the indices refer to (train episodes included, if any).
        fingerprint: :func:`fingerprint` of the task, indices and labels.
        test_set: Which set this is, one of :data:`TEST_SETS`.
        public_dataset: Repo id of the public dataset the indices refer to ("" if not known): the
            label-free test dataset of a release, or the labelled dataset itself.
    """

    __test__ = False  # not a pytest test class, despite its name

    source: Path
    task: str
    episode_index: np.ndarray
    robot_flag: np.ndarray
    gt_success: np.ndarray
    is_false_success: np.ndarray
    n_episodes: int
    fingerprint: str
    test_set: str
    public_dataset: str


def fingerprint(task: str, episode_index, robot_flag, gt_success) -> str:
    """sha256 of the task and each scored episode's index and two labels.

    Args:
        task: Task name.
        episode_index: (N,) int episode indices.
        robot_flag: (N,) bool.
        gt_success: (N,) bool.

    Returns:
        64 hex digits.
    """
    rows = [[int(i), bool(f), bool(g)] for i, f, g in zip(episode_index, robot_flag, gt_success, strict=True)]
    content = {"task": str(task), "episodes": rows}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def check_test_set(test_set) -> str:
    """Validate a test set's kind (one of :data:`TEST_SETS`).

    Raises:
        ValueError: If it is not one of them.
    """
    if test_set not in TEST_SETS:
        raise ValueError(f"test_set must be one of {', '.join(TEST_SETS)}, got {test_set!r}")
    return test_set


def labels_public(test_set: str) -> bool:
    """Whether a result scored on this set may record each episode's truth: every set but the private one.

    A stored result may be published (a Space's results folder, committed entries). The labels of a
    released split or a labelled dataset are public anyway, so its results keep each episode's truth
    (``--truth-from-entries`` rebuilds the ground truth from them); a result on the private test set
    would carry the answer key its set exists to withhold, so it records none. Whatever needs the truth
    later (re-scoring, rank groups) takes it from the ground truth it is given.

    Raises:
        ValueError: If ``test_set`` is not one of :data:`TEST_SETS`.
    """
    return check_test_set(test_set) != "private"


def make_split(
    source,
    task,
    episode_index,
    robot_flag,
    gt_success,
    n_episodes,
    test_set: str = "labelled",
    public_dataset: str = "",
) -> TestSplit:
    """A :class:`TestSplit` with its derived fields (false successes, fingerprint) computed.

    Args:
        source: Where the labels came from.
        task: Task name.
        episode_index: (N,) int, ascending.
        robot_flag: (N,) bool.
        gt_success: (N,) bool.
        n_episodes: Episodes in the dataset the indices refer to.
        test_set: Which set this is, one of :data:`TEST_SETS`.
        public_dataset: Repo id of the public dataset the indices refer to, or "".

    Raises:
        ValueError: If ``test_set`` is not one of :data:`TEST_SETS`.
    """
    check_test_set(test_set)
    episode_index = np.asarray(episode_index, dtype=np.int64)
    robot_flag = np.asarray(robot_flag, dtype=bool)
    gt_success = np.asarray(gt_success, dtype=bool)
    return TestSplit(
        source=Path(source),
        task=str(task),
        episode_index=episode_index,
        robot_flag=robot_flag,
        gt_success=gt_success,
        is_false_success=robot_flag & ~gt_success,
        n_episodes=int(n_episodes),
        fingerprint=fingerprint(task, episode_index, robot_flag, gt_success),
        test_set=test_set,
        public_dataset=str(public_dataset),
    )


# Fewest hex digits of a fingerprint that may stand for it (the leaderboard prints 12).
MIN_FINGERPRINT_DIGITS = 12


def split_from_false_successes(
    source,
    task: str,
    episode_index,
    is_false_success,
    n_episodes: int,
    fingerprint_: str,
    test_set: str = "labelled",
    public_dataset: str = "",
) -> TestSplit:
    """A test split's ground truth rebuilt from its false-success labels, checked by its fingerprint.

    A silentfail dataset keeps only the episodes its robot flagged a success, so on a test split
    ``robot_flag`` is True throughout and ``gt_success`` is the negation of ``is_false_success``. The
    rebuilt split is a sha256 preimage check away from the dataset's own: it is accepted only when its
    :func:`fingerprint` equals (or starts with) ``fingerprint_``, the one computed from the dataset
    (as a table made with ``--root`` prints it), so a match means these are the dataset's labels.

    Args:
        source: What the labels were read from, for messages.
        task: Task name.
        episode_index: (N,) int test episode indices.
        is_false_success: (N,) bool, per episode.
        n_episodes: Episodes in the dataset the indices refer to (at least ``max(episode_index) + 1``).
        fingerprint_: The known fingerprint, 64 hex digits or a prefix of at least
            :data:`MIN_FINGERPRINT_DIGITS`.
        test_set: Which set the labels are of, one of :data:`TEST_SETS` (the fingerprint does not say).
        public_dataset: Repo id of the public dataset the indices refer to, or "".

    Returns:
        The ground truth, as :func:`make_split` gives it.

    Raises:
        ValueError: If ``fingerprint_`` is too short or not hex, ``test_set`` is unknown, or the rebuilt
            fingerprint differs.
    """
    known = str(fingerprint_).strip().lower()
    if (
        len(known) < MIN_FINGERPRINT_DIGITS
        or len(known) > 64
        or any(c not in "0123456789abcdef" for c in known)
    ):
        raise ValueError(
            f"fingerprint must be {MIN_FINGERPRINT_DIGITS} to 64 hex digits, got {fingerprint_!r}"
        )
    order = np.argsort(np.asarray(episode_index, dtype=np.int64), kind="stable")
    index = np.asarray(episode_index, dtype=np.int64)[order]
    false_success = np.asarray(is_false_success, dtype=bool)[order]
    split = make_split(
        source,
        task,
        index,
        np.ones(len(index), bool),
        ~false_success,
        n_episodes,
        test_set=test_set,
        public_dataset=public_dataset,
    )
    if not split.fingerprint.startswith(known):
        raise ValueError(
            f"{source}: the {task} labels rebuild to fingerprint {split.fingerprint[:12]}, not {known[:12]}; "
            "they are not that ground truth"
        )
    return split
