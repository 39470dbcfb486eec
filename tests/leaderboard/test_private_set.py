"""The private test set: a build from a secret seed, released whole without its labels.

The bar these tests hold the public files to: every byte a reader gets is a function of the observable
recording (joint state, velocity, effort, action, the camera video and the robot's own flag), of each
episode's position, and of the public settings, and of nothing else. Then, given the frames a detector
is meant to see, the public files are independent of the labels, of the seed and of the privileged
state, whatever their number: the per-episode metadata can differ between true and false successes only
where the observed frames do, which is the detection task itself. On four episodes a classifier test
could show nothing, so each part of the bar is checked directly:

* no secret: the seed (its digits and its bytes), the source's path and its build record appear in no
  public file's bytes or name, and no JSON key names a private setting;
* no privileged column: only public features, no attempts table, no attempts-table column (attempt
  index, perturbation draws, outcomes, final poses, failure mode) by name, by value or as the bytes of
  its float64 values;
* every per-episode record is constant, an exact affine function of the episode's position (and the
  positions follow the build's order, not the labels), or a statistic of a public feature that is
  recomputed from the public frames (the camera's from the decoded video, to the codec's error);
* counterfactual: a copy of the build whose labels are inverted and whose seed, attempt indices,
  perturbation draws, outcomes and failure modes are all changed, while its frames stay, releases to
  byte-identical public files.
"""

import hashlib
import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from silentfail.eval.data.schema import read_parquet
from silentfail.eval.leaderboard.main_track.scoring import ScoreConfig, score_submission
from silentfail.eval.leaderboard.private_set.answer_key import load_answer_key
from silentfail.eval.leaderboard.private_set.leak_check import PUBLIC_FEATURES, check_public_test
from silentfail.eval.leaderboard.private_set.release import ReleaseConfig, release
from silentfail.eval.leaderboard.private_set.source import MIN_SECRET_SEED

from .test_release import _flip_labels

# A secret seed as an operator draws one (secrets.randbits(128)); its four kept episodes hold one true
# and three false successes, so both classes are present.
SECRET_SEED = 271828182845904523536028747135266249775
N_EPISODES = 4
# The camera's statistics are computed from the raw frames, the video is h264 at CRF 23: their per-channel
# means agree to about 0.001 and their standard deviations to about 0.004 (on LeRobot's 0-1 scale).
VIDEO_STAT_TOL = 0.01


@pytest.fixture(scope="module")
def private_build(tiny_dataset):
    return tiny_dataset("transfer", n_episodes=N_EPISODES, seed=SECRET_SEED)


@pytest.fixture(scope="module")
def public_build(tiny_dataset):
    # The published dataset whose settings the private set shares (the one test_release cuts).
    return tiny_dataset("transfer", n_episodes=5)


@pytest.fixture(scope="module")
def released(private_build, public_build, tmp_path_factory):
    base = tmp_path_factory.mktemp("private_release")
    written = release(
        ReleaseConfig(
            root=str(private_build),
            out=str(base / "public"),
            answer_key=str(base / "keys" / "transfer.json"),
            test_set=True,
            regime_of=str(public_build),
        )
    )
    return {"out": base / "public", **{k: Path(v) for k, v in written.items()}}


def _public_files(released):
    return sorted(p for p in released["out"].rglob("*") if p.is_file())


def _episodes(root):
    frames = [read_parquet(p) for p in sorted(root.glob("meta/episodes/*/*.parquet"))]
    return pd.concat(frames, ignore_index=True).sort_values("episode_index", ignore_index=True)


def _frames(root):
    return pd.concat([read_parquet(p) for p in sorted(root.glob("data/*/*.parquet"))], ignore_index=True)


def _kept_attempts(build):
    attempts = read_parquet(build / "meta" / "attempts.parquet")
    return attempts[attempts["kept"].astype(bool)].sort_values("episode_index", ignore_index=True)


def _flat(value) -> np.ndarray:
    """A per-episode cell (a number, or arrays of arrays as parquet returns them) as a float vector."""
    if isinstance(value, np.ndarray) and value.dtype == object:
        return np.concatenate([_flat(v) for v in value])
    return np.asarray(value, dtype=float).ravel()


def _json_keys(value):
    if isinstance(value, dict):
        return set(value) | {k for v in value.values() for k in _json_keys(v)}
    if isinstance(value, list):
        return {k for v in value for k in _json_keys(v)}
    return set()


def test_whole_build_is_one_label_free_test_set(private_build, released):
    """Every episode of the build, in build order, is in one test dataset with no train part; the key
    holds their labels and both classes are present."""
    assert sorted(p.name for p in released["out"].iterdir()) == ["aloha_transfer_private_test"]
    assert "train" not in released
    test = released["test"]
    info = json.loads((test / "meta" / "info.json").read_text())
    assert info["splits"] == {"test": f"0:{N_EPISODES}"} and info["total_episodes"] == N_EPISODES
    key = json.loads(released["answer_key"].read_text())
    assert key["public_dataset"] == "silentfail/aloha_transfer_private_test"
    assert [e["episode_index"] for e in key["episodes"]] == list(range(N_EPISODES))
    assert [e["source_episode_index"] for e in key["episodes"]] == list(range(N_EPISODES))
    kept = _kept_attempts(private_build)
    assert [e["gt_success"] for e in key["episodes"]] == kept["gt_success"].astype(bool).tolist()
    assert {e["gt_success"] for e in key["episodes"]} == {True, False}
    record = json.loads((test / "meta" / "silentfail_build.json").read_text())
    assert record["release"] == {
        "part": "test",
        "set": "private",
        "same_settings_as": "silentfail/aloha_transfer",
        "labels": "withheld",
    }
    card = (test / "README.md").read_text()
    assert "private test set" in card and "`silentfail/aloha_transfer`" in card
    check_public_test(test)


def test_no_public_file_holds_the_seed_the_path_or_the_build_record(private_build, released):
    """Neither the seed (decimal digits, 128-bit and 64-bit little-endian bytes), nor the source's path,
    nor its build record (bytes or config) is in any public file's bytes or name; no JSON key is a
    private setting."""
    private_record = (private_build / "meta" / "silentfail_build.json").read_bytes()
    config = json.loads(private_record)["config"]
    assert config["seed"] == SECRET_SEED >= MIN_SECRET_SEED
    needles = {
        "seed digits": str(SECRET_SEED).encode(),
        "seed 128-bit": SECRET_SEED.to_bytes(16, "little"),
        "seed 64-bit": (SECRET_SEED % 2**64).to_bytes(8, "little"),
        "source path": str(private_build).encode(),
        "build record": private_record,
        "build config": json.dumps(config).encode(),
    }
    files = _public_files(released)
    assert len(files) >= 7
    for path in files:
        data, name = path.read_bytes(), path.relative_to(released["out"]).as_posix().encode()
        for what, needle in needles.items():
            assert needle not in data and needle not in name, f"{path} holds the {what}"
        if path.suffix == ".json":
            keys = _json_keys(json.loads(data))
            assert not keys & {"seed", "root", "workers", "backend", "ray_address", "pin_workers"}, path


def test_no_attempts_table_outcome_or_privileged_column(private_build, released):
    """Only public features and LeRobot's own files; no attempts-table column (attempt index,
    perturbation draw, outcome, final pose, failure mode) by name, by per-episode value or as the
    float64 bytes of its values."""
    test = released["test"]
    info = json.loads((test / "meta" / "info.json").read_text())
    assert set(info["features"]) == set(PUBLIC_FEATURES)
    assert set(_frames(test).columns) == set(info["features"]) - {"observation.images.top"}
    assert not (test / "meta" / "attempts.parquet").exists()
    kept = _kept_attempts(private_build)
    private_columns = set(kept.columns) - {"kept", "episode_index", "robot_flag"}
    assert {"attempt_index", "object_friction", "object_x_m", "outcome_object_height_m"} <= private_columns
    public_names = set(info["features"]) | set(json.loads((test / "meta" / "stats.json").read_text()))
    for path in test.rglob("*.parquet"):
        public_names |= set(pq.read_schema(path).names)
    public_names |= {p.relative_to(test).as_posix() for p in test.rglob("*")}
    for column in sorted(private_columns):
        assert not [n for n in public_names if column in n], column
    episodes = _episodes(test)
    per_episode = {}
    for column in episodes.columns:
        try:
            values = np.stack([_flat(v) for v in episodes[column]])
        except (TypeError, ValueError):
            continue  # the task's text
        per_episode.update({f"{column}[{j}]": values[:, j] for j in range(values.shape[1])})
    blobs = [p.read_bytes() for p in _public_files(released)]
    for column in sorted(private_columns):
        values = kept[column].to_numpy()
        if values.dtype.kind != "f" or np.ptp(values) == 0 or column == "physics_s":
            continue  # a constant (the nominal height) or a timing carries nothing of one episode
        matches = [name for name, col in per_episode.items() if np.allclose(col, values, atol=1e-6)]
        assert not matches, f"{column} is published as {matches}"
        for value in values:
            assert not any(struct.pack("<d", value) in blob for blob in blobs), f"{column} = {value!r}"


def test_episode_records_are_bookkeeping_or_statistics_of_the_published_frames(released):
    """Each meta/episodes column is constant, an exact affine function of the episode's position, or
    a statistic of a public feature equal to its recomputation from the public frames (the camera's from
    the decoded video): none can tell a true from a false success beyond what the frames show."""
    import av
    from lerobot.datasets.compute_stats import compute_episode_stats

    test = released["test"]
    features = json.loads((test / "meta" / "info.json").read_text())["features"]
    episodes, frames = _episodes(test), _frames(test)
    position = np.arange(len(episodes), dtype=float)
    assert episodes["episode_index"].tolist() == position.tolist()
    checked = set()
    for column in episodes.columns:
        if column.startswith("stats/"):
            continue
        values = episodes[column].tolist()
        if all(np.array_equal(v, values[0]) for v in values):
            checked.add(column)
            continue
        numeric = np.asarray(values, dtype=float)
        slope = numeric[1] - numeric[0]
        np.testing.assert_allclose(numeric, numeric[0] + slope * position, rtol=0, atol=1e-9, err_msg=column)
        checked.add(column)
    numeric_features = {k: v for k, v in features.items() if v["dtype"] != "video"}
    for _, row in episodes.iterrows():
        rows = frames[frames["episode_index"] == row["episode_index"]]
        arrays = {
            k: np.stack(rows[k].to_numpy()) if isinstance(rows[k].iloc[0], np.ndarray) else rows[k].to_numpy()
            for k in numeric_features
        }
        for feature, stats in compute_episode_stats(arrays, numeric_features).items():
            for name, value in stats.items():
                column = f"stats/{feature}/{name}"
                stored = np.asarray(row[column], dtype=float).ravel()
                np.testing.assert_allclose(stored, np.ravel(value), rtol=1e-6, atol=1e-6, err_msg=column)
                checked.add(column)
    camera = "observation.images.top"
    video = next(test.glob(f"videos/{camera}/*/*.mp4"))
    with av.open(str(video)) as container:
        decoded = [(f.time, f.to_ndarray(format="rgb24")) for f in container.decode(video=0)]
    times = np.array([t for t, _ in decoded])
    pixels = np.stack([image for _, image in decoded]).astype(float) / 255
    for _, row in episodes.iterrows():
        start, stop = row[f"videos/{camera}/from_timestamp"], row[f"videos/{camera}/to_timestamp"]
        mine = pixels[(times >= start - 1e-6) & (times < stop - 1e-6)]
        assert len(mine) == row["length"]
        for name, value in (("mean", mine.mean(axis=(0, 1, 2))), ("std", mine.std(axis=(0, 1, 2)))):
            stored = _flat(row[f"stats/{camera}/{name}"])
            np.testing.assert_allclose(stored, value, atol=VIDEO_STAT_TOL, err_msg=name)
    # The camera's other statistics (min, max, quantiles, count) are on the same pixels.
    checked |= {c for c in episodes.columns if c.startswith(f"stats/{camera}/")}
    assert checked == set(episodes.columns)


def _scramble_private_state(root: Path) -> None:
    """Change everything private of a copied build but its frames: labels, seed, attempts' values."""
    _flip_labels(root)
    path = root / "meta" / "silentfail_build.json"
    record = json.loads(path.read_text())
    record["config"]["seed"] = SECRET_SEED + 1
    path.write_text(json.dumps(record, indent=2))
    path = root / "meta" / "attempts.parquet"
    attempts = read_parquet(path)
    for column in attempts.columns:
        if column in ("kept", "episode_index", "robot_flag", "gt_success"):
            continue
        kind = attempts[column].dtype.kind
        if kind == "f":
            attempts[column] = attempts[column] * 1.5 + 0.25
        elif kind in "iu":
            attempts[column] = attempts[column] + 1000
        elif kind == "b":
            attempts[column] = ~attempts[column]
        elif column == "failure_mode":
            attempts[column] = np.where(attempts["gt_success"], "none", "dropped")
    attempts.to_parquet(path, index=False)


def _digest(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.mark.slow
def test_public_files_depend_on_nothing_private(private_build, public_build, released, tmp_path):
    """A copy of the build with inverted labels and a different seed, attempt indices, perturbation
    draws, outcomes and failure modes releases to byte-identical public files, and another answer key."""
    copy = shutil.copytree(private_build, tmp_path / "other")
    _scramble_private_state(copy)
    written = release(
        ReleaseConfig(
            root=str(copy),
            out=str(tmp_path / "public"),
            answer_key=str(tmp_path / "key.json"),
            test_set=True,
            regime_of=str(public_build),
        )
    )
    assert _digest(tmp_path / "public") == _digest(released["out"])
    original, other = load_answer_key(released["answer_key"]), load_answer_key(written["answer_key"])
    assert other.gt_success.tolist() == (~original.gt_success).tolist()
    assert other.fingerprint != original.fingerprint


def test_score_against_the_private_key(released, tmp_path):
    """`silentfail score --answer-key` scores a submission on the private test set."""
    from silentfail.cli.main import main

    key = load_answer_key(released["answer_key"])
    rows = "".join(f"{e},{float(y)}\n" for e, y in zip(key.episode_index, key.is_false_success, strict=True))
    predictions = tmp_path / "det_transfer.csv"
    predictions.write_text("episode_index,score\n" + rows)
    config = ScoreConfig(
        root="",
        answer_key=str(released["answer_key"]),
        predictions=str(predictions),
        out=str(tmp_path / "r.json"),
        n_resamples=200,
    )
    result = score_submission(config)
    assert result["dataset"]["fingerprint"] == key.fingerprint
    assert result["aggregated"]["balanced_accuracy"]["point"] == 1.0
    argv = ["score", "--answer-key", str(released["answer_key"]), "--predictions", str(predictions)]
    assert main([*argv, "--out", str(tmp_path / "cli.json"), "--n-resamples", "200"]) == 0


def test_unsafe_test_sets_are_refused_before_anything_is_written(
    private_build, public_build, released, tmp_path
):
    """A seed below 2**63, a build whose settings or label definitions differ from the public
    dataset's, or one with its seed, is refused, and nothing is written; regime_of needs test_set."""
    base = {"out": str(tmp_path / "o"), "answer_key": str(tmp_path / "k.json"), "test_set": True}
    with pytest.raises(ValueError, match=r"2\*\*63"):
        release(ReleaseConfig(root=str(public_build), **base))
    record = json.loads((public_build / "meta" / "silentfail_build.json").read_text())
    for change, message in (
        ({"image_size": [96, 128]}, "differ in image_size"),
        ({"perturbation": {**record["config"]["perturbation"], "slip": True}}, "differ in perturbation"),
        ({"seed": SECRET_SEED}, "has the seed of"),
    ):
        other = tmp_path / "regime" / next(iter(change))
        (other / "meta").mkdir(parents=True)
        changed = {**record, "config": {**record["config"], **change}}
        (other / "meta" / "silentfail_build.json").write_text(json.dumps(changed))
        with pytest.raises(ValueError, match=message):
            release(ReleaseConfig(root=str(private_build), regime_of=str(other), **base))
    assert not (tmp_path / "o").exists() and not (tmp_path / "k.json").exists()
    with pytest.raises(ValueError, match="regime_of is for a test-set release"):
        ReleaseConfig(root=str(private_build), out=base["out"], answer_key=base["answer_key"], regime_of="x")


def test_check_refuses_a_privileged_column_and_a_secret(released, tmp_path):
    """check_public_test names a feature that is not public, a per-episode column that summarises none,
    and a secret found in a file's bytes."""
    test = released["test"]
    copy = shutil.copytree(test, tmp_path / "feature")
    info = json.loads((copy / "meta" / "info.json").read_text())
    info["features"]["observation.environment_state"] = {"dtype": "float32", "shape": [7], "names": None}
    (copy / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match="observation.environment_state are not public"):
        check_public_test(copy)
    copy = shutil.copytree(test, tmp_path / "column")
    path = next(copy.glob("meta/episodes/*/*.parquet"))
    table = pq.read_table(path)
    pq.write_table(table.append_column("stats/object_pose/mean", table.column("length")), path)
    with pytest.raises(ValueError, match="stats/object_pose/mean summarise no public feature"):
        check_public_test(copy)
    copy = shutil.copytree(test, tmp_path / "secret")
    with (copy / "README.md").open("a") as f:
        f.write(f"\nbuilt with seed {SECRET_SEED}\n")
    with pytest.raises(ValueError, match="README.md holds a secret"):
        check_public_test(copy, [str(SECRET_SEED)])
