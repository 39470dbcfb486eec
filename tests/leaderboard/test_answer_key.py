import json

import numpy as np
import pandas as pd
import pytest

from silentfail.eval.leaderboard.main_track.rescore import load_entries, recover_truths, rescore_entries
from silentfail.eval.leaderboard.main_track.scoring import (
    ScoreConfig,
    build_result,
    load_test_split,
    score_submission,
)
from silentfail.eval.leaderboard.main_track.table import rank, render_markdown
from silentfail.eval.leaderboard.private_set.answer_key import (
    answer_keys_from_env,
    load_answer_key,
    parse_answer_key,
    write_answer_key,
)
from silentfail.eval.leaderboard.publish.markdown import LeaderboardConfig, write_leaderboard
from silentfail.eval.leaderboard.truth import make_split

N = 30
PROTOCOL = {"n_resamples": 200, "confidence": 0.95, "random_state": 42}
# The line that opens a task's section, per set (main_track/text.py scored_on), for a public dataset "p/x".
OPENING = {
    "private": "Scored on **the private test set** `p/x` (labels withheld).",
    "split": "Scored on **the released test split** `p/x` (its source dataset is public, with the labels).",
    "labelled": "Scored on **the test split of a labelled dataset** (labels public: for development and "
    "self-scoring).",
}


@pytest.fixture
def labels():
    return np.random.default_rng(3).random(N) < 0.4  # True = false success


def _key(path, labels, task="transfer", public="silentfail/aloha_transfer_private_test", **kwargs):
    split = make_split(path, task, np.arange(len(labels)), np.ones(len(labels), bool), ~labels, len(labels))
    write_answer_key(path, split, np.arange(len(labels)) + 100, ["x"] * len(labels), public, **kwargs)
    return path


def _perfect(split, name="perfect"):
    frame = pd.DataFrame(
        {"episode_index": split.episode_index, "score": split.is_false_success.astype(float)}
    )
    return build_result(frame, split, name, "in-memory", n_resamples=PROTOCOL["n_resamples"])


@pytest.mark.parametrize(
    ("public", "given", "stored"),
    [
        ("silentfail/aloha_transfer_private_test", None, "private"),  # read from release --test-set's name
        ("silentfail/aloha_transfer_test", None, "split"),
        ("silentfail/aloha_transfer_test", "private", "private"),  # given, it is taken as given
        ("silentfail/aloha_transfer", "labelled", "labelled"),
    ],
)
def test_key_records_its_test_set_and_public_dataset(tmp_path, labels, public, given, stored):
    """A written key stores which set it is for and its public dataset, and reads back with both; neither
    enters the fingerprint."""
    kwargs = {} if given is None else {"test_set": given}
    path = _key(tmp_path / "k.json", labels, public=public, **kwargs)
    content = json.loads(path.read_text())
    assert (content["test_set"], content["public_dataset"]) == (stored, public)
    split = load_answer_key(path)
    assert (split.test_set, split.public_dataset) == (stored, public)
    other = _key(tmp_path / "other.json", labels, public="elsewhere", test_set="split")
    assert load_answer_key(other).fingerprint == split.fingerprint == content["fingerprint"]


def test_key_without_a_test_set_is_read_by_its_public_name(tmp_path, labels):
    """A key written before keys recorded their set is private exactly when its public dataset is
    ``<repo>_private_test``; an unknown set is refused."""
    content = json.loads(_key(tmp_path / "k.json", labels).read_text())
    del content["test_set"]
    assert parse_answer_key(content, "old.json").test_set == "private"
    assert parse_answer_key({**content, "public_dataset": "p/t_test"}, "old.json").test_set == "split"
    with pytest.raises(ValueError, match="old.json: test_set must be one of private, split, labelled"):
        parse_answer_key({**content, "test_set": "public"}, "old.json")
    with pytest.raises(ValueError, match="test_set must be one of"):
        _key(tmp_path / "bad.json", labels, test_set="public")
    assert not (tmp_path / "bad.json").exists()


# Each malformed key (as parsed JSON) and the words of its refusal, which names the field, not a value.
BAD_KEYS = {
    "not an object": (lambda c: [c], "is not an answer key"),
    "no episodes": (lambda c: {**c, "episodes": []}, "names no task or no episodes"),
    "episode not an object": (lambda c: {**c, "episodes": [7, *c["episodes"][1:]]}, "must be a JSON object"),
    "label as text": (
        lambda c: {**c, "episodes": [{**c["episodes"][0], "gt_success": "false"}, *c["episodes"][1:]]},
        "every episode's gt_success must be true or false",
    ),
    "index as text": (
        lambda c: {**c, "episodes": [{**c["episodes"][0], "episode_index": "zero"}, *c["episodes"][1:]]},
        "every episode's episode_index must be integers",
    ),
    "label flipped": (
        lambda c: {
            **c,
            "episodes": [{**c["episodes"][0], "gt_success": not c["episodes"][0]["gt_success"]}]
            + c["episodes"][1:],
        },
        "its fingerprint does not match its episodes",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_KEYS))
def test_malformed_key_is_refused_naming_its_source(tmp_path, labels, case):
    """parse_answer_key refuses a malformed or edited key in one line naming its source and not its
    values."""
    edit, message = BAD_KEYS[case]
    content = edit(json.loads(_key(tmp_path / "k.json", labels).read_text()))
    with pytest.raises(ValueError) as err:
        parse_answer_key(content, "$SECRET")
    assert message in str(err.value) and "$SECRET" in str(err.value) and "\n" not in str(err.value)
    assert "zero" not in str(err.value) and "'false'" not in str(err.value)


def test_answer_keys_from_env_reads_one_key_or_a_list(tmp_path, labels, monkeypatch):
    """The variable holds one key's JSON or a JSON list of keys; each reads back as its file does, named
    ``$VAR`` or ``$VAR[i]``."""
    transfer = _key(tmp_path / "t.json", labels)
    insertion = _key(tmp_path / "i.json", ~labels, task="insertion", public="p/i_test")
    monkeypatch.setenv("SF_KEYS", transfer.read_text())
    (one,) = answer_keys_from_env("SF_KEYS")
    assert one.fingerprint == load_answer_key(transfer).fingerprint and str(one.source) == "$SF_KEYS"
    assert (one.test_set, one.public_dataset) == ("private", "silentfail/aloha_transfer_private_test")
    monkeypatch.setenv("SF_KEYS", json.dumps([json.loads(p.read_text()) for p in (transfer, insertion)]))
    both = answer_keys_from_env("SF_KEYS")
    assert [(s.task, s.test_set, str(s.source)) for s in both] == [
        ("transfer", "private", "$SF_KEYS[0]"),
        ("insertion", "split", "$SF_KEYS[1]"),
    ]
    assert both[1].fingerprint == load_answer_key(insertion).fingerprint


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (None, "environment variable SF_KEYS is not set"),
        ("", "environment variable SF_KEYS is empty"),
        (
            "{'format': 'silentfail-answer-key/1'} tail-of-the-secret",
            "environment variable SF_KEYS is not JSON",
        ),
        ("keys/transfer.json", "environment variable SF_KEYS is not JSON"),  # a path, not the key itself
        ("[]", "holds an empty list"),
        ('[{"format": "silentfail-answer-key/1"}, 3]', "answer key $SF_KEYS[0] names no task"),
    ],
)
def test_answer_keys_from_env_refuses_in_one_line_without_the_value(monkeypatch, value, message):
    """An unset, empty or non-JSON variable, or a bad key in it, is refused in one line that names the
    variable and never repeats its value."""
    if value is None:
        monkeypatch.delenv("SF_KEYS", raising=False)
    else:
        monkeypatch.setenv("SF_KEYS", value)
    with pytest.raises(ValueError) as err:
        answer_keys_from_env("SF_KEYS")
    text = str(err.value)
    assert message in text and "\n" not in text
    # No chained decoder error, which would hold the whole value.
    assert err.value.__cause__ is None and (err.value.__context__ is None or err.value.__suppress_context__)
    for part in ("tail-of-the-secret", "keys/transfer.json", "'format'"):
        assert part not in text


def test_result_records_its_set_and_the_key_by_name_only(tmp_path, labels):
    """A result names the set it was scored on, its public dataset and the key's file name, never the
    key's path."""
    path = _key(tmp_path / "operator" / "private" / "transfer.json", labels)
    result = _perfect(load_answer_key(path))
    assert result["dataset"]["root"] == "transfer.json"
    assert result["dataset"]["test_set"] == "private"
    assert result["dataset"]["public_dataset"] == "silentfail/aloha_transfer_private_test"
    assert "operator" not in json.dumps(result)


def test_result_scored_with_root_is_labelled(tmp_path, tiny_dataset):
    """`score --root` records the labelled set, the dataset's repo id and its folder's name, not its path."""
    root = tiny_dataset("transfer", n_episodes=5)
    split = load_test_split(root)
    assert (split.test_set, split.public_dataset) == ("labelled", "silentfail/aloha_transfer")
    predictions = tmp_path / "det.csv"
    predictions.write_text("episode_index,score\n" + "".join(f"{e},0.7\n" for e in split.episode_index))
    result = score_submission(
        ScoreConfig(
            root=str(root), predictions=str(predictions), out=str(tmp_path / "r.json"), n_resamples=200
        )
    )
    assert result["dataset"]["root"] == root.name and str(root.parent) not in json.dumps(result["dataset"])
    assert (result["dataset"]["test_set"], result["dataset"]["public_dataset"]) == (
        "labelled",
        "silentfail/aloha_transfer",
    )
    text = render_markdown(rank([result], {"transfer": split}))
    assert OPENING["labelled"] in text


@pytest.mark.parametrize("test_set", sorted(OPENING))
def test_each_task_opens_with_the_set_it_was_scored_on(tmp_path, labels, test_set):
    """The table opens each task's section, above its numbers, with the set its key says it is."""
    key = load_answer_key(_key(tmp_path / "k.json", labels, public="p/x", test_set=test_set))
    results = tmp_path / "results"
    results.mkdir()
    (results / "perfect_transfer.json").write_text(json.dumps(_perfect(key)))
    config = LeaderboardConfig(
        results=str(results), out=str(tmp_path / "lb.md"), answer_keys=(str(key.source),), n_resamples=200
    )
    text = write_leaderboard(config).read_text()
    section = text[text.index("## transfer") :].splitlines()
    assert section[2] == OPENING[test_set] and "ground truth" in section[4]
    for other in set(OPENING) - {test_set}:
        assert OPENING[other] not in text


def test_labelled_line_does_not_depend_on_a_name_and_unknown_set_stops(labels):
    """The labelled line is the same with or without the dataset's name (so a `--root` table and one
    rebuilt from entries that predate that record agree); an unknown set stops the table."""
    texts = []
    for public in ("", "silentfail/aloha_transfer"):
        split = make_split(
            "ds", "transfer", np.arange(N), np.ones(N, bool), ~labels, N, public_dataset=public
        )
        texts.append(render_markdown(rank([_perfect(split)], {"transfer": split})))
    assert texts[0] == texts[1] and OPENING["labelled"] in texts[0]
    entry = _perfect(split)
    entry["dataset"]["test_set"] = "public"
    with pytest.raises(ValueError, match="test_set must be one of"):
        render_markdown(rank([entry], {"transfer": split}))
    with pytest.raises(ValueError, match="test_set must be one of"):
        make_split("ds", "transfer", np.arange(N), np.ones(N, bool), ~labels, N, test_set="public")


def test_truth_from_entries_keeps_the_set_the_entries_record(tmp_path, labels):
    """A truth rebuilt from entries is the set they record (the table then matches the key's), entries
    that record different sets are refused, and an old entry scored on a key, which cannot say which set,
    is refused; an old entry scored on a dataset folder counts as labelled."""
    key = load_answer_key(_key(tmp_path / "k.json", labels, public="silentfail/aloha_transfer_test"))
    results = tmp_path / "r"
    results.mkdir()
    for name in ("a", "b"):
        (results / f"{name}_transfer.json").write_text(json.dumps(_perfect(key, name)))
    entries = load_entries(results)
    fingerprint = {"transfer": key.fingerprint[:12]}
    truth = recover_truths(entries, fingerprint, results)["transfer"]
    assert (truth.test_set, truth.public_dataset) == ("split", "silentfail/aloha_transfer_test")
    rescored = rescore_entries(entries, {"transfer": truth}, PROTOCOL)
    assert render_markdown(rank(rescored, {"transfer": truth})) == render_markdown(
        rank(rescore_entries(entries, {"transfer": key}, PROTOCOL), {"transfer": key})
    )
    entries[1]["dataset"]["test_set"] = "labelled"
    with pytest.raises(ValueError, match="the transfer entries record different test sets"):
        recover_truths(entries, fingerprint, results)
    for entry in entries:  # as results were written before they recorded their set
        del entry["dataset"]["test_set"], entry["dataset"]["public_dataset"]
    with pytest.raises(ValueError, match="was scored on an answer key but does not record which test set"):
        recover_truths(entries, fingerprint, results)
    for entry in entries:
        entry["dataset"]["root"] = "/somewhere/datasets/transfer"
    assert recover_truths(entries, fingerprint, results)["transfer"].test_set == "labelled"


def test_real_releases_write_keys_for_their_set(released_key, tmp_path):
    """A real `release --test-set` key says private and names `<repo>_private_test`; a real split release's
    key says split and names `<repo>_test`; a result scored on each records that set and the key's name."""
    private, split = load_answer_key(released_key("private")), load_answer_key(released_key("split"))
    assert (private.test_set, private.public_dataset) == ("private", "silentfail/aloha_transfer_private_test")
    assert (split.test_set, split.public_dataset) == ("split", "silentfail/aloha_transfer_test")
    for key in (private, split):
        result = _perfect(key)
        assert result["dataset"]["root"] == "transfer.json"
        assert str(key.source.parent) not in json.dumps(result)
        assert result["dataset"]["test_set"] == key.test_set
