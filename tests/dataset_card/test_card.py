import json
import shutil

import pandas as pd
import pytest

from dataset_card import cli
from dataset_card.card import CardConfig, gather, write_card

# Five episodes give a test split of two, shared with the leaderboard tests' build.
N_EPISODES = 5


@pytest.fixture
def copy_of(tiny_dataset, tmp_path):
    """A private copy of a tiny build, so that a test may write its card or edit its metadata."""

    def make(task: str):
        root = tmp_path / task
        shutil.copytree(tiny_dataset(task, n_episodes=N_EPISODES), root)
        return root

    return make


@pytest.mark.parametrize("task", ["transfer", "insertion"])
def test_card_front_matter_lets_the_hub_and_datasets_read_it(copy_of, task):
    """The card's YAML has the license, robotics category, LeRobot tag and the data_files config."""
    from huggingface_hub import DatasetCard

    root = copy_of(task)
    data = DatasetCard.load(write_card(CardConfig(root=str(root)))).data.to_dict()
    assert data["license"] == "apache-2.0"
    assert data["task_categories"] == ["robotics"]
    assert "LeRobot" in data["tags"]
    assert data["configs"] == [{"config_name": "default", "data_files": "data/*/*.parquet"}]


@pytest.mark.parametrize("task", ["transfer", "insertion"])
def test_composition_and_split_come_from_the_attempts_table(copy_of, task):
    """Table I counts and the split's class counts equal those computed from meta/attempts.parquet."""
    root = copy_of(task)
    text = write_card(CardConfig(root=str(root))).read_text()
    attempts = pd.read_parquet(root / "meta" / "attempts.parquet")
    kept = attempts[attempts["kept"]]
    n_fs = int((~kept["gt_success"]).sum())
    assert f"| Attempts simulated | {len(attempts)} |" in text
    assert f"| False successes | {n_fs} |" in text
    assert f"| True successes | {len(kept) - n_fs} |" in text
    splits = json.loads((root / "meta" / "info.json").read_text())["splits"]
    for name, span in splits.items():
        start, end = map(int, span.split(":"))
        part = kept[(kept["episode_index"] >= start) & (kept["episode_index"] < end)]
        fs = int((~part["gt_success"]).sum())
        assert f"| {name} | {end - start} | `{span}` | {len(part) - fs} | {fs} |" in text


def test_thresholds_and_perturbations_are_read_not_typed(copy_of):
    """Changing the stored thresholds and perturbation changes the card; no labels says so."""
    root = copy_of("transfer")
    path = root / "meta" / "silentfail_build.json"
    record = json.loads(path.read_text())
    record["labels"]["GT_TRANSFER_POS_TOL_M"] = 0.0123
    record["config"]["perturbation"]["yaw_jitter_deg"] = 7.25
    path.write_text(json.dumps(record))
    text = write_card(CardConfig(root=str(root))).read_text()
    assert "within 0.0123 m of the left gripper" in text
    assert "| `GT_TRANSFER_POS_TOL_M` | 0.0123 | m |" in text
    assert "±7.25°" in text
    assert "GT_INSERT_DEPTH_TOL_M" not in text  # the other task's thresholds are left out
    del record["labels"]
    path.write_text(json.dumps(record))
    assert "did not record its label thresholds" in write_card(CardConfig(root=str(root))).read_text()


def test_baseline_results_and_noise_ladder_are_shown(copy_of, tmp_path):
    """Given a results.json in eval's shape, the card shows this dataset's rows and the noise ladder."""
    root = copy_of("transfer")

    def entry(dataset, detector, noise, fs_recall):
        metric = {"value": fs_recall, "low": fs_recall - 0.01, "high": fs_recall + 0.01}
        return {
            "dataset": dataset,
            "task": "transfer",
            "detector": detector,
            "noise": noise,
            "aggregated": {
                "n_test": 2,
                "fs_recall": metric,
                "auroc": {"value": None, "low": None, "high": None},
            },
        }

    results = {
        "noise_levels": [{"name": "clean"}, {"name": "0.03"}],
        "datasets": [{"name": "mine", "root": str(root)}, {"name": "other", "root": "/elsewhere"}],
        "per_task": [
            entry("mine", "proprio", "clean", 0.9712),
            entry("mine", "proprio", "0.03", 0.5521),
            entry("other", "proprio", "clean", 0.1111),
            {**entry("x", "vision", "clean", 0.2222), "task": "insertion"},
        ],
    }
    path = tmp_path / "results.json"
    path.write_text(json.dumps(results))
    text = write_card(CardConfig(root=str(root), results=str(path))).read_text()
    assert "| proprio | 0.971 [0.961, 0.981] |" in text
    assert "| proprio | 0.971 [0.961, 0.981] | 0.552 [0.542, 0.562] |" in text
    assert "0.111" not in text and "0.222" not in text  # another dataset's and another task's rows
    assert "AUROC" not in text.split("## Baseline results")[1].split("## Caveats")[0]  # all undefined


def test_datasets_load_dataset_reads_frames_with_both_labels(copy_of, tmp_path):
    """With its card, datasets.load_dataset(root, split="train") gives every frame with both labels."""
    import datasets

    root = copy_of("transfer")
    write_card(CardConfig(root=str(root)))
    frames = datasets.load_dataset(str(root), split="train", cache_dir=str(tmp_path / "hf_cache"))
    info = json.loads((root / "meta" / "info.json").read_text())
    assert frames.num_rows == info["total_frames"]
    assert {"robot_flag", "gt_success", "episode_index", "observation.state"} <= set(frames.column_names)
    table = frames.select_columns(["episode_index", "robot_flag", "gt_success"]).to_pandas()
    per_episode = table.groupby("episode_index").first()
    attempts = pd.read_parquet(root / "meta" / "attempts.parquet").query("kept").set_index("episode_index")
    assert per_episode["robot_flag"].all()
    assert (per_episode["gt_success"] == attempts.loc[per_episode.index, "gt_success"]).all()


def test_lerobot_dataset_loads_the_carded_dataset(copy_of):
    """LeRobotDataset(repo_id, root=root) loads the dataset with its card, labels included."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = copy_of("transfer")
    write_card(CardConfig(root=str(root)))
    dataset = LeRobotDataset("silentfail/aloha_transfer", root=root)
    assert dataset.num_episodes == N_EPISODES
    item = dataset[0]
    assert {"robot_flag", "gt_success", "observation.images.top"} <= set(item)


def test_missing_metadata_is_a_clear_error(copy_of, tmp_path):
    """A root without LeRobot metadata, or without the build record, raises FileNotFoundError."""
    with pytest.raises(FileNotFoundError, match="info.json"):
        gather(tmp_path)
    root = copy_of("transfer")
    (root / "meta" / "silentfail_build.json").unlink()
    with pytest.raises(FileNotFoundError, match="build record"):
        gather(root)


def test_cli_card_subcommand_writes_readme(copy_of, capsys):
    """`silentfail card --root DIR --repo-id` writes DIR/README.md with that repo id in its snippets."""
    import argparse

    root = copy_of("transfer")
    parser = argparse.ArgumentParser(prog="silentfail")
    cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["card", "--root", str(root), "--repo-id", "me/aloha"])
    assert args.func(args) == 0
    assert 'load_dataset("me/aloha", split="train")' in (root / "README.md").read_text()
    assert "README.md" in capsys.readouterr().out
