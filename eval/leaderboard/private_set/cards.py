"""The dataset cards (``README.md``) of a release's public datasets, with their Hub front matter.

The test part's card (a split's test part, :data:`TEST_CARD`, or the private test set,
:data:`PRIVATE_TEST_CARD`) says that its labels are withheld and how to submit; the train part's
(:data:`TRAIN_CARD`) names the test part. Every count comes from the written dataset's ``meta/info.json``.
"""

from __future__ import annotations

from pathlib import Path

from silentfail import contract

# The Hub's size buckets by frame count (upper bound exclusive), as its dataset cards spell them.
SIZE_BUCKETS = ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M"))

TEST_CARD = """{front}
# {title}: test split, labels withheld

The **test** episodes of `{source}` for the false-success detection leaderboard. Every episode was
flagged a success by the robot (`robot_flag`); some of them really failed. **Their ground truth
(`gt_success`) is withheld**: it is not in this dataset, in its per-episode statistics or in any of
its files. The labelled training episodes are `{train}`.
{how_to_submit}"""

PRIVATE_TEST_CARD = """{front}
# {title}: private test set, labels withheld

The **private test set** of the false-success detection leaderboard: {n_episodes} episodes built with
the same settings as `{train}` (task, perturbations, robot check, camera) from a seed that is not
published, so they cannot be rebuilt and their labels cannot be recomputed. Every episode was flagged a
success by the robot (`robot_flag`); some of them really failed. **Their ground truth (`gt_success`)
is withheld**: it is not in this dataset, in its per-episode statistics or in any of its files. The
test split of `{train}` is for development and self-scoring (`silentfail score --root`); the
leaderboard ranks on this set.
{how_to_submit}"""

_HOW_TO_SUBMIT = """
- **Episodes:** {n_episodes} ({n_frames} frames at {fps} fps), indices 0..{last}
- **Columns:** {columns}

## How to submit

1. Train a detector on `{train}` (its `gt_success` column is the label; a false success is
   `robot_flag` and not `gt_success`).
2. Predict every episode here: one CSV row per `episode_index` with `score`, your probability that the
   episode is a false success (optionally `predicted_label`, 1 = false success, and `task` =
   `{task}`). The format is in `eval/leaderboard/SUBMITTING.md` of the silentfail repository.
3. Upload the file on the leaderboard's page (`silentfail serve`); it is checked, scored against the
   withheld labels and ranked. Each submission name is taken once.

```python
from datasets import load_dataset
from lerobot.datasets.lerobot_dataset import LeRobotDataset

frames = load_dataset("{repo_id}", split="train")  # every frame, no labels
episodes = LeRobotDataset("{repo_id}")  # or root="path/to/this/folder"
```
"""

TRAIN_CARD = """{front}
# {title}: training split

The **train** episodes of `{source}`, with their labels (`robot_flag`, `gt_success`), for the
false-success detection leaderboard. The test episodes, whose labels are withheld, are `{test}`;
see its card for how to submit.

- **Episodes:** {n_episodes} ({n_frames} frames at {fps} fps)
- **Columns:** {columns}

A false success is an episode with `robot_flag` set and `gt_success` false.
"""


def write_card(root: Path, template: str, **fields) -> None:
    """Write a public dataset's ``README.md`` from a card template.

    Args:
        root: The written public dataset; its ``meta/info.json`` gives the counts and columns.
        template: :data:`TEST_CARD`, :data:`PRIVATE_TEST_CARD` or :data:`TRAIN_CARD`.
        **fields: The template's names: ``task``, ``source`` (the source's repo id), ``train`` and
            ``test`` (the parts' repo ids) and, for a test card, ``repo_id`` (its own).
    """
    from lerobot.datasets.io_utils import load_info

    info = load_info(root)
    columns = ", ".join(f"`{k}`" for k in info.features)
    title = f"Silent manipulation failures: ALOHA {fields['task']}"
    text = template.replace("{how_to_submit}", _HOW_TO_SUBMIT).format(
        front=_front_matter(title, info.total_frames),
        title=title,
        n_episodes=info.total_episodes,
        n_frames=info.total_frames,
        fps=info.fps,
        last=info.total_episodes - 1,
        columns=columns,
        **fields,
    )
    (root / "README.md").write_text(text)


def _front_matter(title: str, n_frames: int) -> str:
    """The card's YAML front matter: license, tags, size bucket and the Hub's data-files config."""
    from huggingface_hub import DatasetCardData

    size = next((label for bound, label in SIZE_BUCKETS if n_frames < bound), "1M<n<10M")
    data = DatasetCardData(
        license="apache-2.0",
        task_categories=["robotics"],
        tags=["LeRobot", "aloha", "simulation", "failure-detection", "false-success"],
        size_categories=[size],
        pretty_name=title,
        configs=[{"config_name": "default", "data_files": contract.DATA_GLOB}],
    )
    return f"---\n{data.to_yaml()}\n---\n"
