"""The private answer key: the file that carries a released test set's withheld labels.

``silentfail release`` writes one beside each public test dataset whose labels it withholds
(:func:`write_answer_key`). It is private: it stays with whoever scores. A scorer reads it back as the
test set's ground truth, a :class:`~silentfail.eval.leaderboard.truth.TestSplit`, from a file
(:func:`load_answer_key`, ``--answer-key``) or from an environment variable (a Space secret, ``serve
--answer-keys-env VAR``) holding one key's JSON or a JSON list of keys, parsed in memory
(:func:`answer_keys_from_env`). Either is checked against the key's own fingerprint.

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

import json
import os
from pathlib import Path

from ..truth import TEST_SETS, TestSplit, check_test_set, make_split

ANSWER_KEY_FORMAT = "silentfail-answer-key/1"
_EPISODE_FIELDS = ("episode_index", "source_episode_index", "robot_flag", "gt_success", "failure_mode")
# How ``silentfail release --test-set`` names a private test set's public dataset: ``<repo>_private_test``.
PRIVATE_TEST_SUFFIX = "_private_test"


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
