"""``silentfail score``, ``leaderboard``, ``release`` and ``serve``: the leaderboard's four jobs.

Usage examples::

    # Validate and score one submission file against a labelled dataset's test split.
    silentfail score --root data/transfer --predictions mydet_transfer.csv --out results/mydet_transfer.json

    # ... or against the private answer key of a released test split.
    silentfail score --answer-key keys/transfer.json --predictions mydet_transfer.csv --out results/r.json

    # ... and print its paired difference against the current leader of a directory of entries.
    silentfail score --root data/transfer --predictions mydet_transfer.csv --out mydet_transfer.json \
        --results eval/leaderboard/entries

    # A track submission (success-only or early detection): the predictions and their protocol.
    silentfail score --root data/insertion --predictions mydet_insertion_early.csv \
        --protocol mydet_protocol.json --out results/mydet_insertion_early.json

    # Re-score every result in a directory against its task's ground truth, and rank them (the tracks'
    # results, if any, get their own tables after the main track's).
    silentfail leaderboard --root data/transfer --root data/insertion --results results --out leaderboard.md

    # ... without the datasets: each task's truth rebuilt from its entries' own labels, accepted only at
    # the fingerprint a table made from the dataset printed.
    silentfail leaderboard --results eval/leaderboard/entries --out eval/leaderboard/LEADERBOARD.md \
        --truth-from-entries insertion=9fcc20f1060f --truth-from-entries transfer=e25b01274fae

    # Cut a labelled dataset into a public train dataset, a public test dataset without labels and a
    # private answer key.
    silentfail release --root data/transfer --out public/transfer --answer-key keys/transfer.json

    # Publish a build from a secret seed whole, as the leaderboard's private test set (no train part),
    # checked to share data/transfer's settings (eval/leaderboard/OPERATING.md).
    silentfail release --test-set --root private/transfer --regime-of data/transfer --out public/private \
        --answer-key keys/transfer.json

    # The submission web page (a Gradio app, the one a Hugging Face Space runs).
    silentfail serve --answer-key keys/transfer.json --answer-key keys/insertion.json --results space_results

    # ... on a Space: the answer keys' JSON (one key or a list) in the secret SILENTFAIL_ANSWER_KEYS.
    silentfail serve --answer-keys-env SILENTFAIL_ANSWER_KEYS --results results --host 0.0.0.0

    # ... taking success-only submissions too: each task's labelled training data (a release's
    # <repo>_train) gives its calibration set (early-detection submissions need only the key).
    silentfail serve --answer-key keys/transfer.json --train-root public/transfer/aloha_transfer_train \
        --results space_results

The submission format is described in ``eval/leaderboard/SUBMITTING.md``.
"""

from __future__ import annotations

import argparse

from silentfail.contract import TRAIN_SPLIT
from silentfail.eval.data.verify import preflight


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``score``, ``leaderboard``, ``release`` and ``serve`` subcommands to the parser."""
    score = subparsers.add_parser("score", help="validate and score a leaderboard submission")
    truth = score.add_mutually_exclusive_group(required=True)
    truth.add_argument("--root", default="", help="labelled dataset root (its test split is scored)")
    truth.add_argument("--answer-key", default="", help="answer key from `silentfail release`")
    score.add_argument("--predictions", required=True, help="submission file, .csv or .parquet")
    score.add_argument("--out", required=True, help="result JSON to write (must not exist)")
    score.add_argument("--name", default="", help="submission name (default: the file's stem)")
    score.add_argument("--n-resamples", type=int, default=2000, help="bootstrap resamples per metric")
    score.add_argument("--random-state", type=int, default=42, help="bootstrap seed")
    score.add_argument(
        "--results",
        default="",
        help="directory of leaderboard entries: also print the paired difference against its current leader",
    )
    score.add_argument(
        "--protocol",
        default="",
        metavar="PROTOCOL.json",
        help="a track submission's protocol (success-only or early detection; docs/tracks.md)",
    )
    score.add_argument(
        "--train-root",
        default="",
        metavar="DIR",
        help="with --answer-key and a success-only protocol: the labelled training dataset (a release's "
        "<repo>_train) that defines the calibration set",
    )
    score.set_defaults(func=run_score)

    board = subparsers.add_parser(
        "leaderboard", help="re-score results against the ground truth and rank them into a Markdown table"
    )
    board.add_argument("--results", required=True, help="directory of result JSON files from `score`")
    board.add_argument("--out", required=True, help="Markdown file to write")
    board.add_argument(
        "--root", action="append", default=[], help="labelled dataset root, one per task (repeatable)"
    )
    board.add_argument(
        "--answer-key", action="append", default=[], help="answer key, one per task (repeatable)"
    )
    board.add_argument(
        "--truth-from-entries",
        action="append",
        default=[],
        metavar="TASK=FINGERPRINT",
        help="rebuild TASK's ground truth from its entries' labels, accepted only at this fingerprint "
        "(at least 12 hex digits, from a table made with --root) (repeatable)",
    )
    board.add_argument(
        "--train-root",
        action="append",
        default=[],
        metavar="DIR",
        help="labelled training dataset of a task scored with --answer-key, for its success-only results' "
        "calibration set (repeatable)",
    )
    board.set_defaults(func=run_leaderboard)

    release = subparsers.add_parser(
        "release", help="public train and label-free test datasets plus a private answer key"
    )
    release.add_argument("--root", required=True, help="labelled dataset root to cut")
    release.add_argument(
        "--out", required=True, help="folder to create: OUT/<name>_train and OUT/<name>_test"
    )
    release.add_argument("--answer-key", required=True, help="answer key JSON to create (keep it private)")
    release.add_argument("--repo-id", default="", help="public repo id prefix (default: the build's)")
    release.add_argument(
        "--test-set",
        action="store_true",
        help="publish every episode as one label-free test set, OUT/<name>_private_test, with no train part "
        "(a build from a secret seed: eval/leaderboard/OPERATING.md)",
    )
    release.add_argument(
        "--regime-of",
        default="",
        metavar="PUBLIC_ROOT",
        help="with --test-set: the public labelled dataset whose settings the test set must share",
    )
    release.set_defaults(func=run_release)

    serve = subparsers.add_parser("serve", help="the leaderboard's submission page (Gradio)")
    keys = serve.add_mutually_exclusive_group(required=True)
    keys.add_argument("--answer-key", action="append", help="answer key file, one per task (repeatable)")
    keys.add_argument(
        "--answer-keys-env",
        metavar="VAR",
        help="environment variable (a Space secret) holding the answer keys' JSON, one key or a list of "
        "them, read in memory and never written to disk",
    )
    serve.add_argument("--results", required=True, help="directory the scored submissions are stored in")
    serve.add_argument(
        "--train-root",
        action="append",
        default=[],
        metavar="DIR",
        help="labelled training dataset of a task (a release's <repo>_train), whose calibration set lets the "
        "page take that task's success-only submissions (repeatable)",
    )
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on (a Space uses 0.0.0.0)")
    serve.add_argument("--port", type=int, default=7860, help="port (default 7860, as on a Space)")
    serve.set_defaults(func=run_serve)


def _placing_line(placing: dict, results: str, n_test: int, n_resamples: int) -> str:
    from silentfail.eval.leaderboard.main_track.groups import PRIMARY_METRIC
    from silentfail.eval.leaderboard.main_track.text import difference_text

    shared = f", shared with {placing['n_sharing']} other(s)" if placing["n_sharing"] else ""
    place = f"rank {placing['rank']} of {placing['n_ranked']}{shared}"
    if placing["leader"] is None:
        return f"no {placing['task']} entries in {results}: it would lead, {place}"
    versus = placing["vs_leader"]
    verdict = "separated" if versus["separated"] else "not separated"
    point = "n/a" if placing["leader_point"] is None else f"{placing['leader_point']:.3f}"
    return (
        f"against the current leader {placing['leader']} ({PRIMARY_METRIC} {point}): "
        f"{difference_text(versus)}, paired bootstrap on the same {n_test} test episodes "
        f"({n_resamples} resamples), {verdict}; {place}"
    )


def run_score(args: argparse.Namespace) -> int:
    """Score one submission; print the primary metric and the result path.

    With ``--results``, also print its paired difference against that directory's current leader and
    the rank it would get there.
    """
    from silentfail.eval.leaderboard.main_track.groups import PRIMARY_METRIC
    from silentfail.eval.leaderboard.main_track.scoring import ScoreConfig, score_submission
    from silentfail.eval.leaderboard.main_track.table import score_against_leader

    if args.root:
        preflight(args.root)  # one line naming the first missing or unreadable file
    if args.train_root:
        preflight(args.train_root, splits=(TRAIN_SPLIT,))  # a release's <repo>_train has no test split
    config = ScoreConfig(
        root=args.root,
        answer_key=args.answer_key,
        predictions=args.predictions,
        out=args.out,
        name=args.name,
        n_resamples=args.n_resamples,
        random_state=args.random_state,
        protocol=args.protocol,
        train_root=args.train_root,
    )
    if config.protocol:
        return _score_track(config, args.results)
    if args.results:
        result, placing = score_against_leader(config, args.results)
    else:
        result, placing = score_submission(config), None
    value = result["aggregated"][PRIMARY_METRIC]
    point = "n/a" if value["point"] is None else f"{value['point']:.3f}"
    print(f"{result['submission']} ({result['task']}): {PRIMARY_METRIC} {point}; wrote {config.out}")
    if placing is not None:
        n_test = result["dataset"]["n_episodes"]
        print(_placing_line(placing, args.results, n_test, config.n_resamples))
    return 0


def _score_track(config, results: str) -> int:
    """Score a track submission; print its headline numbers and the result path."""
    from silentfail.eval.leaderboard.tracks.scoring import alpha_key, score_track_submission
    from silentfail.eval.leaderboard.tracks.table import RANK_ALPHA, RANKINGS

    if results:
        raise ValueError(
            "--results places a main-track submission; rank a track's with `silentfail leaderboard`"
        )
    result = score_track_submission(config)
    metric = RANKINGS[result["track"]].metric
    value = result["aggregated"][metric]["point"]
    point = "n/a" if value is None else f"{value:.3f}"
    extra = ""
    if result["track"] == "success_only":
        far = result["aggregated"][alpha_key("false_alarm_rate", RANK_ALPHA)]["point"]
        extra = f" (false-alarm rate {'n/a' if far is None else f'{far:.3f}'} on the test true successes)"
    where = f"{result['submission']} ({result['task']}, {result['track']})"
    print(f"{where}: {metric} {point}{extra}; wrote {config.out}")
    return 0


def run_leaderboard(args: argparse.Namespace) -> int:
    """Re-score and rank the results in a directory and write the Markdown leaderboard."""
    from silentfail.eval.leaderboard.publish.markdown import LeaderboardConfig, write_leaderboard

    for root in args.root:
        preflight(root)
    for root in args.train_root:
        preflight(root, splits=(TRAIN_SPLIT,))
    config = LeaderboardConfig(
        results=args.results,
        out=args.out,
        roots=tuple(args.root),
        answer_keys=tuple(args.answer_key),
        truth_from_entries=tuple(args.truth_from_entries),
        train_roots=tuple(args.train_root),
    )
    out = write_leaderboard(config)
    print(f"wrote {out}")
    return 0


def run_release(args: argparse.Namespace) -> int:
    """Write the public datasets and the answer key; print where each went."""
    from silentfail.eval.leaderboard.private_set.release import ReleaseConfig, release

    preflight(args.root)
    config = ReleaseConfig(
        root=args.root,
        out=args.out,
        answer_key=args.answer_key,
        repo_id=args.repo_id,
        test_set=args.test_set,
        regime_of=args.regime_of,
    )
    written = release(config)
    print(" ".join(f"{k}={v}" for k, v in written.items()))
    return 0


def run_serve(args: argparse.Namespace) -> int:
    """Start the submission page and serve it until interrupted."""
    from silentfail.eval.leaderboard.publish.board import ServeConfig
    from silentfail.eval.leaderboard.publish.space import launch

    for root in args.train_root:
        preflight(root, splits=(TRAIN_SPLIT,))
    config = ServeConfig(
        answer_keys=tuple(args.answer_key or ()),
        results=args.results,
        answer_keys_env=args.answer_keys_env or "",
        train_roots=tuple(args.train_root),
    )
    launch(config, host=args.host, port=args.port)
    return 0
