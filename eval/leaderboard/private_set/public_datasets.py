"""Writing a release's public datasets, each a LeRobot dataset of its own, from parts cut with LeRobot.

The test part loses ``gt_success`` through LeRobot's ``remove_feature``; two things LeRobot's tools
leave behind are removed here, since each would reveal the labels: ``remove_feature`` copies
``meta/episodes`` as it was, with the removed column's per-episode statistics
(``stats/gt_success/mean`` is the label), and ``split_dataset`` marks every part ``train``. The
builder's ``meta/attempts.parquet`` (labels, outcomes, perturbation draws and attempt indices) is not
copied into a test dataset, and each part's build record keeps the task, the settings and the label
definitions but not the private settings (:data:`.leak_check.PRIVATE_CONFIG_KEYS`: the seed, with which
the build could be rerun and its labels recomputed, and the machine's).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from silentfail import contract

from ...data import schema
from .leak_check import PRIVATE_CONFIG_KEYS


def write_test_part(part, folder: Path, repo_id: str, record: schema.BuildRecord, provenance: dict) -> Path:
    """Write the label-free test dataset from a labelled LeRobot dataset holding the test episodes.

    Args:
        part: ``LeRobotDataset`` of the test episodes, with ``gt_success``.
        folder: Folder to create for the public test dataset.
        repo_id: Its repo id.
        record: The source's build record.
        provenance: The ``release`` entry of its build record (``set`` and where it comes from).

    Returns:
        The public test dataset's root.
    """
    from lerobot.datasets.dataset_tools import remove_feature

    public = remove_feature(part, [contract.GT_SUCCESS_KEY], output_dir=folder, repo_id=repo_id)
    _set_split(public, contract.TEST_SPLIT)
    _drop_episode_stats(public.root, contract.GT_SUCCESS_KEY)
    _write_record(Path(public.root), record, "test", provenance)
    return Path(public.root)


def write_train_part(
    part, folder: Path, repo_id: str, record: schema.BuildRecord, attempts, train_ids: list[int]
) -> None:
    """Move a split release's labelled train part into place, with its record and its attempts' rows.

    Args:
        part: ``LeRobotDataset`` of the train episodes, as ``split_dataset`` wrote it.
        folder: Where the public train dataset goes; it must not exist.
        repo_id: Its repo id.
        record: The source's build record.
        attempts: The source's attempts table (``pandas.DataFrame``), every attempt.
        train_ids: The train episodes' indices in the source, in the train part's order.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    shutil.move(str(part.root), folder)
    train = LeRobotDataset(repo_id, root=folder)
    _set_split(train, contract.TRAIN_SPLIT)
    _write_record(folder, record, "train", {"set": "split", "source": record.repo_id})
    # The training part keeps its attempts' rows, indexed as in the training dataset.
    rows = attempts[attempts[contract.EPISODE_INDEX_KEY].isin(train_ids) & attempts["kept"].astype(bool)]
    new_index = rows[contract.EPISODE_INDEX_KEY].map({old: new for new, old in enumerate(train_ids)})
    rows.assign(**{contract.EPISODE_INDEX_KEY: new_index}).to_parquet(
        folder / contract.ATTEMPTS_FILE, index=False
    )


def _public_record(record: schema.BuildRecord, part: str, release: dict) -> dict:
    """A part's build record: the source's, without its private settings, and the release's entry.

    Args:
        record: The source's build record.
        part: ``"train"`` or ``"test"``; the test part's labels are ``withheld``.
        release: Where the part comes from (``set`` and ``source`` or ``same_settings_as``).

    Returns:
        The record as written to ``meta/silentfail_build.json``.
    """
    config = {k: v for k, v in record.config.items() if k not in PRIVATE_CONFIG_KEYS}
    labels = "withheld" if part == "test" else "included"
    public = {contract.CONFIG_KEY: config, "release": {"part": part, **release, "labels": labels}}
    if record.labels is not None:
        public[contract.LABELS_KEY] = record.labels
    if record.criteria is not None:
        public[contract.CRITERIA_KEY] = record.criteria
    return public


def _write_record(root: Path, record: schema.BuildRecord, part: str, release: dict) -> None:
    (root / contract.BUILD_RECORD_FILE).write_text(
        json.dumps(_public_record(record, part, release), indent=2) + "\n"
    )


def _set_split(dataset, name: str) -> None:
    """Name the one split of a part (LeRobot's split tool calls every part ``train``)."""
    from lerobot.datasets.io_utils import write_info

    dataset.meta.info.splits = {name: f"0:{dataset.meta.total_episodes}"}
    write_info(dataset.meta.info, dataset.root)


def _drop_episode_stats(root: Path, feature: str) -> None:
    """Remove a dropped feature's per-episode statistics that ``remove_feature`` copied along."""
    import pyarrow.parquet as pq

    for path in sorted(root.glob(contract.EPISODES_GLOB)):
        table = pq.read_table(path)
        stale = [c for c in table.column_names if c.startswith(f"stats/{feature}/")]
        if stale:
            pq.write_table(table.drop_columns(stale), path, compression="snappy")
