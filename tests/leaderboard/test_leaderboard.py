import argparse
import json

import numpy as np
import pandas as pd
import pytest

from silentfail.cli import leaderboard as leaderboard_cli
from silentfail.eval.leaderboard.main_track.groups import PRIMARY_METRIC
from silentfail.eval.leaderboard.main_track.rescore import load_entries, recover_truths, rescore_entries
from silentfail.eval.leaderboard.main_track.scoring import ScoreConfig, build_result, score_submission
from silentfail.eval.leaderboard.main_track.table import rank, render_markdown
from silentfail.eval.leaderboard.private_set.answer_key import load_answer_key, write_answer_key
from silentfail.eval.leaderboard.publish.markdown import LeaderboardConfig, write_leaderboard
from silentfail.eval.leaderboard.truth import make_split
from silentfail.eval.measure import compare, metrics
from silentfail.eval.measure.metrics import decide

N_RESAMPLES = 200  # a fast protocol for these tests; entries and the leaderboard agree on it
# A task's heading and the ground truth's fingerprint its section shows (a few lines below the heading).
SHOWN_FINGERPRINT = r"^## (\w+)\n(?:.*\n)*?.*ground truth `([0-9a-f]{12})`"
PROTOCOL = {"n_resamples": N_RESAMPLES, "confidence": 0.95, "random_state": 42}


def _split(y, task="transfer", source="key.json"):
    """Ground truth with false successes where ``y`` is 1 (every episode flagged by the robot)."""
    y = np.asarray(y).astype(bool)
    return make_split(source, task, np.arange(len(y)), np.ones(len(y), bool), ~y, len(y))


def _entry(name, split, score, labels=None):
    frame = pd.DataFrame({"episode_index": split.episode_index, "score": np.asarray(score, float)})
    if labels is not None:
        frame["predicted_label"] = np.asarray(labels, int)
    return build_result(frame, split, name, "in-memory", n_resamples=N_RESAMPLES)


@pytest.fixture
def labels():
    return (np.random.default_rng(0).random(150) < 0.4).astype(int)


@pytest.fixture
def key(tmp_path, labels):
    """An answer key for ``labels`` (task transfer, a released split) and its ground truth, as read back."""
    split = _split(labels, source=tmp_path / "transfer_key.json")
    write_answer_key(split.source, split, split.episode_index + 350, ["x"] * len(labels), "public/test")
    return load_answer_key(split.source)


def _noisy(labels, seed=1, rate=0.8):
    rng = np.random.default_rng(seed)
    decided = np.where(rng.random(len(labels)) < rate, labels, 1 - labels)
    return np.clip(decided * 0.7 + 0.3 * rng.random(len(labels)), 0, 1)


def _write_all(directory, entries):
    directory.mkdir(exist_ok=True)
    for e in entries:
        (directory / f"{e['submission']}_{e['task']}.json").write_text(json.dumps(e))
    return directory


def _board(tmp_path, results, key):
    return LeaderboardConfig(
        results=str(results),
        out=str(tmp_path / "lb.md"),
        answer_keys=(str(key.source),),
        n_resamples=N_RESAMPLES,
    )


def test_ranking_follows_primary_metric(labels):
    """Entries are ranked by balanced accuracy, best first, separately per task."""
    transfer, insertion = _split(labels), _split(labels, task="insertion")
    entries = [
        _entry("flag_all", transfer, np.ones(len(labels))),
        _entry("noisy", transfer, _noisy(labels)),
        _entry("perfect", transfer, labels.astype(float)),
        _entry("noisy", insertion, _noisy(labels)),
    ]
    ranked = rank(entries, {"transfer": transfer, "insertion": insertion})
    assert list(ranked) == ["insertion", "transfer"]
    assert [e["submission"] for e in ranked["transfer"]] == ["perfect", "noisy", "flag_all"]
    points = [e["aggregated"][PRIMARY_METRIC]["point"] for e in ranked["transfer"]]
    assert points == sorted(points, reverse=True)


def test_equal_balanced_accuracy_shares_one_rank_listed_by_name(labels):
    """Equal balanced accuracy is a tie: one rank, listed by name (AUROC only picks the reference)."""
    split = _split(labels)
    wrong = np.zeros(len(labels), bool)
    wrong[:20] = True  # the same 20 wrong decisions for every submission
    decided = np.where(wrong, 1 - labels, labels)
    # Same decisions; "z_unsure" puts its mistakes near 0.5, "a_confident" at the wrong extreme.
    unsure = np.where(wrong, np.where(decided == 1, 0.51, 0.49), np.where(decided == 1, 0.9, 0.1))
    confident = np.where(wrong, np.where(decided == 1, 0.99, 0.01), np.where(decided == 1, 0.9, 0.1))
    entries = [
        _entry("z_unsure", split, unsure),
        _entry("a_confident", split, confident),
        _entry("b_unsure", split, unsure),
    ]
    ranked = rank(entries, {"transfer": split})["transfer"]
    assert [e["submission"] for e in ranked] == ["a_confident", "b_unsure", "z_unsure"]
    assert [e["rank"] for e in ranked] == [1, 1, 1]
    assert [e["submission"] for e in ranked if e["leader"]] == ["b_unsure"]  # higher AUROC, then name
    assert len({e["aggregated"][PRIMARY_METRIC]["point"] for e in ranked}) == 1


def _decided(labels, n_wrong, start=0):
    """0/1 decisions equal to ``labels`` except on episodes ``start .. start + n_wrong - 1``."""
    decision = labels.copy()
    decision[start : start + n_wrong] = 1 - decision[start : start + n_wrong]
    return decision.astype(float)


def test_identical_entries_tie_and_a_clearly_better_one_ranks_alone(labels):
    """Two entries with the same predictions share a rank; one that is right where they err 30 times
    ranks alone above them."""
    split = _split(labels)
    entries = [
        _entry("twin_a", split, _decided(labels, 30)),
        _entry("twin_b", split, _decided(labels, 30)),
        _entry("better", split, labels.astype(float)),
    ]
    ranked = rank(entries, {"transfer": split})["transfer"]
    assert [(e["submission"], e["rank"]) for e in ranked] == [("better", 1), ("twin_a", 2), ("twin_b", 2)]
    twin_a, twin_b = ranked[1], ranked[2]
    assert twin_a["vs_leader"]["separated"] and twin_a["vs_leader"]["ci_high"] < 0
    assert twin_b["vs_opener"] == {"point": 0.0, "ci_low": 0.0, "ci_high": 0.0, "separated": False}
    assert twin_a["opens_group"] and twin_a["separated_from"]["submission"] == "better"


def test_rank_groups_walk_down_against_each_groups_first_entry(labels):
    """The leader opens rank 1, an entry not separated from its group's first entry joins it, the first
    separated one opens the next group, and the walk goes on against that entry; the differences are
    the project's paired bootstrap (compare.paired_bootstrap_ci) on the entries' own resamples."""
    split = _split(labels)
    decisions = {
        "perfect": labels.astype(float),
        "two_wrong": _decided(labels, 2),  # both errors missed by ~13 % of resamples: not separated
        "thirty_wrong": _decided(labels, 30),
        "thirty_two_wrong": _decided(labels, 32),  # its errors contain thirty_wrong's
        "flag_all": np.ones(len(labels)),
    }
    ranked = rank([_entry(name, split, d) for name, d in decisions.items()], {"transfer": split})["transfer"]
    by_name = {e["submission"]: e for e in ranked}
    assert {n: e["rank"] for n, e in by_name.items()} == {
        "perfect": 1,
        "two_wrong": 1,
        "thirty_wrong": 2,
        "thirty_two_wrong": 2,
        "flag_all": 3,
    }
    assert not by_name["two_wrong"]["vs_leader"]["separated"]
    assert by_name["thirty_two_wrong"]["vs_leader"]["separated"]  # but not from its group's first entry
    assert not by_name["thirty_two_wrong"]["vs_opener"]["separated"]
    assert by_name["flag_all"]["separated_from"]["submission"] == "thirty_wrong"
    point, low, high = compare.paired_bootstrap_ci(
        metrics.balanced_accuracy,
        labels,
        decisions["thirty_two_wrong"],
        decisions["perfect"],
        n_resamples=N_RESAMPLES,
        random_state=42,
    )
    versus = by_name["thirty_two_wrong"]["vs_leader"]
    assert (versus["point"], versus["ci_low"], versus["ci_high"]) == pytest.approx((point, low, high))
    text = render_markdown(
        rank([_entry(name, split, d) for name, d in decisions.items()], {"transfer": split})
    )
    assert "- **Rank 2**: thirty_wrong, separated from perfect by" in text
    assert "| 3 | flag_all |" in text and "Saturated" not in text


def test_saturated_task_is_labelled(labels):
    """A task where every entry's balanced-accuracy interval reaches 1.0 is labelled saturated, with the
    count at 1.000; one entry clearly short of 1.0 removes the label."""
    split = _split(labels)
    at_ceiling = [
        _entry("p1", split, labels.astype(float)),
        _entry("p2", split, labels.astype(float)),
        _entry("one_wrong", split, _decided(labels, 1)),
    ]
    assert at_ceiling[2]["aggregated"][PRIMARY_METRIC]["ci_high"] == 1.0
    text = render_markdown(rank(at_ceiling, {"transfer": split}))
    assert "**Saturated:**" in text and "(2 of 3 entries at 1.000)" in text
    assert "picked by name among the 2 entries tied" in text
    assert [e["rank"] for e in rank(at_ceiling, {"transfer": split})["transfer"]] == [1, 1, 1]
    short = [*at_ceiling, _entry("thirty_wrong", split, _decided(labels, 30))]
    assert "Saturated" not in render_markdown(rank(short, {"transfer": split}))


def test_markdown_shows_every_metric_with_intervals(tmp_path, labels, key):
    """The Markdown names the primary metric and gives each metric as point [low, high]."""
    results = _write_all(tmp_path / "results", [_entry("perfect", key, labels.astype(float))])
    out = write_leaderboard(_board(tmp_path, results, key))
    text = out.read_text()
    assert "balanced accuracy" in text and "## transfer" in text
    row = next(line for line in text.splitlines() if line.startswith("| 1 |"))
    assert row.count("1.000 [1.000, 1.000]") == 7
    assert key.fingerprint[:12] in text


def test_other_json_files_are_skipped(tmp_path, labels, key):
    """A JSON file that is not a score result (an eval results.json, say) is ignored."""
    results = _write_all(tmp_path / "results", [_entry("perfect", key, labels.astype(float))])
    (results / "results.json").write_text(json.dumps({"transfer": {"aggregated": {}}}))
    assert [e["submission"] for e in load_entries(results)] == ["perfect"]


def test_repeated_name_is_refused(labels):
    """Two entries with one name in one task are refused."""
    split = _split(labels)
    with pytest.raises(ValueError, match="more than once"):
        rank([_entry("a", split, labels), _entry("a", split, 1 - labels)], {"transfer": split})


def test_empty_or_missing_directory(tmp_path):
    """A missing directory or one without results is a clear error."""
    with pytest.raises(FileNotFoundError):
        load_entries(tmp_path / "nope")
    with pytest.raises(ValueError, match="no score results"):
        load_entries(tmp_path)


def test_undefined_metric_renders_as_na(labels):
    """A metric that is undefined on the test episodes shows n/a instead of a number."""
    split = _split(labels)
    entry = _entry("a", split, labels.astype(float))
    entry["aggregated"]["auroc"] = {"point": None, "ci_low": None, "ci_high": None}
    assert "n/a" in render_markdown(rank([entry], {"transfer": split}))


def test_ground_truth_is_required():
    """A leaderboard without a dataset root or answer key is refused: nothing is ranked on trust."""
    with pytest.raises(ValueError, match="roots, answer_keys or truth_from_entries"):
        LeaderboardConfig(results="r", out="o")


def test_honest_entries_are_rescored_to_their_own_numbers(tmp_path, labels, key):
    """Untouched entries pass re-scoring, and the table's numbers and fingerprint are the recomputed ones."""
    entries = [_entry("noisy", key, _noisy(labels)), _entry("labelled", key, _noisy(labels, 2), labels)]
    rescored = rescore_entries(load_entries(_write_all(tmp_path / "r", entries)), {"transfer": key}, PROTOCOL)
    by_name = {e["submission"]: e for e in rescored}
    assert sorted(by_name) == ["labelled", "noisy"]
    for before in entries:
        after = by_name[before["submission"]]
        assert after["aggregated"] == before["aggregated"]
        assert after["dataset"]["fingerprint"] == key.fingerprint


def _flip_score(e):
    first = e["per_episode"][0]
    first["score"] = 1.0 - first["score"]
    first["predicted_label"] = int(decide(np.array([first["score"]]))[0])


def _set(path, value):
    def tamper(e):
        target = e
        for part in path[:-1]:
            target = target[part]
        target[path[-1]] = value(target[path[-1]]) if callable(value) else value

    return tamper


# Each way of tampering with an honest entry, and the words of the one-line refusal it gets.
TAMPERING = {
    "primary metric raised": (
        _set(("aggregated", "balanced_accuracy", "point"), lambda v: v + 0.05),
        "claims",
    ),
    "interval narrowed": (_set(("aggregated", "auroc", "ci_low"), lambda v: v + 0.01), "claims auroc ci_low"),
    "metric deleted": (lambda e: e["aggregated"].pop("macro_f1"), "claims macro_f1 point None"),
    "one score changed": (_flip_score, "but its predictions score"),
    "episode dropped": (lambda e: e["per_episode"].pop(), "missing 1 test episode"),
    "episode duplicated": (lambda e: e["per_episode"].append(dict(e["per_episode"][0])), "duplicate"),
    "unknown episode added": (
        lambda e: e["per_episode"].append({**e["per_episode"][0], "episode_index": 9999}),
        "are not test episodes",
    ),
    "claimed truth flipped": (
        lambda e: e["per_episode"][3].update(is_false_success=not e["per_episode"][3]["is_false_success"]),
        "claims ground truth that differs",
    ),
    "fingerprint copied from elsewhere": (_set(("dataset", "fingerprint"), "0" * 64), "other ground truth"),
    "test set relabelled private": (
        _set(("dataset", "test_set"), "private"),
        "says it was scored on the 'private' test set, but",
    ),
    "fewer bootstrap resamples": (_set(("bootstrap", "n_resamples"), 100), "scored with bootstrap"),
    "label not from threshold": (
        lambda e: e["per_episode"][0].update(predicted_label=1 - e["per_episode"][0]["predicted_label"]),
        "predicted_label is not score > 0.5",
    ),
    "threshold moved": (_set(("threshold",), 0.3), "threshold 0.3"),
    "score out of range": (lambda e: e["per_episode"][0].update(score=1.5), "probability in [0, 1]"),
    "non-numeric score": (lambda e: e["per_episode"][0].update(score="high"), "non-numeric score"),
    "per-episode records removed": (lambda e: e.pop("per_episode"), "no per-episode predictions"),
    "task without ground truth": (_set(("task",), "insertion"), "no ground truth for task 'insertion'"),
}


@pytest.mark.parametrize("case", sorted(TAMPERING))
def test_tampered_entry_is_refused_in_one_line_naming_the_file(tmp_path, labels, key, case):
    """Re-scoring refuses a tampered entry with one line naming its file, and writes no table."""
    tamper, message = TAMPERING[case]
    honest = _entry("honest", key, _noisy(labels, 3))
    bad = _entry("tampered", key, _noisy(labels))
    tamper(bad)
    results = _write_all(tmp_path / "results", [honest, bad])
    config = _board(tmp_path, results, key)
    with pytest.raises(ValueError) as err:
        write_leaderboard(config)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert "tampered_" in str(err.value)
    assert not (tmp_path / "lb.md").exists()


def test_entry_scored_on_other_ground_truth_is_refused(tmp_path, labels, key):
    """An honest entry scored against different labels is refused when ranked on this ground truth."""
    other = _split(np.roll(labels, 1))
    results = _write_all(tmp_path / "results", [_entry("elsewhere", other, _noisy(labels))])
    with pytest.raises(ValueError, match="elsewhere_transfer.json: claims ground truth"):
        write_leaderboard(_board(tmp_path, results, key))


def test_edited_answer_key_is_refused(tmp_path, key):
    """An answer key whose labels were edited no longer matches its own fingerprint."""
    content = json.loads(key.source.read_text())
    content["episodes"][0]["gt_success"] = not content["episodes"][0]["gt_success"]
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(content))
    with pytest.raises(ValueError, match="fingerprint does not match"):
        load_answer_key(edited)
    assert load_answer_key(key.source).fingerprint == key.fingerprint


def test_rescoring_against_a_dataset_root(tmp_path, tiny_dataset):
    """Results written by `score --root` pass `leaderboard --root` on the same dataset, and a second
    ground truth for the same task is refused."""
    root = tiny_dataset("transfer", n_episodes=5)
    info = json.loads((root / "meta" / "info.json").read_text())
    start, end = map(int, info["splits"]["test"].split(":"))
    predictions = tmp_path / "det.csv"
    predictions.write_text("episode_index,score\n" + "".join(f"{e},0.7\n" for e in range(start, end)))
    results = tmp_path / "results"
    score_submission(
        ScoreConfig(
            root=str(root), predictions=str(predictions), out=str(results / "det.json"), n_resamples=200
        )
    )
    config = LeaderboardConfig(
        results=str(results), out=str(tmp_path / "lb.md"), roots=(str(root),), n_resamples=200
    )
    assert "| 1 | det |" in write_leaderboard(config).read_text()
    with pytest.raises(ValueError, match="two ground truths for task 'transfer'"):
        write_leaderboard(
            LeaderboardConfig(results=str(results), out=str(tmp_path / "x.md"), roots=(str(root),) * 2)
        )


def test_cli_leaderboard_subcommand(tmp_path, labels, key, capsys):
    """`silentfail leaderboard` is registered and returns 0 after writing the table."""
    parser = argparse.ArgumentParser(prog="silentfail")
    leaderboard_cli.register(parser.add_subparsers(dest="command"))
    results = _write_all(tmp_path / "results", [_entry("perfect", key, labels.astype(float))])
    out = tmp_path / "lb.md"
    argv = ["leaderboard", "--results", str(results), "--out", str(out), "--answer-key", str(key.source)]
    args = parser.parse_args(argv)
    with pytest.raises(ValueError, match="scored with bootstrap"):  # the CLI keeps the 2000-resample protocol
        args.func(args)
    assert not out.exists()


def test_cli_tampered_entry_gives_one_error_line(tmp_path, labels, key, capsys):
    """Through the console script a tampered entry gives one stderr line naming the file and exit 2."""
    from silentfail.cli.main import main

    entry = build_result(
        pd.DataFrame({"episode_index": key.episode_index, "score": labels.astype(float)}), key, "p", "mem"
    )
    entry["aggregated"]["accuracy"]["point"] = 0.99
    results = _write_all(tmp_path / "results", [entry])
    out = tmp_path / "lb.md"
    argv = ["leaderboard", "--results", str(results), "--out", str(out), "--answer-key", str(key.source)]
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert (
        len(lines) == 1
        and lines[0].startswith("silentfail leaderboard: error:")
        and "p_transfer.json" in lines[0]
    )
    assert not out.exists()
    entry["aggregated"]["accuracy"]["point"] = 1.0
    (results / "p_transfer.json").write_text(json.dumps(entry))
    assert main(argv) == 0 and out.is_file()


def test_truth_rebuilt_from_entries_only_at_its_fingerprint(tmp_path, labels, key):
    """The entries' per-episode labels rebuild the ground truth exactly when they match a known
    fingerprint; a wrong or short fingerprint, or entries that disagree, are refused."""
    entries = [_entry("a", key, _noisy(labels)), _entry("b", key, _noisy(labels, 2))]
    results = _write_all(tmp_path / "r", entries)
    loaded = load_entries(results)
    truth = recover_truths(loaded, {"transfer": key.fingerprint[:12]}, results)["transfer"]
    assert truth.fingerprint == key.fingerprint
    assert np.array_equal(truth.is_false_success, key.is_false_success)
    with pytest.raises(ValueError, match="not that ground truth"):
        recover_truths(loaded, {"transfer": "0" * 12}, results)
    with pytest.raises(ValueError, match="12 to 64 hex digits"):
        recover_truths(loaded, {"transfer": key.fingerprint[:8]}, results)
    loaded[1]["per_episode"][0]["is_false_success"] = not loaded[1]["per_episode"][0]["is_false_success"]
    with pytest.raises(ValueError, match="record different transfer test episodes or truth"):
        recover_truths(loaded, {"transfer": key.fingerprint}, results)


def test_table_from_entries_truth_equals_table_from_answer_key(tmp_path, labels, key):
    """`--truth-from-entries TASK=FINGERPRINT` writes the same table as the answer key it stands for."""
    entries = [_entry("a", key, _noisy(labels)), _entry("b", key, _noisy(labels, 2), labels)]
    results = _write_all(tmp_path / "r", entries)
    from_key = write_leaderboard(_board(tmp_path, results, key)).read_text()
    config = LeaderboardConfig(
        results=str(results),
        out=str(tmp_path / "from_entries.md"),
        truth_from_entries=(f"transfer={key.fingerprint[:12]}",),
        n_resamples=N_RESAMPLES,
    )
    assert write_leaderboard(config).read_text() == from_key
    with pytest.raises(ValueError, match="two ground truths"):
        write_leaderboard(
            LeaderboardConfig(
                **{**config.__dict__, "answer_keys": (str(key.source),), "out": str(tmp_path / "x.md")}
            )
        )


def test_committed_leaderboard_is_its_entries_ranked(tmp_path):
    """eval/leaderboard/LEADERBOARD.md is what the leaderboard writes from eval/leaderboard/entries, with
    each task's truth rebuilt from the entries at the fingerprint the table itself shows."""
    import re
    from pathlib import Path

    board = Path(__file__).parents[2] / "eval" / "leaderboard"
    committed = (board / "LEADERBOARD.md").read_text()
    shown = re.findall(SHOWN_FINGERPRINT, committed, flags=re.M)
    assert sorted(task for task, _ in shown) == ["insertion", "insertion_bump", "transfer"]
    config = LeaderboardConfig(
        results=str(board / "entries"),
        out=str(tmp_path / "LEADERBOARD.md"),
        truth_from_entries=tuple(f"{task}={fingerprint}" for task, fingerprint in shown),
    )
    assert write_leaderboard(config).read_text() == committed


def test_cli_score_prints_the_difference_against_the_current_leader(tmp_path, labels, key, capsys):
    """`silentfail score --results DIR` prints the paired difference against DIR's leader and the rank it
    would get; a name DIR already holds is refused before anything is written."""
    from silentfail.cli.main import main

    results = _write_all(tmp_path / "results", [_entry("leader", key, labels.astype(float))])
    predictions = tmp_path / "mine_transfer.csv"
    scores = _decided(labels, 30)
    predictions.write_text("episode_index,score\n" + "".join(f"{i},{s}\n" for i, s in enumerate(scores)))
    base = ["score", "--answer-key", str(key.source), "--predictions", str(predictions), "--n-resamples"]
    out = tmp_path / "mine.json"
    assert main([*base, str(N_RESAMPLES), "--out", str(out), "--results", str(results)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and lines[0].startswith("mine_transfer (transfer): balanced_accuracy")
    assert lines[1].startswith("against the current leader leader (balanced_accuracy 1.000): -0.")
    assert "separated; rank 2 of 2" in lines[1] and "not separated" not in lines[1]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([*base, str(N_RESAMPLES), "--out", str(tmp_path / "b.json"), "--results", str(empty)]) == 0
    assert "it would lead, rank 1 of 1" in capsys.readouterr().out
    taken = [*base, str(N_RESAMPLES), "--out", str(tmp_path / "c.json"), "--results", str(results)]
    assert main([*taken, "--name", "LEADER"]) == 2
    assert "is already an entry for transfer" in capsys.readouterr().err
    assert not (tmp_path / "c.json").exists()


def test_headroom_is_the_shortfall_against_the_interval_width():
    """The leader's shortfall from 1.0 is stated in widths of its own interval, and whether it reaches 1.0."""
    from silentfail.eval.leaderboard.main_track.groups import headroom
    from silentfail.eval.leaderboard.main_track.table import headroom_text

    def entry(point, low, high):
        return {"aggregated": {"balanced_accuracy": {"point": point, "ci_low": low, "ci_high": high}}}

    room = headroom(entry(0.9, 0.85, 0.95))
    assert room["short"] == pytest.approx(0.1) and room["width"] == pytest.approx(0.1)
    assert room["widths"] == pytest.approx(1.0) and room["reaches_one"] is False
    assert "0.100 short" in headroom_text(entry(0.9, 0.85, 0.95)) and "excludes 1.000" in headroom_text(
        entry(0.9, 0.85, 0.95)
    )
    assert headroom(entry(0.98, 0.96, 1.0))["reaches_one"] is True
    assert headroom(entry(1.0, 1.0, 1.0))["widths"] is None
    assert headroom(entry(0.9, None, None)) is None
