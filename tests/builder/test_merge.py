"""The merge copies each shard's files instead of packing them, and the dataset is the same either way.

A real tiny build in shards of 2 episodes is killed right after its merge (``SILENTFAIL_FAULT_AT=merge``),
which leaves the shards in ``.work/shards``; they are then merged again both ways and read back through
lerobot's loader.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from builder.build import FAULT_ENV
from builder.dataset.writer import merge_shards

from .test_faults import _TIMEOUT_S, _cmd, _env

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("merge") / "ds"
    run = subprocess.run(
        _cmd(root),
        env=_env(**{FAULT_ENV: "merge"}),
        start_new_session=True,
        capture_output=True,
        text=True,
        timeout=_TIMEOUT_S,
    )
    assert run.returncode != 0, "the build should have been killed at the merge"
    found = sorted((root / ".work" / "shards").glob("shard_????"))
    assert len(found) == 2, found
    return found


def _open(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/merged", root=root)


def test_copied_merge_holds_the_same_episodes_and_frames_as_a_packed_one(shards, tmp_path):
    from lerobot.datasets.aggregate import aggregate_datasets

    merge_shards(shards, tmp_path / "copied", "test/merged")
    aggregate_datasets(
        repo_ids=[f"test/shard{i}" for i in range(len(shards))],
        aggr_repo_id="test/merged",
        roots=shards,
        aggr_root=tmp_path / "packed",
    )
    videos = {way: sorted((tmp_path / way / "videos").rglob("*.mp4")) for way in ("copied", "packed")}
    assert len(videos["copied"]) == 2 and len(videos["packed"]) == 1  # one file per shard, or one
    copied, packed = _open(tmp_path / "copied"), _open(tmp_path / "packed")
    assert copied.meta.total_episodes == packed.meta.total_episodes == 4
    assert copied.meta.total_frames == packed.meta.total_frames
    for column in ("observation.state", "action", "episode_index", "frame_index", "index"):
        a = np.stack(copied.hf_dataset[column])
        b = np.stack(packed.hf_dataset[column])
        np.testing.assert_array_equal(a, b, err_msg=column)
    starts = copied.meta.episodes["dataset_from_index"]
    ends = copied.meta.episodes["dataset_to_index"]
    key = "observation.images.top"
    for start, end in zip(starts, ends, strict=True):
        for i in (start, end - 1):  # first and last frame of every episode, across the shard boundary
            np.testing.assert_array_equal(copied[i][key].numpy(), packed[i][key].numpy())
