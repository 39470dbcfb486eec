"""The submission page's track tabs on a real release of a tiny real build: track uploads scored, stored,
ranked and rendered as `silentfail leaderboard` renders them; bad ones refused in one line."""

import json
from pathlib import Path

import pandas as pd
import pytest

from silentfail.eval.leaderboard.private_set.answer_key import load_answer_key
from silentfail.eval.leaderboard.private_set.release import ReleaseConfig, release
from silentfail.eval.leaderboard.publish.board import Board, ServeConfig
from silentfail.eval.leaderboard.publish.markdown import LeaderboardConfig, write_leaderboard
from silentfail.eval.leaderboard.publish.space import _status
from silentfail.eval.leaderboard.tracks.protocol import (
    EARLY,
    PREFIXES,
    SUCCESS_ONLY,
    SUCCESS_ONLY_TRAINING,
    Protocol,
    load_calibration,
)

from . import serving

N_RESAMPLES = 200


@pytest.fixture(scope="module")
def released(tiny_dataset, tmp_path_factory):
    """A split release of a 12-episode transfer build: its answer key and its labelled train part."""
    base = tmp_path_factory.mktemp("released_tracks")
    written = release(
        ReleaseConfig(
            root=str(tiny_dataset("transfer", n_episodes=12)),
            out=str(base / "public"),
            answer_key=str(base / "keys" / "transfer.json"),
        )
    )
    return Path(written["answer_key"]), Path(written["train"])


@pytest.fixture(scope="module")
def split(released):
    return load_answer_key(released[0])


@pytest.fixture(scope="module")
def calibration(released):
    return load_calibration(released[1])


def _config(tmp_path, released, with_train=True, **kwargs):
    key, train = released
    return ServeConfig(
        answer_keys=(str(key),),
        results=str(tmp_path / "results"),
        n_resamples=N_RESAMPLES,
        train_roots=(str(train),) if with_train else (),
        **kwargs,
    )


def _protocol(folder: Path, track: str, changes=None, name="protocol.json") -> Path:
    content = Protocol(track, SUCCESS_ONLY_TRAINING if track == SUCCESS_ONLY else "train").to_dict()
    content.update(changes or {})
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(json.dumps(content))
    return folder / name


def _early(folder: Path, split, name="early.csv", score=None, drop=None) -> Path:
    """Every test episode at every prefix; the score is its truth unless ``score`` gives one for all."""
    rows = [
        (e, p, float(fs) if score is None else score)
        for e, fs in zip(split.episode_index, split.is_false_success, strict=True)
        for p in PREFIXES
        if (e, p) != drop
    ]
    folder.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows, columns=["episode_index", "prefix", "score"]).to_csv(folder / name, index=False)
    return folder / name


def _success(folder: Path, split, calibration, name="success.csv", extra=()) -> Path:
    rows = [("calibration", e, 0.0) for e in calibration.episode_index]
    rows += [
        ("test", e, float(fs)) for e, fs in zip(split.episode_index, split.is_false_success, strict=True)
    ]
    folder.mkdir(parents=True, exist_ok=True)
    pd.DataFrame([*rows, *extra], columns=["split", "episode_index", "score"]).to_csv(
        folder / name, index=False
    )
    return folder / name


def test_track_uploads_are_scored_stored_ranked_and_rendered_as_the_leaderboard_does(
    tmp_path, released, split, calibration
):
    """Track uploads are stored as `<name>_<task>_<track>.json` and ranked in their own track's table; each
    tab's tables are exactly what `silentfail leaderboard` writes from the same results folder, and a
    restarted server re-scores and ranks them the same way."""
    config = _config(tmp_path, released)
    board = Board(config)
    up = tmp_path / "up"
    assert board.track_tasks(SUCCESS_ONLY) == board.track_tasks(EARLY) == ["transfer"]
    assert "## Early-detection track: transfer" in board.track_markdown(EARLY)
    assert "No submissions yet." in board.track_markdown(EARLY)
    first = board.submit_track(_early(up, split), _protocol(up, EARLY), "early-a", "transfer", EARLY)
    assert (first["rank"], first["n_ranked"], first["vs_leader"]) == (1, 1, None)
    second = board.submit_track(
        _early(up, split, "flat.csv", score=0.5), _protocol(up, EARLY), "early-b", "transfer", EARLY
    )
    assert (second["n_ranked"], second["leader"]) == (2, "early-a")
    assert second["vs_leader"]["point"] == pytest.approx(-0.5)  # AUROC area 0.5 against 1.0
    status = _status(second)
    assert "**early-b** (transfer, early-detection track): AUROC area 0.500" in status
    assert "against the leader early-a: -0.500" in status
    succ = board.submit_track(
        _success(up, split, calibration), _protocol(up, SUCCESS_ONLY), "succ-a", "transfer", SUCCESS_ONLY
    )
    assert succ["aggregated"]["auroc"]["point"] == 1.0 and succ["calibration_set"]["n_episodes"] == 2
    results = tmp_path / "results"
    assert sorted(p.name for p in results.iterdir()) == [
        "early-a_transfer_early_detection.json",
        "early-b_transfer_early_detection.json",
        "succ-a_transfer_success_only.json",
    ]
    assert json.loads((results / "early-b_transfer_early_detection.json").read_text())[
        "predictions_file"
    ] == ("flat.csv")  # the file's name, not the server's temporary path
    assert board.entries == [] and "No submissions yet." in board.markdown()  # the main track is apart
    assert "| 1 | early-a | leader |" in board.track_markdown(EARLY)
    assert "| 1 | succ-a | leader |" in board.track_markdown(SUCCESS_ONLY)
    written = write_leaderboard(
        LeaderboardConfig(
            results=str(results),
            out=str(tmp_path / "tracks.md"),
            answer_keys=(str(released[0]),),
            train_roots=(str(released[1]),),
            n_resamples=N_RESAMPLES,
        )
    ).read_text()
    assert board.track_markdown(SUCCESS_ONLY) + "\n" + board.track_markdown(EARLY) == written
    again = Board(config)
    assert sorted(e["submission"] for e in again.track_entries) == ["early-a", "early-b", "succ-a"]
    assert again.track_markdown(EARLY) == board.track_markdown(EARLY)


def _file(folder: Path, name: str, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(text)
    return folder / name


def _outside(calibration) -> int:
    """An episode index that is not in the calibration set."""
    return next(i for i in range(1000) if i not in set(calibration.episode_index.tolist()))


# Each bad track upload: (track, predictions, protocol, board settings, words of its one-line refusal).
# Predictions and protocol are built from (folder, split, calibration); None sends no file.
BAD_TRACK_UPLOADS = {
    "protocol of the other track": (
        EARLY,
        lambda f, s, c: _early(f, s),
        lambda f: _protocol(f, SUCCESS_ONLY),
        {},
        "protocol.json: the protocol is for the success_only track, not early_detection",
    ),
    "protocol not JSON": (
        EARLY,
        lambda f, s, c: _early(f, s),
        lambda f: _file(f, "protocol.json", "track: early"),
        {},
        "protocol file protocol.json is not valid JSON",
    ),
    "protocol declaring labelled training data": (
        SUCCESS_ONLY,
        lambda f, s, c: _success(f, s, c),
        lambda f: _protocol(f, SUCCESS_ONLY, {"training_data": "train"}),
        {},
        "training_data must be 'train_true_successes' on the success_only track",
    ),
    "no protocol file": (EARLY, lambda f, s, c: _early(f, s), lambda f: None, {}, "choose a protocol file"),
    "no predictions file": (
        EARLY,
        lambda f, s, c: None,
        lambda f: _protocol(f, EARLY),
        {},
        "choose a predictions file",
    ),
    "main-track predictions": (
        EARLY,
        lambda f, s, c: _file(f, "main.csv", "episode_index,score\n0,0.5\n"),
        lambda f: _protocol(f, EARLY),
        {},
        "missing column(s) prefix; the early_detection track needs episode_index, prefix, score",
    ),
    "missing prefix": (
        EARLY,
        lambda f, s, c: _early(f, s, drop=(int(s.episode_index[1]), 250)),
        lambda f: _protocol(f, EARLY),
        {},
        "missing prefix 250 for 1 episode(s)",
    ),
    "episode outside the calibration set": (
        SUCCESS_ONLY,
        lambda f, s, c: _success(f, s, c, extra=[("calibration", _outside(c), 0.0)]),
        lambda f: _protocol(f, SUCCESS_ONLY),
        {},
        "are not in the track's calibration set",
    ),
    "too many rows": (
        EARLY,
        lambda f, s, c: _early(f, s),
        lambda f: _protocol(f, EARLY),
        {"max_rows": 10},
        "32 rows; the limit is 10",
    ),
    "success-only without training data": (
        SUCCESS_ONLY,
        lambda f, s, c: _success(f, s, c),
        lambda f: _protocol(f, SUCCESS_ONLY),
        {"with_train": False},
        "takes no transfer submissions here: the server holds no labelled training data",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_TRACK_UPLOADS))
def test_bad_track_upload_is_refused_in_one_line_and_writes_nothing(
    tmp_path, released, split, calibration, case
):
    """A bad track upload (protocol, table, coverage, limits, no calibration set) gets one line naming the
    problem and the file as the submitter named it; no result is written."""
    track, predictions, protocol, settings, message = BAD_TRACK_UPLOADS[case]
    board = Board(_config(tmp_path, released, **settings))
    folder = tmp_path / "upload-dir"
    folder.mkdir()
    with pytest.raises(ValueError) as err:
        board.submit_track(
            predictions(folder, split, calibration), protocol(folder), "mine", "transfer", track
        )
    assert message in str(err.value) and "\n" not in str(err.value)
    assert "upload-dir" not in str(err.value)  # the server's paths stay on the server
    assert list((tmp_path / "results").iterdir()) == [] and board.track_entries == []


def test_a_name_is_taken_once_per_track(tmp_path, released, split):
    """A name taken on a track is refused there again (in any letter case) and its file stays as it was;
    the same name is free on the other tables."""
    board = Board(_config(tmp_path, released))
    up = tmp_path / "up"
    board.submit_track(_early(up, split), _protocol(up, EARLY), "det", "transfer", EARLY)
    stored = tmp_path / "results" / "det_transfer_early_detection.json"
    before = stored.read_bytes()
    with pytest.raises(ValueError, match="name 'DET' is taken for transfer on the early_detection track"):
        board.submit_track(
            _early(up, split, "b.csv", score=0.5), _protocol(up, EARLY), "DET", "transfer", EARLY
        )
    assert stored.read_bytes() == before
    rows = "".join(
        f"{e},{float(y)}\n" for e, y in zip(split.episode_index, split.is_false_success, strict=True)
    )
    main = _file(up, "det_transfer.csv", "episode_index,score\n" + rows)
    assert board.submit(main, "det", "transfer")["rank"] == 1
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == [
        "det_transfer.json",
        "det_transfer_early_detection.json",
    ]


@pytest.mark.slow
def test_real_serve_takes_track_submissions_through_its_api(tmp_path, released, split):
    """The console script `silentfail serve --train-root` on 127.0.0.1: an early-detection upload through
    Gradio's client is ranked on the answer key and shown in its tab's table, a bad one is refused in one
    line and stores nothing, and the main track's form still answers."""
    pytest.importorskip("gradio", reason="gradio is not installed (the space extra)")
    pytest.importorskip("gradio_client", reason="gradio_client is not installed (comes with gradio)")
    from gradio_client import handle_file

    key, train = released
    up = tmp_path / "up"
    server = serving.Server([key], tmp_path / "results", tmp_path / "work", train_roots=(train,)).start()
    try:
        client = server.client()

        def send(predictions: Path, name: str) -> tuple[str, str]:
            files = (handle_file(str(predictions)), handle_file(str(_protocol(up, EARLY))))
            return client.predict(*files, name, "transfer", api_name="/on_submit_early_detection")

        message, table = send(_early(up, split), "early-a")
        assert not message.startswith(serving.REFUSED), message
        assert "rank **1** of 1" in message and "AUROC area 1.000" in message
        assert "## Early-detection track: transfer" in table and "| 1 | early-a | leader |" in table
        assert client.predict(api_name="/markdown_early_detection") == table  # what the tab shows on opening
        message, _ = send(_early(up, split, "short.csv", drop=(int(split.episode_index[0]), 400)), "early-b")
        assert message.startswith(serving.REFUSED) and "short.csv: missing prefix 400" in message
        assert "\n" not in message and str(tmp_path) not in message
        rows = "".join(f"{e},0.5\n" for e in split.episode_index)
        main = _file(up, "main_transfer.csv", "episode_index,score\n" + rows)
        job, started = serving.submit_via_client(client, main, "main-det", "transfer")
        outcome = serving.collect(job, started, "main-det", 300)
        assert outcome.ok and "rank **1** of 1" in outcome.message, outcome.message
    finally:
        server.stop()
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == [
        "early-a_transfer_early_detection.json",
        "main-det_transfer.json",
    ]
