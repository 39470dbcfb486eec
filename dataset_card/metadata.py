"""The card's Hub metadata, built as ``huggingface_hub.DatasetCardData``, and the project's links.

The YAML header of a dataset card is what the Hub indexes (license, task category, tags, size, how the
annotations were made, where the data comes from) and what ``datasets.load_dataset`` reads
(``configs``: the frames by default, the attempts table as the ``attempts`` config). Building it with
``DatasetCardData`` rather than typing YAML gives it the field names and shapes the Hub expects;
``silentfail push`` also has the Hub validate the whole card (``DatasetCard.validate``) before anything
is uploaded. The same constants serve lerobot's ``push_to_hub``, so the card and the upload never
disagree.

The Hub's metadata has no field for a homepage or a leaderboard: its card template lists them in the
card's text ("Dataset Sources"), and so does ours, from :func:`links`.
"""

from __future__ import annotations

from silentfail.contract import ATTEMPTS_FILE

LICENSE = "apache-2.0"
TASK_CATEGORIES = ("robotics",)
# "LeRobot" is the tag the Hub's LeRobot dataset listing and lerobot's own cards use.
TAGS = ("LeRobot", "aloha", "simulation", "failure-detection", "false-success")
# Both labels are computed by the simulator's code (robot_flag from telemetry, gt_success from state).
ANNOTATIONS_CREATORS = ("machine-generated",)
# Generated here, not derived from another dataset (the Hub's term for that is "original").
SOURCE_DATASETS = ("original",)
# One row of the parquet files is one frame; load_dataset yields frames, so the Hub's size bucket counts them.
DATA_FILES = "data/*/*.parquet"
# load_dataset(repo_id, ATTEMPTS_CONFIG) reads every attempt, kept or not, one row each.
ATTEMPTS_CONFIG = "attempts"
# The project's repository: the card's homepage, and the home of its leaderboard and docs.
REPOSITORY_URL = "https://github.com/aaravbedi/Silent-Manipulation-Failures"
# Paths inside the repository (its default branch) that the card links.
LEADERBOARD_PATH = "eval/leaderboard/LEADERBOARD.md"
NOISE_DOC_PATH = "docs/noise.md"
HEADROOM_DOC_PATH = "docs/headroom.md"
# The robot model and meshes the scenes load and the video renders: gym-aloha's ViperX assets
# (pyproject.toml pins gym-aloha; its package metadata gives the licence).
ASSETS_SOURCE = ("gym-aloha", "https://github.com/huggingface/gym-aloha")
ASSETS_LICENSE = "Apache-2.0"
# The Hub's size buckets (upper bound exclusive), as its dataset cards spell them.
SIZE_BUCKETS = (
    (1_000, "n<1K"),
    (10_000, "1K<n<10K"),
    (100_000, "10K<n<100K"),
    (1_000_000, "100K<n<1M"),
    (10_000_000, "1M<n<10M"),
    (100_000_000, "10M<n<100M"),
    (1_000_000_000, "100M<n<1B"),
    (10_000_000_000, "1B<n<10B"),
    (100_000_000_000, "10B<n<100B"),
    (1_000_000_000_000, "100B<n<1T"),
)


def size_category(n_rows: int) -> str:
    """The Hub's size bucket of a dataset with ``n_rows`` rows (frames here).

    Raises:
        ValueError: If ``n_rows`` is negative.
    """
    if n_rows < 0:
        raise ValueError(f"n_rows must be >= 0, got {n_rows!r}")
    return next((label for bound, label in SIZE_BUCKETS if n_rows < bound), "n>1T")


def pretty_name(task: str) -> str:
    """The card's display name for a task's dataset."""
    return f"Silent manipulation failures: ALOHA {task}"


def links(repository: str = REPOSITORY_URL) -> dict[str, str]:
    """The card's links into the project's repository.

    Args:
        repository: The repository's URL, ``https://github.com/OWNER/NAME``.

    Returns:
        ``{"homepage", "leaderboard", "noise_doc", "headroom_doc", "license", "assets", "assets_name",
        "assets_license"}``.
    """
    return {
        "homepage": repository,
        "license": LICENSE,
        "leaderboard": f"{repository}/blob/main/{LEADERBOARD_PATH}",
        "noise_doc": f"{repository}/blob/main/{NOISE_DOC_PATH}",
        "headroom_doc": f"{repository}/blob/main/{HEADROOM_DOC_PATH}",
        "assets_name": ASSETS_SOURCE[0],
        "assets": ASSETS_SOURCE[1],
        "assets_license": ASSETS_LICENSE,
    }


def card_data(task: str, n_frames: int, attempts: bool = True):
    """The card's metadata.

    Args:
        task: The dataset's task name.
        n_frames: Total frames (rows) in the dataset.
        attempts: Whether the dataset has its attempts table (``meta/attempts.parquet``).

    Returns:
        A ``DatasetCardData`` with license, task categories, tags, annotation creators, source datasets,
        size category, pretty name and the ``configs`` that let ``load_dataset`` read the frames (the
        default config) and, where it exists, the attempts table (``attempts``).
    """
    from huggingface_hub import DatasetCardData

    configs = [{"config_name": "default", "data_files": DATA_FILES}]
    if attempts:
        configs.append({"config_name": ATTEMPTS_CONFIG, "data_files": ATTEMPTS_FILE})
    return DatasetCardData(
        license=LICENSE,
        task_categories=list(TASK_CATEGORIES),
        tags=list(TAGS),
        annotations_creators=list(ANNOTATIONS_CREATORS),
        source_datasets=list(SOURCE_DATASETS),
        size_categories=[size_category(n_frames)],
        pretty_name=pretty_name(task),
        configs=configs,
    )


def front_matter(task: str, n_frames: int, attempts: bool = True) -> str:
    """The card's YAML header, delimiters included, from :func:`card_data`."""
    return f"---\n{card_data(task, n_frames, attempts).to_yaml()}\n---\n"
