"""The ground truth a submission is scored against, and the private answer key that carries it.

A leaderboard scores predictions against one test split's labels. They come from one of three places:

* a labelled dataset (``--root``): its ``test`` split, labels read from its frames;
* an answer key (``--answer-key``): the JSON file ``silentfail release`` writes beside a public test
  dataset whose labels are withheld. It is private: it stays with whoever scores;
* answer keys held in an environment variable (``serve --answer-keys-env VAR``, a Space secret): one
  key's JSON or a JSON list of keys, parsed in memory (:func:`answer_keys_from_env`).

Each gives a :class:`TestSplit`, which also says which set it is (:data:`TEST_SETS`): the leaderboard's
private test set, a released split of a public dataset, or a labelled dataset's own test split. Its
fingerprint is computed here, from the task and every scored episode's index and two labels, never
read from a result file, so two results carry the same fingerprint exactly when they were scored
against the same ground truth.

Answer key format (JSON)::

    {"format": "silentfail-answer-key/1", "task": "transfer", "fingerprint": "<sha256>",
     "public_dataset": "<repo id of the public test dataset>", "test_set": "private",
     "episodes": [{"episode_index": 0, "source_episode_index": 350, "robot_flag": true,
                   "gt_success": false, "failure_mode": "left_behind"}, ...]}

``episode_index`` is the public test dataset's episode index (what a submission names);
``source_episode_index`` is the same episode's index in the labelled dataset it was cut from.
``test_set`` is ``"private"`` for a ``release --test-set`` key and ``"split"`` for a released split; a
key written before keys recorded it is read by its public dataset's name (``<repo>_private_test`` is
private). Neither it nor ``public_dataset`` enters the fingerprint.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ANSWER_KEY_FORMAT = "silentfail-answer-key/1"
_EPISODE_FIELDS = ("episode_index", "source_episode_index", "robot_flag", "gt_success", "failure_mode")
# Which set a ground truth is: the leaderboard's private test set (a build from a secret seed, released
# whole: its labels are withheld), a released test split of a public labelled dataset (withheld from the
# release, but public in its source), or a labelled dataset's own test split (labels public).
TEST_SETS = ("private", "split", "labelled")
# How ``silentfail release --test-set`` names a private test set's public dataset: ``<repo>_private_test``.
PRIVATE_TEST_SUFFIX = "_private_test"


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


def test_set_of(public_dataset: str) -> str:
    """The set a release's public test dataset is, by its name: ``<repo>_private_test`` is private.

    ``silentfail release`` names a test-set release ``<repo>_private_test`` and a split release's test
    part ``<repo>_test``; this reads a key that does not record its set (one written before keys did).
    """
    return "private" if str(public_dataset).endswith(PRIVATE_TEST_SUFFIX) else "split"


def write_answer_key(
    path: str | Path,
    split: TestSplit,
    source_episode_index,
    failure_mode,
    public: str,
    test_set: str | None = None,
):
    """Write an answer key for ``split`` (its indices are the public test dataset's).

    The file is created, never replaced, and readable by its owner only. The key records its own set and
    public dataset (``test_set``, ``public``); ``split``'s are not read.

    Args:
        path: JSON file to create.
        split: The public test dataset's ground truth.
        source_episode_index: (N,) int, each episode's index in the labelled dataset.
        failure_mode: (N,) str failure mode per episode ("none" for a true success).
        public: Repo id of the public test dataset.
        test_set: Which set the key is for, one of :data:`TEST_SETS`: ``"private"`` for a
            ``release --test-set`` key, ``"split"`` for a released split. None reads it from ``public``'s
            name (:func:`test_set_of`).

    Raises:
        FileExistsError: If ``path`` exists.
        ValueError: If ``test_set`` is not one of :data:`TEST_SETS`.
    """
    path = Path(path)
    test_set = check_test_set(test_set_of(public) if test_set is None else test_set)
    columns = (split.episode_index, source_episode_index, split.robot_flag, split.gt_success, failure_mode)
    episodes = [
        dict(zip(_EPISODE_FIELDS, (int(e), int(s), bool(f), bool(g), str(m)), strict=True))
        for e, s, f, g, m in zip(*columns, strict=True)
    ]
    content = {
        "format": ANSWER_KEY_FORMAT,
        "task": split.task,
        "fingerprint": split.fingerprint,
        "public_dataset": public,
        "test_set": test_set,
        "n_episodes": split.n_episodes,
        "episodes": episodes,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(content, indent=1) + "\n")


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def parse_answer_key(content, source: str | Path) -> TestSplit:
    """Check a parsed answer key (module docstring) against its own fingerprint.

    Messages name ``source`` and the offending field, never a value of the key: a key read from a
    secret (:func:`answer_keys_from_env`) is not repeated in an error.

    Args:
        content: The key's JSON, parsed.
        source: Where it was read from (a file, or ``$VAR``), named in messages and as the split's source.

    Returns:
        The key's ground truth.

    Raises:
        ValueError: If it is not an answer key, lacks a field or has one of the wrong type, names an
            unknown set, or its fingerprint does not match its episodes (it was edited).
    """
    if not isinstance(content, dict) or content.get("format") != ANSWER_KEY_FORMAT:
        raise ValueError(f"{source} is not an answer key (format {ANSWER_KEY_FORMAT!r})")
    episodes = content.get("episodes")
    task = content.get("task")
    if not isinstance(episodes, list) or not episodes or not task or not isinstance(task, str):
        raise ValueError(f"answer key {source} names no task or no episodes")
    if not all(isinstance(row, dict) for row in episodes):
        raise ValueError(f"answer key {source}: every episode must be a JSON object")
    missing = sorted({f for row in episodes for f in _EPISODE_FIELDS[:4] if f not in row})
    if missing:
        raise ValueError(f"answer key {source}: episodes lack {', '.join(missing)}")
    for field_name, valid, kind in (
        ("episode_index", _is_int, "integers"),
        ("robot_flag", lambda v: isinstance(v, bool), "true or false"),
        ("gt_success", lambda v: isinstance(v, bool), "true or false"),
    ):
        if not all(valid(row[field_name]) for row in episodes):
            raise ValueError(f"answer key {source}: every episode's {field_name} must be {kind}")
    n_episodes = content.get("n_episodes", len(episodes))
    if not _is_int(n_episodes):
        raise ValueError(f"answer key {source}: n_episodes must be an integer")
    public = content.get("public_dataset", "")
    if not isinstance(public, str):
        raise ValueError(f"answer key {source}: public_dataset must be a repo id")
    test_set = content.get("test_set", test_set_of(public))
    if test_set not in TEST_SETS:
        raise ValueError(f"answer key {source}: test_set must be one of {', '.join(TEST_SETS)}")
    episodes = sorted(episodes, key=lambda row: row["episode_index"])
    split = make_split(
        source,
        task,
        [row["episode_index"] for row in episodes],
        [row["robot_flag"] for row in episodes],
        [row["gt_success"] for row in episodes],
        n_episodes,
        test_set=test_set,
        public_dataset=public,
    )
    if split.fingerprint != content.get("fingerprint"):
        raise ValueError(f"answer key {source}: its fingerprint does not match its episodes; was it edited?")
    return split


def load_answer_key(path: str | Path) -> TestSplit:
    """Read an answer key file and check it against its own fingerprint (:func:`parse_answer_key`).

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If it is not valid JSON, or as :func:`parse_answer_key`.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"answer key {path} not found")
    try:
        content = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"answer key {path} is not valid JSON: {err}") from err
    return parse_answer_key(content, path)


# What a variable given to ``answer_keys_from_env`` must hold, for its messages.
_ENV_CONTENT = "one answer key's JSON or a JSON list of them"


def answer_keys_from_env(name: str) -> list[TestSplit]:
    """The answer keys held in environment variable ``name`` (a Space secret), parsed in memory.

    The variable holds one key's JSON (as ``silentfail release`` writes it) or a JSON list of keys. Nothing
    is written to disk, and no message repeats the variable's value: they name the variable, the key's
    place in the list and the offending field.

    Args:
        name: The variable's name.

    Returns:
        One ground truth per key, in the variable's order; their sources are ``$NAME`` (a single key) or
        ``$NAME[i]`` (the i-th of a list).

    Raises:
        ValueError: If the variable is unset or empty, is not JSON, is an empty list, or a key is refused
            by :func:`parse_answer_key`.
    """
    value = os.environ.get(name)
    if value is None:
        raise ValueError(f"environment variable {name} is not set; it must hold {_ENV_CONTENT}")
    if not value.strip():
        raise ValueError(f"environment variable {name} is empty; it must hold {_ENV_CONTENT}")
    try:
        content = json.loads(value)
    except json.JSONDecodeError as err:
        # ``from None``: the decoder's error carries the whole document, which is the secret.
        raise ValueError(
            f"environment variable {name} is not JSON ({err.msg} at character {err.pos}); "
            f"it must hold {_ENV_CONTENT}"
        ) from None
    except RecursionError:
        raise ValueError(f"environment variable {name} is nested too deeply to be {_ENV_CONTENT}") from None
    if isinstance(content, list):
        if not content:
            raise ValueError(f"environment variable {name} holds an empty list; it must hold {_ENV_CONTENT}")
        return [parse_answer_key(key, f"${name}[{i}]") for i, key in enumerate(content)]
    return [parse_answer_key(content, f"${name}")]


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
