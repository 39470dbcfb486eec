"""A release's source dataset: what :mod:`.release` reads from it, and what it must pass first.

A split release reads the source's ``train`` and ``test`` splits. A test-set release (the leaderboard's
private test set) reads every episode, and first checks the build itself: its seed must be too large to
be found by trying every one (:data:`MIN_SECRET_SEED`), and, given the public dataset whose settings it
claims to share, it must share them all but the seed, the size and the machine's (:func:`check_regime`).
Every check here runs before anything is written.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from silentfail import contract

from ...data import schema
from .leak_check import PRIVATE_CONFIG_KEYS

if TYPE_CHECKING:
    import pandas as pd

# Config keys a private test set may differ in from the public dataset whose settings it shares: besides
# the private ones, its size and its name. Every other key (task, perturbations, plan pose, flag
# strictness, image size, codec) decides what the episodes look like, and must match.
SIZE_CONFIG_KEYS = ("n_episodes", "max_attempts", "repo_id")
# Smallest seed a private test set may be built from. A smaller one could be found by trying each: one
# attempt's setup draw costs microseconds, and the first episode's start pose is visible in its first
# frame, so 2**32 seeds take hours on one core. ``secrets.randbits(128)`` is above it except with
# probability 2**-65.
MIN_SECRET_SEED = 2**63


@dataclass(frozen=True)
class Source:
    """What a release reads from its source dataset, checked.

    Attributes:
        record: The source's build record.
        labels: Per-episode labels, indexed by episode index (``robot_flag``, ``gt_success``).
        attempts: The builder's attempts table, every attempt.
        kept: The kept attempts, indexed by episode index.
        train_ids: Episode indices of the train part; empty for a test-set release.
        test_ids: Episode indices of the test part, in the order the public test part holds them.
    """

    record: schema.BuildRecord
    labels: pd.DataFrame
    attempts: pd.DataFrame
    kept: pd.DataFrame
    train_ids: list[int]
    test_ids: list[int]


def read_source(root: str | Path, test_set: bool, regime_of: str = "") -> Source:
    """Read a release's source and check that it holds what the release needs.

    Args:
        root: The labelled source dataset.
        test_set: Release every episode as a private test set, instead of the ``train`` and ``test``
            splits.
        regime_of: Only with ``test_set``: the public dataset whose settings the build must share
            (:func:`check_regime`); empty: not checked.

    Returns:
        The source's record, labels, attempts and the parts' episode indices.

    Raises:
        FileNotFoundError: If the dataset or one of its files is missing.
        ValueError: If a split, an episode's data rows or a test episode's kept attempt is missing, or a
            test set's seed or settings fail :func:`check_secret_seed` or :func:`check_regime`.
    """
    root = Path(root)
    record = schema.read_build_record(root)
    info = schema.read_info(root)
    labels = schema.read_episode_labels(root)
    attempts = schema.read_attempts(root)
    if test_set:
        check_secret_seed(record)
        if regime_of:
            check_regime(record, schema.read_build_record(regime_of))
        train_ids, test_ids = [], list(range(info["total_episodes"]))
    else:
        splits = schema.read_splits(info, root)
        train_ids = list(splits[contract.TRAIN_SPLIT])
        test_ids = list(splits[contract.TEST_SPLIT])
    kept = attempts[attempts["kept"].astype(bool)].set_index(contract.EPISODE_INDEX_KEY)
    absent = sorted(set(train_ids + test_ids) - set(labels.index))
    if absent:
        raise ValueError(f"{root}: episode(s) {absent[:5]} have no data rows")
    no_attempt = sorted(set(test_ids) - set(kept.index))
    if no_attempt:
        raise ValueError(
            f"{root / contract.ATTEMPTS_FILE}: no kept attempt for test episode(s) {no_attempt[:5]}"
        )
    return Source(record, labels, attempts, kept, train_ids, test_ids)


def check_secret_seed(record: schema.BuildRecord) -> int:
    """Check that a private test set was built from a seed too large to be found by trying each.

    Args:
        record: The private build's record.

    Returns:
        The seed.

    Raises:
        ValueError: If the seed is not an integer at least :data:`MIN_SECRET_SEED`.
    """
    seed = record.config.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < MIN_SECRET_SEED:
        raise ValueError(
            f"{record.path}: a private test set's seed must be an integer >= 2**63 (draw one with "
            f"secrets.randbits(128); a smaller one can be found by trying each), got {seed!r}"
        )
    return seed


def check_regime(record: schema.BuildRecord, public: schema.BuildRecord) -> None:
    """Check that a private test set's build shares a public dataset's settings but not its seed.

    Args:
        record: The private build's record.
        public: The public dataset's record.

    Raises:
        ValueError: If a setting (other than :data:`PRIVATE_CONFIG_KEYS` and :data:`SIZE_CONFIG_KEYS`)
            or a label definition differs, or the two seeds are equal.
    """
    ignored = (*PRIVATE_CONFIG_KEYS, *SIZE_CONFIG_KEYS)
    mine, theirs = ({k: v for k, v in r.config.items() if k not in ignored} for r in (record, public))
    differ = sorted(k for k in mine.keys() | theirs.keys() if mine.get(k) != theirs.get(k))
    if record.labels != public.labels:
        differ.append(contract.LABELS_KEY)
    if record.criteria != public.criteria:
        differ.append(contract.CRITERIA_KEY)
    if differ:
        raise ValueError(
            f"{record.path} and {public.path} differ in {', '.join(differ)}: a private test set must be "
            "built with the public dataset's settings"
        )
    if record.config.get("seed") == public.config.get("seed"):
        raise ValueError(f"{record.path} has the seed of {public.path}: its episodes are public")
