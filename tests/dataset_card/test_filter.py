import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from dataset_card import cli
from dataset_card.filter import FilterConfig, episodes_arg, filter_dataset

N_EPISODES = 5


@pytest.fixture(scope="module")
def source(tiny_dataset):
    return tiny_dataset("transfer", n_episodes=N_EPISODES)


def _frames(root):
    columns = ["episode_index", "frame_index", "observation.state"]
    parts = [
        pq.read_table(p, columns=columns).to_pandas() for p in sorted(Path(root).glob("data/*/*.parquet"))
    ]
    return pd.concat(parts).sort_values(["episode_index", "frame_index"])


def _predictions(tmp_path, scores: dict[int, float]):
    path = tmp_path / "predictions.csv"
    path.write_text("episode_index,score\n" + "".join(f"{e},{s}\n" for e, s in scores.items()))
    return path


def test_filter_drops_flagged_episodes_and_keeps_the_rest(source, tmp_path):
    """The new dataset holds exactly the unflagged episodes, renumbered in order, data unchanged."""
    out = tmp_path / "clean"
    scores = {0: 0.1, 1: 0.9, 2: 0.2, 3: 0.5}  # 3 sits at the threshold and goes; 4 is unscored and stays
    result = filter_dataset(
        FilterConfig(root=str(source), predictions=str(_predictions(tmp_path, scores)), out=str(out))
    )
    assert result.kept == [0, 2, 4] and result.removed == [1, 3] and result.n_unscored == 1
    assert episodes_arg(result.kept) == "[0,2,4]"
    old, new = _frames(source), _frames(out)
    for new_index, old_index in enumerate(result.kept):
        a = np.stack(old[old["episode_index"] == old_index]["observation.state"].to_numpy())
        b = np.stack(new[new["episode_index"] == new_index]["observation.state"].to_numpy())
        np.testing.assert_array_equal(a, b)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 3
    source_test = json.loads((source / "meta" / "info.json").read_text())["splits"]["test"]
    n_test_kept = sum(int(source_test.split(":")[0]) <= i for i in result.kept)
    assert info["splits"]["test"] == f"{3 - n_test_kept}:3"
    record = json.loads((out / "meta" / "silentfail_filter.json").read_text())
    assert record["removed_source_episodes"] == [1, 3]


def test_filter_refuses_an_existing_output(source, tmp_path):
    """An existing output directory is refused and left untouched."""
    out = tmp_path / "clean"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError):
        filter_dataset(
            FilterConfig(root=str(source), predictions=str(_predictions(tmp_path, {0: 0.9})), out=str(out))
        )
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


@pytest.mark.parametrize(
    ("scores", "message"),
    [
        ({0: 0.1, 1: 0.2}, "nothing would be removed"),
        (dict.fromkeys(range(N_EPISODES), 0.9), "nothing would be left"),
        ({0: 0.9, 99: 0.1}, "are not in"),
        ({0: 1.5}, "probability in"),
    ],
)
def test_filter_rejects_bad_requests_before_writing(source, tmp_path, scores, message):
    """Nothing to remove, nothing left, unknown episodes or bad scores fail before anything is written."""
    out = tmp_path / "clean"
    with pytest.raises(ValueError, match=message):
        filter_dataset(
            FilterConfig(root=str(source), predictions=str(_predictions(tmp_path, scores)), out=str(out))
        )
    assert not out.exists()


def test_cli_filter_prints_kept_episodes_last(source, tmp_path, capsys):
    """`silentfail filter` prints a summary and, last, the kept list in --dataset.episodes form."""
    import argparse

    parser = argparse.ArgumentParser(prog="silentfail")
    cli.register(parser.add_subparsers(dest="command"))
    pred = _predictions(tmp_path, {1: 0.7})
    args = parser.parse_args(
        ["filter", "--root", str(source), "--predictions", str(pred), "--out", str(tmp_path / "clean")]
    )
    assert args.func(args) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == "[0,2,3,4]"


@pytest.mark.slow
def test_act_trains_on_filtered_dataset(source, tmp_path):
    """lerobot-train runs two ACT steps on CPU on a filtered tiny dataset."""
    out = tmp_path / "clean"
    filter_dataset(
        FilterConfig(
            root=str(source),
            predictions=str(_predictions(tmp_path, {1: 0.9})),
            out=str(out),
            repo_id="silentfail/tiny_clean",
        )
    )
    # The lerobot-train of the interpreter running the tests, not whichever is first on PATH.
    sibling = Path(sys.executable).parent / "lerobot-train"
    train = str(sibling) if sibling.exists() else shutil.which("lerobot-train")
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "HF_LEROBOT_HOME": str(tmp_path / "lerobot_home"),
        "WANDB_MODE": "disabled",
    }
    command = [
        train,
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.pretrained_backbone_weights=null",
        "--policy.push_to_hub=false",
        "--steps=2",
        "--batch_size=2",
        "--num_workers=0",
        "--log_freq=1",
        "--save_checkpoint=false",
        "--wandb.enable=false",
        "--dataset.repo_id=silentfail/tiny_clean",
        f"--dataset.root={out}",
        f"--output_dir={tmp_path / 'train'}",
    ]
    run = subprocess.run(command, env=env, capture_output=True, text=True, timeout=900)
    log = run.stdout + run.stderr
    assert run.returncode == 0, log[-3000:]
    assert "step:2" in log and f"dataset.num_episodes={N_EPISODES - 1}" in log
