"""Tiny real builds: read back by both loaders, deterministic, resumable after SIGKILL, safe on bad input."""

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest

from silentfail.builder.attempts import AttemptSpec, run_attempt
from silentfail.builder.build import build, check_encoder, simulate_rows
from silentfail.builder.config import BuildConfig, PerturbationConfig, SimulateConfig
from silentfail.builder.sim.labels import FAILURE_MODES, gt_criteria
from silentfail.contract import ATTEMPTS_FILE, BUILD_RECORD_FILE, EPISODE_FRAMES, JOINT_NAMES
from silentfail.eval.data.schema import read_parquet
from tests.commands import silentfail, tiny_build

TASKS = ["transfer", "insertion"]


def _data_frames(root: Path) -> pd.DataFrame:
    files = sorted((root / "data").rglob("*.parquet"))
    return pd.concat([read_parquet(f) for f in files], ignore_index=True)


@pytest.mark.parametrize("task", TASKS)
def test_tiny_build_reads_back_through_lerobot(tiny_dataset, task):
    """LeRobotDataset loads the build; every episode has 400 frames, labels on every frame, frames decode."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tiny_dataset(task)
    ds = LeRobotDataset(f"silentfail/aloha_{task}", root=root)
    assert ds.num_episodes == 3 and ds.num_frames == 3 * EPISODE_FRAMES
    assert ds.meta.robot_type == "aloha" and ds.fps == 50
    assert ds.meta.features["observation.state"]["names"] == list(JOINT_NAMES)
    item = ds[EPISODE_FRAMES + 17]
    assert item["observation.images.top"].shape == (3, 48, 64)
    assert float(item["observation.images.top"].max()) > 0.1  # a real picture, not a black frame
    assert bool(item["robot_flag"])  # only flagged successes are kept
    assert ds.meta.info["splits"] == {"train": "0:2", "test": "2:3"}


@pytest.mark.parametrize("task", TASKS)
def test_tiny_build_reads_back_through_datasets(tiny_dataset, task):
    """The `datasets` parquet loader sees per-frame rows with both labels, constant within an episode."""
    import datasets

    root = tiny_dataset(task)
    files = sorted(str(p) for p in (root / "data").rglob("*.parquet"))
    table = datasets.load_dataset("parquet", data_files=files, split="train").to_pandas()
    assert len(table) == 3 * EPISODE_FRAMES
    per_episode = table.groupby("episode_index")
    assert (per_episode.size() == EPISODE_FRAMES).all()
    assert (per_episode["gt_success"].nunique() == 1).all()
    assert table["robot_flag"].all()
    for column in table.columns:
        assert not column.startswith(("object", "final_", "nominal", "outcome_")), (
            column
        )  # no privileged columns


@pytest.mark.parametrize("task", TASKS)
def test_lerobot_outcome_columns_mark_the_last_frame(tiny_dataset, task):
    """next.done is true on the last frame only; next.success is the robot's flag there, false before."""
    table = _data_frames(tiny_dataset(task))
    last = table["frame_index"] == EPISODE_FRAMES - 1
    assert (table["next.done"] == last).all()
    assert (table.loc[last, "next.success"] == table.loc[last, "robot_flag"]).all()
    assert not table.loc[~last, "next.success"].any()


def test_image_stats_count_every_frame(tiny_dataset):
    """Each episode's image statistics count all 400 frames, on lerobot's 0-1 scale."""
    root = tiny_dataset("transfer")
    episodes = pd.concat(read_parquet(f) for f in sorted((root / "meta" / "episodes").rglob("*.parquet")))
    per_frame = 48 * 64  # below lerobot's downsampling threshold
    assert [int(c[0]) for c in episodes["stats/observation.images.top/count"]] == [
        EPISODE_FRAMES * per_frame
    ] * 3
    stats = json.loads((root / "meta" / "stats.json").read_text())["observation.images.top"]
    means, maxima = [v[0][0] for v in stats["mean"]], [v[0][0] for v in stats["max"]]
    assert min(means) > 0.0 and max(maxima) <= 1.0 and all(m < x for m, x in zip(means, maxima, strict=True))


@pytest.mark.parametrize("task", TASKS)
def test_attempts_table_accounts_for_every_attempt(tiny_dataset, task):
    """The attempts table lists every attempt, kept or not, with its labels and privileged pose."""
    root = tiny_dataset(task)
    attempts = read_parquet(root / ATTEMPTS_FILE)
    assert list(attempts["attempt_index"]) == list(range(len(attempts)))
    kept = attempts[attempts["kept"]]
    assert list(kept["episode_index"]) == [0, 1, 2]
    assert kept["robot_flag"].all()
    assert (attempts.loc[~attempts["kept"], "robot_flag"] == False).all()  # noqa: E712
    data = _data_frames(root).groupby("episode_index")["gt_success"].first()
    assert list(data.values) == list(kept["gt_success"].values)
    for column in (
        "object_friction",
        "object_yaw_rad",
        "failure_mode",
        "final_object_z_m",
        "final_left_tool_x_m",
    ):
        assert column in attempts.columns


@pytest.mark.parametrize("task", TASKS)
def test_physics_only_rows_are_the_builds_attempts(tiny_dataset, task):
    """simulate_rows over a build's attempts gives its attempts table's labels, attempt for attempt:
    labels are a function of the seed, so a study can re-derive them without the dataset."""
    root = tiny_dataset(task)
    attempts = read_parquet(root / ATTEMPTS_FILE)
    rows = simulate_rows(
        SimulateConfig(task=task, n_attempts=len(attempts), seed=0, workers=1), progress=False
    )
    assert [r["attempt_index"] for r in rows] == list(attempts["attempt_index"])
    for column in ("robot_flag", "gt_success", "failure_mode"):
        assert [r[column] for r in rows] == list(attempts[column]), column


def _derive(table: pd.DataFrame, criteria: list[dict]) -> pd.Series:
    """gt_success from the published criteria alone: the conjunction of every column's condition."""
    ok = pd.Series(True, index=table.index)
    for c in criteria:
        values = table[c["column"]]
        ok &= values <= c["tolerance"] if c["op"] == "<=" else values >= c["tolerance"]
    return ok


@pytest.mark.parametrize("task", TASKS)
def test_gt_criteria_rederive_every_label_of_the_release(tiny_dataset, task):
    """A reader who has only meta/ re-derives gt_success of every flagged attempt from gt_criteria and the
    outcome columns; the kept episodes are settled (gt_success_later agrees)."""
    root = tiny_dataset(task)
    attempts = read_parquet(root / ATTEMPTS_FILE)
    criteria = json.loads((root / BUILD_RECORD_FILE).read_text())["gt_criteria"]
    assert {c["column"] for c in criteria} <= set(attempts.columns)
    flagged = attempts[attempts["robot_flag"]]
    assert (_derive(flagged, criteria) == flagged["gt_success"]).all()
    kept = attempts[attempts["kept"]]
    assert (kept["gt_success_later"] == kept["gt_success"]).all()


def test_gt_criteria_rederive_both_classes():
    """Over perturbed insertion attempts with both outcomes, the criteria give back gt_success exactly, and
    each failure is named after what happened."""
    spec = AttemptSpec("insertion", 42, PerturbationConfig.default("insertion"), "nominal")
    rows = pd.DataFrame([run_attempt(spec, i, keep_record=False).row for i in range(12)])
    assert rows["gt_success"].any() and not rows["gt_success"].all(), rows["failure_mode"].tolist()
    assert (_derive(rows, gt_criteria("insertion")) == rows["gt_success"]).all()
    assert set(rows.loc[~rows["gt_success"], "failure_mode"]) <= {"dropped", "not_inserted", "not_seated"}


def _cfg(root, **kw):
    return BuildConfig(
        **{
            "task": "transfer",
            "root": str(root),
            "n_episodes": 2,
            "seed": 0,
            "image_size": "32x48",
            "workers": 2,
            **kw,
        }
    )


def test_same_command_twice_gives_identical_data(tmp_path, tiny_dataset):
    """Two builds of one config write identical data parquet, whatever the worker count."""
    a, b = tmp_path / "a", tmp_path / "b"
    build(_cfg(a), progress=False)
    build(_cfg(b, workers=1), progress=False)
    pd.testing.assert_frame_equal(_data_frames(a), _data_frames(b))
    assert build(_cfg(a), progress=False)["status"] == "complete"


def test_resume_after_sigkill_matches_an_uninterrupted_build(tmp_path):
    """A build killed mid-way (SIGKILL to its process group) and rerun ends with the same data."""
    ref, killed = tmp_path / "ref", tmp_path / "killed"
    build(_cfg(ref, n_episodes=4), progress=False)
    cmd = tiny_build(killed, "--workers", "2", episodes=4)
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    shards = killed / ".work" / "shards"
    deadline = time.time() + 240
    # Kill once the physics phase is done and shard writing has begun.
    while time.time() < deadline and not (shards.exists() and any(shards.iterdir())):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert (killed / ".work").exists(), "the build finished before it could be killed"
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pd.testing.assert_frame_equal(_data_frames(ref), _data_frames(killed))
    assert not (killed / ".work").exists()
    ref_attempts, new_attempts = read_parquet(ref / ATTEMPTS_FILE), read_parquet(killed / ATTEMPTS_FILE)
    pd.testing.assert_frame_equal(
        ref_attempts.drop(columns="physics_s"), new_attempts.drop(columns="physics_s")
    )


def _cli(*args):
    return subprocess.run(silentfail(*args), capture_output=True, text=True)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["build", "--task", "stack", "--root", "{tmp}/x"], "task must be one of"),
        (["build", "--task", "transfer", "--episodes", "0", "--root", "{tmp}/x"], "n_episodes must be"),
        (
            ["build", "--task", "transfer", "--image-size", "480by640", "--root", "{tmp}/x"],
            "image_size must be HxW",
        ),
        (["build", "--task", "transfer", "--root", "/proc/silentfail"], "cannot write root"),
        (["simulate", "--task", "transfer", "--episodes", "-3"], "n_attempts must be"),
        (
            ["build", "--task", "transfer", "--image-size", "97x129", "--root", "{tmp}/x"],
            "even height and width",
        ),
        (["build", "--task", "transfer", "--image-size", "8x8", "--root", "{tmp}/x"], "between 16x16 and"),
        (["build", "--task", "transfer", "--vcodec", "av1", "--root", "{tmp}/x"], "vcodec must be one of"),
        (
            [
                "build",
                "--task",
                "transfer",
                "--vcodec",
                "libsvtav1",
                "--image-size",
                "16x16",
                "--root",
                "{tmp}/x",
            ],
            "vcodec 'libsvtav1' cannot encode 16x16 frames here: the encoder crashed (SIGFPE)",
        ),
        (
            ["build", "--task", "transfer", "--address", "auto", "--root", "{tmp}/x"],
            "ray_address is for backend",
        ),
        (
            ["build", "--task", "transfer", "--friction", "0.5,1,2", "--root", "{tmp}/x"],
            "friction must be LOW,HIGH",
        ),
        (
            ["build", "--task", "transfer", "--jitter-m", "0.5", "--root", "{tmp}/x"],
            "planar_jitter_m must be in",
        ),
        (["build", "--task", "transfer", "--workers", "-1", "--root", "{tmp}/x"], "workers must be"),
        (["build", "--task", "transfer", "--seed", "-1", "--root", "{tmp}/x"], "seed must be"),
        (["build", "--task", "transfer", "--root", "{tmp}/file"], "exists and is not a directory"),
        (["build", "--task", "transfer", "--root", "{tmp}/file/x"], "file is not a directory"),
    ],
)
def test_bad_input_is_one_clear_line(tmp_path, args, message):
    """Bad input: one line on stderr naming the problem, exit 2, nothing created."""
    (tmp_path / "file").write_text("a file where a root was asked for")
    result = _cli(*[a.format(tmp=tmp_path) for a in args])
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "x").exists()


def test_existing_root_with_other_config_or_data_is_untouched(tmp_path, tiny_dataset):
    """A root holding another build, or foreign files, is refused and left exactly as it was."""
    root = tiny_dataset("transfer")
    before = {p: p.stat().st_mtime_ns for p in root.rglob("*")}
    result = _cli("build", "--task", "transfer", "--episodes", "5", "--seed", "0", "--root", str(root))
    assert result.returncode == 2 and "different config (n_episodes" in result.stderr
    assert {p: p.stat().st_mtime_ns for p in root.rglob("*")} == before
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    result = _cli("build", "--task", "transfer", "--root", str(foreign))
    assert result.returncode == 2 and "holds no silentfail build" in result.stderr
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]


def test_a_damaged_build_record_is_refused_untouched(tmp_path):
    """A root whose build record is not JSON is refused with one line naming the file, and left as it was."""
    root = tmp_path / "ds"
    (root / "meta").mkdir(parents=True)
    (root / BUILD_RECORD_FILE).write_text("{half a record")
    result = _cli("build", "--task", "transfer", "--root", str(root))
    assert (
        result.returncode == 2 and "silentfail_build.json is not a silentfail build record" in result.stderr
    )
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*")) == ["meta", BUILD_RECORD_FILE]


def test_config_checks_counts_and_ids():
    """max_attempts below n_episodes, a repo id that is not USER/NAME and a pin_workers that is not a bool
    are refused by the config itself; max_attempts does not enter the fingerprint, so a build that gave up
    resumes with a larger one, nor does pinning, which changes only the speed."""
    with pytest.raises(ValueError, match=r"max_attempts must be >= n_episodes \(5\), got 3"):
        BuildConfig(task="transfer", root="/tmp/x", n_episodes=5, max_attempts=3)
    with pytest.raises(ValueError, match="repo_id must look like USER/NAME"):
        BuildConfig(task="transfer", root="/tmp/x", repo_id="no slash")
    with pytest.raises(ValueError, match="pin_workers must be true or false, got 'no'"):
        BuildConfig(task="transfer", root="/tmp/x", pin_workers="no")
    a = BuildConfig(task="transfer", root="/tmp/x", n_episodes=5, max_attempts=10, pin_workers=False)
    assert (
        a.data_fingerprint() == BuildConfig(task="transfer", root="/tmp/y", n_episodes=5).data_fingerprint()
    )


def test_encoder_probe_names_what_the_codec_cannot_do():
    """The one-frame probe accepts what the encoder takes and names an unknown codec in one line."""
    check_encoder("h264", (32, 48))
    with pytest.raises(ValueError, match="vcodec 'h265' cannot encode 32x48 frames here: .*h265"):
        check_encoder("h265", (32, 48))


def test_simulate_prints_a_json_summary_last(tmp_path):
    """`simulate` runs physics only and ends stdout with one JSON object of counts."""
    result = _cli("simulate", "--task", "insertion", "--episodes", "2", "--seed", "1", "--workers", "1")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["attempts"] == 2
    flagged_failures = sum(n for mode, n in summary["failure_modes_flagged"].items() if mode != "none")
    assert summary["false_success"] == flagged_failures <= summary["flagged"] <= summary["attempts"]
    assert set(summary["failure_modes"]) == set(FAILURE_MODES["insertion"])
    assert sum(summary["failure_modes"].values()) == 2
    assert not list(tmp_path.iterdir())


def test_every_file_of_a_build_has_the_processs_file_mode(tiny_dataset):
    """Merged videos too (lerobot writes them through a private temporary file): readable as the data are."""
    from silentfail.builder.dataset.writer import _umask

    root = tiny_dataset("transfer")
    expected = 0o666 & ~_umask()
    modes = {str(p.relative_to(root)): oct(p.stat().st_mode & 0o777) for p in root.rglob("*") if p.is_file()}
    assert any(name.endswith(".mp4") for name in modes)
    assert {name: m for name, m in modes.items() if m != oct(expected)} == {}
