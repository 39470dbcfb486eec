"""The tracks' scorer on a tiny real dataset: protocols, formats, known scores, re-scoring and tables."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from silentfail.eval.leaderboard.main_track.scoring import ScoreConfig, load_test_split
from silentfail.eval.leaderboard.publish.markdown import LeaderboardConfig, write_leaderboard
from silentfail.eval.leaderboard.tracks.protocol import (
    EARLY,
    PREFIXES,
    SUCCESS_ONLY,
    SUCCESS_ONLY_TRAINING,
    Protocol,
    calibration_episodes,
    load_calibration,
    parse_protocol,
    read_protocol,
)
from silentfail.eval.leaderboard.tracks.scoring import (
    read_track_predictions,
    score_success_only,
    score_track_submission,
)
from silentfail.eval.measure import conformal


@pytest.fixture(scope="module")
def root(tiny_dataset):
    # Twelve episodes at seed 0: a train split of 8 (6 true successes), a test split of 4 (both classes).
    return tiny_dataset("transfer", n_episodes=12)


@pytest.fixture(scope="module")
def split(root):
    return load_test_split(root)


def _protocol(tmp_path, track, changes=None):
    content = Protocol(track, "train_true_successes" if track == SUCCESS_ONLY else "train").to_dict()
    content.update(changes or {})
    path = tmp_path / f"protocol_{track}.json"
    path.write_text(json.dumps({k: v for k, v in content.items() if v is not None}))
    return path


def _early_csv(tmp_path, split, drop=None, name="mine_transfer_early.csv"):
    """Scores of known AUROC per prefix: all tied up to 100, inverted at 150, the truth from 200 on."""
    rows = []
    for e, fs in zip(split.episode_index, split.is_false_success, strict=True):
        for p in PREFIXES:
            if (e, p) == drop:
                continue
            score = 0.5 if p <= 100 else (1.0 - fs if p == 150 else float(fs))
            rows.append((e, p, score))
    path = tmp_path / name
    pd.DataFrame(rows, columns=["episode_index", "prefix", "score"]).to_csv(path, index=False)
    return path


def _score(tmp_path, root, predictions, protocol, name="mine"):
    config = ScoreConfig(
        root=str(root),
        predictions=str(predictions),
        out=str(tmp_path / f"{name}.json"),
        name=name,
        n_resamples=200,
        protocol=str(protocol),
    )
    return score_track_submission(config)


def test_protocols_declare_the_training_data(tmp_path):
    """A success-only protocol declares the train split's true successes and a held-out calibration set."""
    ok = parse_protocol(json.loads(_protocol(tmp_path, SUCCESS_ONLY).read_text()), "p")
    assert ok.track == SUCCESS_ONLY and ok.training_data == SUCCESS_ONLY_TRAINING
    bad = [
        (
            {"training_data": "train"},
            "training_data must be 'train_true_successes' on the success_only track",
        ),
        ({"calibration_held_out": False}, "needs calibration_held_out: true"),
        ({"epochs": 3}, "unknown key"),
        ({"track": "main"}, "track must be one of"),
        ({"format": "x"}, "is not a track protocol"),
    ]
    for changes, message in bad:
        with pytest.raises(ValueError, match=message) as refused:
            read_protocol(_protocol(tmp_path, SUCCESS_ONLY, changes))
        assert "\n" not in str(refused.value)
    with pytest.raises(ValueError, match="needs prefix_only: true"):
        read_protocol(_protocol(tmp_path, EARLY, {"prefix_only": False}))


def test_calibration_set_is_fixed_held_out_true_successes(root):
    """The calibration set is two fifths of the train split's true successes, the same on every call."""
    calibration = load_calibration(root)
    assert calibration.n_train_true == 6 and len(calibration.episode_index) == round(0.4 * 6)
    again = calibration_episodes(np.arange(8), np.array([0, 0, 1, 1, 1, 1, 1, 1], bool))
    np.testing.assert_array_equal(calibration.episode_index, again)
    assert set(again) <= set(range(2, 8))
    with pytest.raises(ValueError, match="at least 2 true successes"):
        calibration_episodes([0, 1], [True, False])


def test_early_submission_gives_its_known_auroc_per_prefix(tmp_path, root, split):
    """AUROC 0.5 while tied, 0 where inverted, 1 from the truth on; the earliest prefix is 200."""
    result = _score(tmp_path, root, _early_csv(tmp_path, split), _protocol(tmp_path, EARLY))
    aurocs = [row["auroc"]["point"] for row in result["aggregated"]["per_prefix"]]
    assert aurocs == [0.5, 0.5, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    assert result["aggregated"]["earliest_prefix"]["point"] == 200
    assert result["aggregated"]["auroc_area"]["point"] == pytest.approx((0.5 + 0.25 + 0.5 + 4) * 50 / 350)
    assert result["track"] == EARLY and result["prefixes"] == list(PREFIXES)
    assert json.loads((tmp_path / "mine.json").read_text()) == result


def test_missing_prefix_is_refused_in_one_line(tmp_path, split):
    """A submission without a score at one prefix of one episode is refused, naming the prefix and episode."""
    episode = int(split.episode_index[1])
    path = _early_csv(tmp_path, split, drop=(episode, 250))
    with pytest.raises(ValueError, match=f"missing prefix 250 for 1 episode\\(s\\): {episode};") as refused:
        read_track_predictions(path, EARLY)
    assert "\n" not in str(refused.value)
    unknown = tmp_path / "unknown.csv"
    unknown.write_text("episode_index,prefix,score\n8,75,0.1\n")
    with pytest.raises(ValueError, match="prefix must be one of 50, 100"):
        read_track_predictions(unknown, EARLY)


def _success_csv(tmp_path, root, split, calibration_scores=None, extra=()):
    calibration = load_calibration(root)
    cal = calibration_scores if calibration_scores is not None else np.zeros(len(calibration.episode_index))
    rows = [("calibration", e, s) for e, s in zip(calibration.episode_index, cal, strict=True)]
    rows += [
        ("test", e, float(fs)) for e, fs in zip(split.episode_index, split.is_false_success, strict=True)
    ]
    rows += list(extra)
    path = tmp_path / "mine_transfer_success.csv"
    pd.DataFrame(rows, columns=["split", "episode_index", "score"]).to_csv(path, index=False)
    return path


def test_success_only_submission_is_checked_against_the_calibration_set(tmp_path, root, split):
    """Calibration rows must be the track's calibration set exactly; a train false success is refused."""
    protocol = _protocol(tmp_path, SUCCESS_ONLY)
    result = _score(tmp_path, root, _success_csv(tmp_path, root, split), protocol)
    assert result["aggregated"]["auroc"]["point"] == 1.0
    assert result["calibration_set"]["fingerprint"] == load_calibration(root).fingerprint
    # Two calibration episodes are too few for a finite threshold at either alpha: nothing is flagged.
    assert [r["threshold"] for r in result["conformal"]] == [None, None]
    assert result["aggregated"]["false_alarm_rate@0.1"]["point"] == 0.0
    with pytest.raises(
        ValueError, match=r"calibration episode\(s\) 0 are not in the track's calibration set"
    ):
        _score(
            tmp_path,
            root,
            _success_csv(tmp_path, root, split, extra=[("calibration", 0, 0.0)]),
            protocol,
            "b",
        )
    wrong = _protocol(tmp_path, SUCCESS_ONLY, {"training_data": "train"})
    with pytest.raises(ValueError, match="training_data must be"):
        _score(tmp_path, root, _success_csv(tmp_path, root, split), wrong, "c")
    assert not (tmp_path / "b.json").exists() and not (tmp_path / "c.json").exists()


def test_success_only_numbers_from_constructed_scores():
    """With 99 calibration scores 1..99 the threshold at alpha 0.05 is the 95th, 95: known flags and rates."""
    y = np.array([0] * 20 + [1] * 10)
    test = np.r_[np.arange(81, 101), np.full(10, 200.0)]  # true successes 81..100: five exceed 95
    scored = score_success_only(
        np.arange(30), y, test, np.arange(100, 199), np.arange(1, 100.0), n_resamples=200
    )
    at_05 = scored["conformal"][0]
    assert at_05["threshold"] == 95.0 and at_05["rank"] == conformal.conformal_rank(99, 0.05) == 95
    assert scored["aggregated"]["false_alarm_rate@0.05"]["point"] == 5 / 20
    assert scored["aggregated"]["fs_recall@0.05"]["point"] == 1.0
    assert not at_05["covers_alpha"]  # 5 of 20 flagged: the exact interval [0.087, 0.491] misses 0.05
    assert [r["flagged"][0] for r in scored["per_episode"]] == [False] * 15 + [True] * 15


def test_leaderboard_rescores_track_results_and_refuses_an_edited_one(tmp_path, root, split):
    """The leaderboard tables track results re-scored from their records; an edited number is refused."""
    results = tmp_path / "results"
    results.mkdir()
    _score(results, root, _early_csv(tmp_path, split), _protocol(tmp_path, EARLY), "early-a")
    _score(results, root, _success_csv(tmp_path, root, split), _protocol(tmp_path, SUCCESS_ONLY), "succ-a")
    out = tmp_path / "board.md"
    config = LeaderboardConfig(results=str(results), out=str(out), roots=(str(root),), n_resamples=200)
    text = write_leaderboard(config).read_text()
    assert "## Success-only track: transfer" in text and "## Early-detection track: transfer" in text
    assert "Where the failure is decided: the **pick**, steps 130-170" in text
    assert "| 1 | early-a | leader |" in text
    assert "**Headroom:** the leader is" in text and "short of a perfect AUROC area" in text
    assert "short of a perfect FS recall at α = 0.1" in text
    edited = json.loads((results / "early-a.json").read_text())
    edited["aggregated"]["per_prefix"][3]["auroc"]["point"] = 0.9
    (results / "early-a.json").write_text(json.dumps(edited))
    with pytest.raises(ValueError, match=r"early-a.json: claims aggregated.per_prefix\[3\].auroc.point"):
        write_leaderboard(config)


def test_answer_key_and_released_train_part_score_as_the_labelled_dataset(tmp_path, root, split):
    """Against a release's answer key, with its train part for the calibration set, a success-only
    submission scores as it does against the labelled dataset (the test rows re-indexed as released)."""
    from silentfail.eval.leaderboard.private_set.answer_key import load_answer_key
    from silentfail.eval.leaderboard.private_set.release import ReleaseConfig, release

    written = release(
        ReleaseConfig(
            root=str(root), out=str(tmp_path / "public"), answer_key=str(tmp_path / "keys" / "t.json")
        )
    )
    assert load_calibration(written["train"]).fingerprint == load_calibration(root).fingerprint
    key = load_answer_key(written["answer_key"])
    protocol = _protocol(tmp_path, SUCCESS_ONLY)
    labelled = _score(tmp_path, root, _success_csv(tmp_path, root, split), protocol, "labelled")
    released = _success_csv(tmp_path, root, key)
    config = ScoreConfig(
        root="",
        answer_key=written["answer_key"],
        train_root=written["train"],
        predictions=str(released),
        out=str(tmp_path / "released.json"),
        n_resamples=200,
        protocol=str(protocol),
    )
    result = score_track_submission(config)
    assert result["aggregated"] == labelled["aggregated"] and result["dataset"]["test_set"] == "split"
    without = dataclasses.replace(config, train_root="", out=str(tmp_path / "without.json"))
    with pytest.raises(ValueError, match="needs the labelled training data for its calibration set"):
        score_track_submission(without)
