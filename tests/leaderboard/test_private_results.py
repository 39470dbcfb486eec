"""Results scored on the private test set carry none of its labels, and still rank on the key's.

A stored result may be published (a Space's results folder, committed entries), so one scored against a
private test set's answer key records no episode's truth; the leaderboard takes the truth from the key
it is given. Results on a released split keep theirs (its labels are public), which
``--truth-from-entries`` rebuilds the ground truth from. The keys are those of real releases of tiny
real builds (conftest.py ``released_key``).
"""

import json

import numpy as np
import pandas as pd
import pytest

from silentfail.eval.leaderboard.main_track.rescore import load_entries, rescore_entries
from silentfail.eval.leaderboard.main_track.scoring import ScoreConfig, score_submission
from silentfail.eval.leaderboard.main_track.table import rank
from silentfail.eval.leaderboard.private_set.answer_key import load_answer_key, write_answer_key
from silentfail.eval.leaderboard.publish.markdown import LeaderboardConfig, write_leaderboard
from silentfail.eval.leaderboard.tracks.protocol import EARLY, PREFIXES, Protocol
from silentfail.eval.leaderboard.tracks.scoring import score_track_submission
from silentfail.eval.leaderboard.tracks.table import load_track_entries, rank_tracks, rescore_track_entries
from silentfail.eval.leaderboard.truth import make_split
from silentfail.eval.measure import metrics

N_RESAMPLES = 200
PROTOCOL = {"n_resamples": N_RESAMPLES, "confidence": 0.95, "random_state": 42}
# What a main-track and an early-detection record of a private-set result may hold: the submission's own.
MAIN_FIELDS = {"episode_index", "score", "predicted_label"}
EARLY_FIELDS = {"episode_index", "scores"}


@pytest.fixture(scope="module")
def private_key(released_key):
    key = load_answer_key(released_key("private"))
    assert key.test_set == "private" and 0 < key.is_false_success.sum() < len(key.episode_index)
    return key


def _score(results, key, name, score, track=""):
    """Score one submission against ``key``: the main track's into ``results/<name>_transfer.json``, an
    early-detection one (``score`` at every prefix) into ``results/<name>.json``."""
    protocol = ""
    if track:
        protocol = results.parent / "protocol_early.json"
        protocol.write_text(json.dumps(Protocol(track, "train").to_dict()))
    prefixes = PREFIXES if track else (None,)
    rows = [(e, p, float(s)) for e, s in zip(key.episode_index, score, strict=True) for p in prefixes]
    table = pd.DataFrame(rows, columns=["episode_index", "prefix", "score"])
    predictions = results.parent / f"{name}_transfer{'_early' if track else ''}.csv"
    (table if track else table.drop(columns="prefix")).to_csv(predictions, index=False)
    config = ScoreConfig(
        root="",
        answer_key=str(key.source),
        predictions=str(predictions),
        out=str(results / (f"{name}.json" if track else f"{name}_transfer.json")),
        name=name,
        n_resamples=N_RESAMPLES,
        protocol=str(protocol),
    )
    return score_track_submission(config) if track else score_submission(config)


def _board(results, out, **ground_truth):
    return LeaderboardConfig(results=str(results), out=str(out), n_resamples=N_RESAMPLES, **ground_truth)


def test_private_set_results_record_no_per_episode_label(tmp_path, private_key):
    """A stored result on the private set holds only the submission's own per-episode values: the same
    records whatever the key's labels, and no label in the file's bytes."""
    fs = private_key.is_false_success.astype(float)
    inverted_split = make_split(
        tmp_path / "inverted.json",
        private_key.task,
        private_key.episode_index,
        private_key.robot_flag,
        ~private_key.gt_success,
        private_key.n_episodes,
        test_set="private",
        public_dataset=private_key.public_dataset,
    )
    write_answer_key(
        inverted_split.source,
        inverted_split,
        private_key.episode_index,
        ["x"] * len(fs),
        private_key.public_dataset,
        test_set="private",
    )
    inverted = load_answer_key(inverted_split.source)
    for key, folder in ((private_key, "results"), (inverted, "results_inverted")):
        results = tmp_path / folder
        _score(results, key, "perfect", fs)
        _score(results, key, "early-perfect", fs, EARLY)
    for name, fields in (("perfect_transfer.json", MAIN_FIELDS), ("early-perfect.json", EARLY_FIELDS)):
        text = (tmp_path / "results" / name).read_text()
        stored, other = json.loads(text), json.loads((tmp_path / "results_inverted" / name).read_text())
        assert stored["dataset"]["test_set"] == "private"
        assert [set(r) for r in stored["per_episode"]] == [fields] * len(fs)
        assert "is_false_success" not in text
        assert stored["per_episode"] == other["per_episode"]  # independent of the labels
        assert stored["aggregated"] != other["aggregated"]  # while the numbers are the key's


def test_private_set_results_rank_in_groups_from_the_key(tmp_path, private_key, capsys):
    """The leaderboard ranks label-free results in rank groups whose paired differences are computed on
    the answer key's labels; rebuilding the truth from such entries is refused in one line."""
    from silentfail.cli.main import main

    fs = private_key.is_false_success.astype(float)
    results = tmp_path / "results"
    for name, score in (("perfect", fs), ("inverted", 1 - fs), ("flag-all", np.ones_like(fs))):
        _score(results, private_key, name, score)
    _score(results, private_key, "early-perfect", fs, EARLY)
    _score(results, private_key, "early-inverted", 1 - fs, EARLY)
    text = write_leaderboard(_board(results, tmp_path / "lb.md", answer_keys=(str(private_key.source),)))
    text = text.read_text()
    assert "Scored on **the private test set**" in text and "- **Rank 1**: perfect (the leader)" in text
    assert "## Early-detection track: transfer" in text and "| 1 | early-perfect | leader |" in text

    truths = {"transfer": private_key}
    ranked = rank(rescore_entries(load_entries(results), truths, PROTOCOL), truths)["transfer"]
    by_name = {e["submission"]: e for e in ranked}
    y = private_key.is_false_success.astype(int)
    expected = metrics.balanced_accuracy(y, 1 - y) - metrics.balanced_accuracy(y, y)
    assert by_name["perfect"]["leader"]
    assert by_name["inverted"]["vs_leader"]["point"] == pytest.approx(expected)
    tracked = rank_tracks(rescore_track_entries(load_track_entries(results), truths, {}, PROTOCOL), truths)
    early = {e["submission"]: e for e in tracked[(EARLY, "transfer")]}
    assert early["early-perfect"]["leader"] and early["early-inverted"]["vs_leader"]["point"] < 0

    known = f"transfer={private_key.fingerprint[:12]}"
    with pytest.raises(ValueError, match="scored on the private test set, whose results record no labels"):
        write_leaderboard(_board(results, tmp_path / "x.md", truth_from_entries=(known,)))
    argv = ["leaderboard", "--results", str(results), "--out", str(tmp_path / "x.md")]
    assert main([*argv, "--truth-from-entries", known]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "private test set" in lines[0] and "--answer-key" in lines[0]
    assert not (tmp_path / "x.md").exists()


def test_public_split_results_keep_their_labels(tmp_path, released_key):
    """A result on a released split records each episode's truth, as the key has it, and a table rebuilt
    from such entries at the key's fingerprint equals the key's own."""
    key = load_answer_key(released_key("split"))
    assert key.test_set == "split"
    fs = key.is_false_success.astype(float)
    results = tmp_path / "results"
    _score(results, key, "perfect", fs)
    _score(results, key, "flag-all", np.ones_like(fs))
    stored = json.loads((results / "perfect_transfer.json").read_text())
    assert [r["is_false_success"] for r in stored["per_episode"]] == key.is_false_success.tolist()
    from_key = write_leaderboard(_board(results, tmp_path / "key.md", answer_keys=(str(key.source),)))
    known = (f"transfer={key.fingerprint[:12]}",)
    from_entries = write_leaderboard(_board(results, tmp_path / "entries.md", truth_from_entries=known))
    assert from_entries.read_text() == from_key.read_text()
