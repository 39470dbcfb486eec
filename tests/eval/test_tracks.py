"""The tracks' harness on a tiny real dataset: what one-class detectors see, prefixes, the whole run."""

import dataclasses
import json
import textwrap

import numpy as np
import pytest

from silentfail.cli.main import main
from silentfail.eval.data.load import load_task
from silentfail.eval.detectors import ProprioDetector
from silentfail.eval.detectors.features import proprio_features
from silentfail.eval.fitting import Inline
from silentfail.eval.leaderboard.publish.markdown import LeaderboardConfig, write_leaderboard
from silentfail.eval.leaderboard.tracks.protocol import load_calibration
from silentfail.eval.tracks.early_detection import prefix_episode, run_early
from silentfail.eval.tracks.run import TracksConfig, run_tracks
from silentfail.eval.tracks.success_only import fit_split, run_success_only


@pytest.fixture(scope="module")
def root(tiny_dataset):
    # Twelve episodes at seed 0: a train split of 8 (6 true successes), a test split of 4 (both classes).
    return tiny_dataset("transfer", n_episodes=12)


@pytest.fixture(scope="module")
def data(root):
    return load_task(str(root))


class Recorder:
    """A one-class detector that records every call of its fit (a test's own state, reset per test)."""

    calls: list = []

    def fit(self, *args, **kwargs):
        Recorder.calls.append((args, kwargs))
        return self

    def score_samples(self, episodes):
        return np.array([-float(e.episode_index) for e in episodes])


def test_one_class_detector_never_sees_a_false_success(data):
    """fit gets the train split's true successes outside the calibration set, as episodes, and no labels."""
    Recorder.calls = []
    (run,) = run_success_only(data, [Recorder], seed=0)
    ((args, kwargs),) = Recorder.calls
    assert len(args) == 1 and not kwargs  # fit(episodes): no y, positional or keyword
    seen = [e.episode_index for e in args[0]]
    labels = {e.episode_index: int(y) for e, y in zip(data.episodes, data.y, strict=True)}
    train = {data.episodes[i].episode_index for i in data.train}
    calibration = set(load_calibration(data.root).episode_index.tolist())
    assert seen and all(labels[e] == 0 for e in seen) and set(seen) <= train
    assert not set(seen) & calibration
    assert sorted(seen) == sorted(e for e in train if labels[e] == 0 and e not in calibration)
    frame = run["predictions"]
    assert sorted(frame.loc[frame["split"] == "calibration", "episode_index"]) == sorted(calibration)
    assert run["n_fit"] == len(seen) == len(fit_split(data)[0])


def test_harness_refuses_a_detector_that_asks_for_labels(data):
    """A classifier among the one-class detectors stops the run in one line before any detector is fit."""
    Recorder.calls = []
    with pytest.raises(ValueError, match="one-class detector proprio asks for labels") as refused:
        run_success_only(data, [Recorder, ProprioDetector], seed=0)
    assert "\n" not in str(refused.value) and Recorder.calls == []


def test_prefix_episode_keeps_the_first_frames_and_no_image(data):
    """A prefix holds the first n frames of every joint channel and an empty camera frame."""
    episode = data.episodes[0]
    cut = prefix_episode(episode, 150)
    assert cut.velocity.shape == (150, 14) and cut.final_frame.shape == (0, 0, 3)
    np.testing.assert_array_equal(cut.effort, episode.effort[:150])
    with pytest.raises(ValueError, match=r"n_frames must be an integer in \[1, 400\], got 401"):
        prefix_episode(episode, 401)


def test_prefix_scores_use_only_the_frames_before_the_prefix(data):
    """Changing the frames after frame 200 leaves every score at prefixes up to 200 as it was, and each
    prefix's scores are the detector fit on that prefix's features."""
    (run,) = run_early(data, [ProprioDetector], seed=0, pool=Inline())
    rng = np.random.default_rng(0)

    def scrambled(e):
        arrays = {k: getattr(e, k).copy() for k in ("state", "velocity", "effort", "action")}
        for a in arrays.values():
            a[200:] = rng.normal(size=a[200:].shape)
        return dataclasses.replace(e, **arrays)

    changed = dataclasses.replace(data, episodes=tuple(scrambled(e) for e in data.episodes))
    (other,) = run_early(changed, [ProprioDetector], seed=0, pool=Inline())
    early, late = run["predictions"]["prefix"] <= 200, run["predictions"]["prefix"] > 200
    np.testing.assert_array_equal(run["predictions"]["score"][early], other["predictions"]["score"][early])
    assert not np.array_equal(run["predictions"]["score"][late], other["predictions"]["score"][late])
    velocity = np.stack([e.velocity[:100] for e in data.episodes])
    features = proprio_features(velocity, data.episodes[0].arm_indices)
    detector = ProprioDetector(random_state=0).fit(features[data.train], data.y[data.train])
    expected = detector.predict_proba(features[data.test])[:, list(detector.classes_).index(1)]
    at_100 = run["predictions"][run["predictions"]["prefix"] == 100]["score"].to_numpy()
    np.testing.assert_allclose(at_100, expected)


def test_run_writes_tables_that_the_leaderboard_rebuilds(data, root, tmp_path):
    """silentfail tracks writes a scored entry per baseline and track, and its tables are what the
    leaderboard writes from those entries."""
    out = tmp_path / "tracks"
    record = run_tracks(TracksConfig(roots=(str(root),), out=str(out), n_bootstrap=200), fits=Inline())
    entries = sorted(p.name for p in (out / "entries").glob("*.json"))
    assert len(entries) == 6 and len(record["entries"]) == 6
    assert (
        "gaussian_force_transfer_success_only.json" in entries
        and "tcn_proprio_transfer_early_detection.json" in entries
    )
    text = (out / "tracks.md").read_text()
    for title in ("## Success-only track: transfer", "## Early-detection track: transfer"):
        assert text.count(title) == 1
    assert "baseline-autoencoder-sequence" in text and "baseline-tcn-proprio" in text
    (dataset,) = json.loads((out / "tracks.json").read_text())["datasets"]
    assert (dataset["decision"]["first_step"], dataset["decision"]["last_step"]) == (130, 170)
    listed = (out / "calibration" / "transfer.csv").read_text().split()[1:]
    assert [int(e) for e in listed] == load_calibration(root).episode_index.tolist()
    config = LeaderboardConfig(
        results=str(out / "entries"), out=str(tmp_path / "board.md"), roots=(str(root),), n_resamples=200
    )
    assert write_leaderboard(config).read_text() == text
    with pytest.raises(FileExistsError, match="already holds tracks.json"):
        run_tracks(TracksConfig(roots=(str(root),), out=str(out), n_bootstrap=200), fits=Inline())


def test_cli_refuses_a_one_class_detector_that_asks_for_labels(root, tmp_path, capsys):
    """`silentfail tracks --one-class` with a classifier prints one line and writes nothing."""
    path = tmp_path / "mine.py"
    path.write_text(
        textwrap.dedent("""
        from silentfail.eval.detectors import ProprioDetector

        class Peeking(ProprioDetector):
            name = "peeking"
    """)
    )
    out = tmp_path / "out"
    code = main(["tracks", "--root", str(root), "--out", str(out), "--one-class", f"{path}:Peeking"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0
    assert err.startswith("silentfail tracks: error: one-class detector peeking asks for labels")
    assert not out.exists()
