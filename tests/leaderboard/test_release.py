import hashlib
import json
import shutil

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from silentfail.eval.data.schema import read_parquet
from silentfail.eval.leaderboard.main_track.scoring import ScoreConfig, load_test_split, score_submission
from silentfail.eval.leaderboard.private_set.answer_key import load_answer_key
from silentfail.eval.leaderboard.private_set.leak_check import check_public_test
from silentfail.eval.leaderboard.private_set.release import ReleaseConfig, release


@pytest.fixture(scope="module")
def source(tiny_dataset):
    # Five episodes: three train, two test.
    return tiny_dataset("transfer", n_episodes=5)


@pytest.fixture(scope="module")
def released(source, tmp_path_factory):
    base = tmp_path_factory.mktemp("release")
    written = release(
        ReleaseConfig(root=str(source), out=str(base / "public"), answer_key=str(base / "key.json"))
    )
    return {k: type(base)(v) for k, v in written.items()}


def _frames(root):
    return pd.concat([read_parquet(p) for p in sorted(root.glob("data/*/*.parquet"))], ignore_index=True)


def test_public_test_has_no_label_anywhere(released):
    """gt_success is in no feature, data column, statistic or per-episode record; no attempts table."""
    test = released["test"]
    info = json.loads((test / "meta" / "info.json").read_text())
    assert "gt_success" not in info["features"] and "robot_flag" in info["features"]
    assert info["splits"] == {"test": f"0:{info['total_episodes']}"}
    assert "gt_success" not in _frames(test).columns
    assert "gt_success" not in json.loads((test / "meta" / "stats.json").read_text())
    for path in test.glob("meta/episodes/*/*.parquet"):
        assert not [c for c in pq.read_schema(path).names if "gt_success" in c]
    assert not (test / "meta" / "attempts.parquet").exists()
    record = json.loads((test / "meta" / "silentfail_build.json").read_text())
    assert "seed" not in record["config"]
    assert record["release"] == {
        "part": "test",
        "set": "split",
        "source": "silentfail/aloha_transfer",
        "labels": "withheld",
    }
    check_public_test(test)
    assert "withheld" in (test / "README.md").read_text()


def test_leftover_label_is_caught_by_the_check(released, tmp_path):
    """check_public_test names a label column that is put back, and an attempts table."""
    copy = shutil.copytree(released["test"], tmp_path / "copy")
    path = next(copy.glob("meta/episodes/*/*.parquet"))
    table = pq.read_table(path)
    pq.write_table(table.append_column("stats/gt_success/mean", pa.array([[0.0]] * table.num_rows)), path)
    with pytest.raises(ValueError, match="stats/gt_success/mean"):
        check_public_test(copy)
    shutil.copytree(released["test"], tmp_path / "copy2")
    (tmp_path / "copy2" / "meta" / "attempts.parquet").write_bytes(b"")
    with pytest.raises(ValueError, match="attempts"):
        check_public_test(tmp_path / "copy2")


def test_answer_key_and_public_test_reproduce_the_test_labels(source, released):
    """The key's labels are the labelled dataset's test labels, episode for episode, and each public test
    episode is the source episode the key maps it to."""
    truth = load_test_split(source)
    key = load_answer_key(released["answer_key"])
    content = json.loads(released["answer_key"].read_text())
    source_ids = [e["source_episode_index"] for e in content["episodes"]]
    assert source_ids == truth.episode_index.tolist()
    assert key.is_false_success.tolist() == truth.is_false_success.tolist()
    assert key.gt_success.tolist() == truth.gt_success.tolist()
    attempts = read_parquet(source / "meta" / "attempts.parquet").query("kept").set_index("episode_index")
    assert [e["failure_mode"] for e in content["episodes"]] == attempts.loc[
        source_ids, "failure_mode"
    ].tolist()
    public, labelled = _frames(released["test"]), _frames(source)
    for row in content["episodes"]:
        a = np.stack(public.loc[public.episode_index == row["episode_index"], "observation.state"])
        b = np.stack(labelled.loc[labelled.episode_index == row["source_episode_index"], "observation.state"])
        np.testing.assert_array_equal(a, b)


def test_public_datasets_load_with_lerobot_and_datasets(released, tmp_path):
    """Both parts load through LeRobotDataset (frames and video) and the test part through load_dataset."""
    from datasets import load_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    key = json.loads(released["answer_key"].read_text())
    test = LeRobotDataset(key["public_dataset"], root=released["test"])
    assert test.meta.total_episodes == len(key["episodes"])
    item = test[len(test) - 1]
    assert "observation.images.top" in item and "gt_success" not in item
    frames = load_dataset(str(released["test"]), split="train", cache_dir=str(tmp_path / "hf"))
    assert len(frames) == len(test) and "gt_success" not in frames.column_names
    assert released["test"].name == "aloha_transfer_test" and released["train"].name == "aloha_transfer_train"
    train = LeRobotDataset(key["public_dataset"].replace("_test", "_train"), root=released["train"])
    assert "gt_success" in train[0]
    train_info = json.loads((released["train"] / "meta" / "info.json").read_text())
    assert train_info["splits"] == {"train": f"0:{train.meta.total_episodes}"}
    attempts = read_parquet(released["train"] / "meta" / "attempts.parquet")
    assert sorted(attempts.episode_index) == list(range(train.meta.total_episodes))


def test_score_accepts_the_answer_key_in_place_of_root(released, tmp_path, capsys):
    """`silentfail score --answer-key` scores a submission on the public test episodes."""
    from silentfail.cli.main import main

    key = load_answer_key(released["answer_key"])
    rows = "".join(f"{e},{float(y)}\n" for e, y in zip(key.episode_index, key.is_false_success, strict=True))
    predictions = tmp_path / "det_transfer.csv"
    predictions.write_text("episode_index,score\n" + rows)
    result = score_submission(
        ScoreConfig(
            root="",
            answer_key=str(released["answer_key"]),
            predictions=str(predictions),
            out=str(tmp_path / "r.json"),
            n_resamples=200,
        )
    )
    assert result["dataset"]["fingerprint"] == key.fingerprint
    assert result["aggregated"]["accuracy"]["point"] == 1.0
    argv = ["score", "--answer-key", str(released["answer_key"]), "--predictions", str(predictions)]
    assert main([*argv, "--out", str(tmp_path / "cli.json"), "--n-resamples", "200"]) == 0


def test_existing_paths_and_a_published_key_are_refused(source, released, tmp_path):
    """An existing output or key is refused before anything is written; a key inside OUT is refused."""
    with pytest.raises(FileExistsError):
        release(
            ReleaseConfig(root=str(source), out=str(released["test"].parent), answer_key=str(tmp_path / "k"))
        )
    with pytest.raises(FileExistsError):
        release(
            ReleaseConfig(root=str(source), out=str(tmp_path / "o"), answer_key=str(released["answer_key"]))
        )
    assert not (tmp_path / "o").exists()
    with pytest.raises(ValueError, match="outside out"):
        ReleaseConfig(root=str(source), out=str(tmp_path / "o"), answer_key=str(tmp_path / "o" / "key.json"))


def _flip_labels(root):
    """Invert every gt_success in a copied dataset: its frames, per-episode statistics and attempts."""
    for path in root.glob("data/*/*.parquet"):
        table = pq.read_table(path)
        i = table.schema.get_field_index("gt_success")
        pq.write_table(table.set_column(i, "gt_success", pc.invert(table.column(i))), path)
    for path in root.glob("meta/episodes/*/*.parquet"):
        # Column by column, so that the file keeps the schema and metadata its writer gave it: the same
        # build with other labels differs in these values only.
        table = pq.read_table(path)
        for i, field in enumerate(table.schema):
            if field.name.startswith("stats/gt_success/") and not field.name.endswith(("/std", "/count")):
                values = [(1 - np.asarray(v, dtype=float)).tolist() for v in table.column(i).to_pylist()]
                table = table.set_column(i, field, pa.array(values, type=field.type))
        pq.write_table(table, path)
    attempts = read_parquet(root / "meta" / "attempts.parquet")
    attempts["gt_success"] = ~attempts["gt_success"].astype(bool)
    attempts.to_parquet(root / "meta" / "attempts.parquet", index=False)


def _digest(root):
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.mark.slow
def test_public_test_does_not_depend_on_the_labels(source, released, tmp_path):
    """Releasing a copy whose labels are all inverted gives a byte-identical public test dataset and a
    different answer key: no file a reader gets depends on the withheld labels."""
    flipped = shutil.copytree(source, tmp_path / "flipped")
    _flip_labels(flipped)
    assert load_test_split(flipped).gt_success.tolist() != load_test_split(source).gt_success.tolist()
    written = release(
        ReleaseConfig(root=str(flipped), out=str(tmp_path / "public"), answer_key=str(tmp_path / "key.json"))
    )
    assert _digest(type(tmp_path)(written["test"])) == _digest(released["test"])
    assert (
        load_answer_key(written["answer_key"]).fingerprint
        != load_answer_key(released["answer_key"]).fingerprint
    )


def test_preflight_takes_the_release_train_part_for_its_train_split(released):
    """A release's <repo>_train holds only a train split: the train-root check asks for that one, and
    the full check (a train and a test split) names the split it lacks."""
    from silentfail.eval.data.verify import preflight

    preflight(released["train"], splits=("train",))
    with pytest.raises(ValueError, match="must give a non-empty 'test' split"):
        preflight(released["train"])
