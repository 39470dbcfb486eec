"""``silentfail release``: what a maintainer publishes for a leaderboard, and the answer key kept back.

Two modes. From one labelled silentfail dataset, a **split release** (the default) writes:

* ``OUT/<name>_train`` (``<name>`` from the repo id, e.g. ``aloha_transfer_train``): the ``train``
  split's episodes with their labels, a LeRobot dataset of its own;
* ``OUT/<name>_test``: the ``test`` split's episodes without ``gt_success`` and without anything that
  reveals it, a second LeRobot dataset (loadable by ``LeRobotDataset`` and ``datasets.load_dataset``)
  whose card says that its labels are withheld and how to submit;
* the answer key (outside ``OUT``): the test episodes' indices in the test part, their labels, failure
  modes and the fingerprint, read by ``silentfail score``/``leaderboard``/``serve --answer-key``.

A **test-set release** (``test_set=True``) publishes every episode of a build as one label-free test
set, ``OUT/<name>_private_test``, with no train part, and writes its answer key. It is the
leaderboard's private test set: built with a public dataset's settings from a seed that is never
published, so nobody can rebuild it to recompute its labels (a split of a published build withholds
nothing: its seed and labelled copy are public). It refuses a seed small enough to be found by trying
every one (:data:`.source.MIN_SECRET_SEED`) and, given ``regime_of``, a build whose settings or label
definitions differ from that public dataset's, or that shares its seed. ``eval/leaderboard/OPERATING.md``
is the operator's procedure.

The release's steps, each a module of its own: :mod:`.source` reads the source dataset and checks it (a
private test set's seed and settings) before anything is written; :mod:`.public_datasets` writes the
public datasets from the parts LeRobot's own tools cut (``split_dataset``, ``remove_feature``), and
removes what those tools leave behind that would reveal the labels; :mod:`.cards` writes their cards;
:func:`.leak_check.check_public_test` states what "nothing reveals the labels" means for the files,
and :func:`release` runs it on what it wrote, with the seed and the source's path as secrets to look
for; :mod:`.answer_key` writes the key.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from silentfail import contract

from ...data import schema
from ..truth import make_split
from .answer_key import write_answer_key
from .cards import PRIVATE_TEST_CARD, TEST_CARD, TRAIN_CARD, write_card
from .leak_check import check_public_test
from .public_datasets import write_test_part, write_train_part
from .source import MIN_SECRET_SEED, Source, read_source


@dataclass(frozen=True)
class ReleaseConfig:
    """A release job.

    Attributes:
        root: Labelled silentfail dataset: with ``train`` and ``test`` splits for a split release, or
            built from a secret seed for a test-set release.
        out: Folder to create, holding the public parts; it must not exist.
        answer_key: Answer-key JSON to create; it must not exist and must lie outside ``out``.
        repo_id: Public repo id prefix; the parts are ``<repo_id>_train`` and ``<repo_id>_test``, or
            ``<repo_id>_private_test`` for a test set. Empty uses the build's repo id.
        test_set: Publish every episode of ``root`` as one label-free test set, with no train part,
            instead of cutting its splits.
        regime_of: Only with ``test_set``: the labelled public dataset whose settings the test set must
            share (every build setting but the seed, the size and the machine's) and whose seed it must
            not share. Its repo id is named in the card as the training data. Empty: not checked, and
            the card names the build's own repo id.
    """

    root: str
    out: str
    answer_key: str
    repo_id: str = ""
    test_set: bool = False
    regime_of: str = ""

    def __post_init__(self):
        """Validate values."""
        for field_name in ("root", "out", "answer_key"):
            if not str(getattr(self, field_name)):
                raise ValueError(f"{field_name} must be a path, got ''")
        out, key = Path(self.out).absolute(), Path(self.answer_key).absolute()
        if out == key or out in key.parents:
            raise ValueError(f"answer_key must lie outside out (which is published), got {self.answer_key!r}")
        if Path(self.root).absolute() in (out, *out.parents):
            raise ValueError(f"out must lie outside the source dataset, got {self.out!r}")
        if not isinstance(self.test_set, bool):
            raise ValueError(f"test_set must be true or false, got {self.test_set!r}")
        if self.regime_of and not self.test_set:
            raise ValueError(f"regime_of is for a test-set release, got {self.regime_of!r} without test_set")
        if self.regime_of and Path(self.regime_of).absolute() == Path(self.root).absolute():
            raise ValueError(f"regime_of must be another dataset than root, got {self.regime_of!r}")


def release(config: ReleaseConfig) -> dict[str, str]:
    """Write the public dataset(s) and the private answer key (module docstring).

    Everything is checked before anything is written; the parts are assembled in a hidden folder
    beside ``out`` and moved into place at the end, so a failed release leaves no half-written ``out``.

    Returns:
        ``{"train": path, "test": path, "answer_key": path}``; no ``"train"`` for a test-set release.

    Raises:
        FileExistsError: If ``out``, the staging folder or the answer key exists.
        FileNotFoundError: If the source dataset or one of its files is missing.
        ValueError: If the source lacks a split, a label or the attempts table, a test set's seed is
            too small or its settings differ from ``regime_of``'s, or a leak check fails.
    """
    out, key = Path(config.out), Path(config.answer_key)
    staging = out.parent / f".{out.name}.partial"
    for path in (out, key, staging):
        if path.exists():
            raise FileExistsError(f"{path} already exists; choose another path")
    source = read_source(config.root, config.test_set, config.regime_of)
    names, trained_on, provenance = _part_names(config, source.record)
    # Each part's folder is named after its repo id: ``load_dataset`` caches a local folder under its
    # name, so two parts both called "test" would share (and serve each other's) cached frames.
    dirs = {part: staging / name.split("/")[-1] for part, name in names.items()}
    staging.mkdir(parents=True)
    try:
        _write_parts(config, source, staging, dirs, names, trained_on, provenance)
        check_public_test(dirs["test"], _secrets(Path(config.root), source.record))
        _write_key(key, source, names["test"], provenance["set"])
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    try:
        os.replace(staging, out)
    except OSError:
        key.unlink()
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return {**{part: str(out / d.name) for part, d in dirs.items()}, "answer_key": str(key)}


def _part_names(config: ReleaseConfig, record: schema.BuildRecord) -> tuple[dict[str, str], str, dict]:
    """The parts' repo ids, the repo id the test card names as training data, and the test's provenance."""
    prefix = config.repo_id or record.repo_id
    if config.test_set:
        trained_on = (
            schema.read_build_record(config.regime_of).repo_id if config.regime_of else record.repo_id
        )
        return (
            {"test": f"{prefix}_private_test"},
            trained_on,
            {"set": "private", "same_settings_as": trained_on},
        )
    names = {"train": f"{prefix}_train", "test": f"{prefix}_test"}
    return names, names["train"], {"set": "split", "source": record.repo_id}


def _secrets(root: Path, record: schema.BuildRecord) -> list[str]:
    """What no public file may hold: the source's path and, where it is a secret one, the build's seed."""
    secrets = [str(root.absolute())]
    seed = record.config.get("seed")
    if isinstance(seed, int) and seed >= MIN_SECRET_SEED:
        secrets.append(str(seed))
    return secrets


def _write_parts(
    config: ReleaseConfig,
    source: Source,
    staging: Path,
    dirs: dict[str, Path],
    names: dict[str, str],
    trained_on: str,
    provenance: dict,
) -> None:
    """Cut the source into its parts under ``staging`` and write each public dataset and its card."""
    from lerobot.datasets.dataset_tools import split_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    record = source.record
    dataset = LeRobotDataset(record.repo_id, root=Path(config.root))
    if config.test_set:
        test_part = dataset
    else:
        parts = split_dataset(
            dataset, {"train": source.train_ids, "test": source.test_ids}, output_dir=staging / "labelled"
        )
        test_part = parts["test"]
    write_test_part(test_part, dirs["test"], names["test"], record, provenance)
    fields = {"task": record.task, "source": record.repo_id, "train": trained_on, "test": names["test"]}
    if not config.test_set:
        write_train_part(
            parts["train"], dirs["train"], names["train"], record, source.attempts, source.train_ids
        )
        shutil.rmtree(staging / "labelled")  # the labelled copy of the test split
        write_card(dirs["train"], TRAIN_CARD, **fields)
    template = PRIVATE_TEST_CARD if config.test_set else TEST_CARD
    write_card(dirs["test"], template, repo_id=names["test"], **fields)


def _write_key(key: Path, source: Source, test_repo_id: str, test_set: str) -> None:
    """Write the answer key: the test episodes' labels and failure modes, indexed as in the test part."""
    test_ids = source.test_ids
    test_labels = source.labels.loc[test_ids]
    split = make_split(
        key,
        source.record.task,
        np.arange(len(test_ids)),
        test_labels[contract.ROBOT_FLAG_KEY],
        test_labels[contract.GT_SUCCESS_KEY],
        len(test_ids),
    )
    modes = [str(source.kept.loc[i, "failure_mode"]) for i in test_ids]
    write_answer_key(key, split, test_ids, modes, test_repo_id, test_set=test_set)
