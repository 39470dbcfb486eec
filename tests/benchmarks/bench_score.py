"""Benchmark: scoring one upload on the leaderboard page, against validating it alone, in one run.

Usage::

    python tests/benchmarks/bench_score.py --answer-key keys/transfer.json [--repeat 3]
    python tests/benchmarks/bench_score.py            # a synthetic 150-episode answer key

It times what the page's Submit button runs, ``Board.submit`` (eval/leaderboard/publish/board.py: read, check,
score every metric with 2000 bootstrap resamples, store, rank), on a predictions file covering the
key's test episodes, and the baseline, reading and checking the same file without scoring it
(``read_predictions`` + ``check_predictions``). It prints both times (best of ``--repeat``) and
their ratio.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    """Run the benchmark and print its timings."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--answer-key", default="", help="answer key (default: a synthetic one)")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    from silentfail.eval.leaderboard.private_set.answer_key import load_answer_key, write_answer_key
    from silentfail.eval.leaderboard.publish.board import Board, ServeConfig
    from silentfail.eval.leaderboard.submission import check_predictions, read_predictions
    from silentfail.eval.leaderboard.truth import make_split

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        key = Path(args.answer_key) if args.answer_key else tmp / "key.json"
        if not args.answer_key:
            rng = np.random.default_rng(0)
            n = 150
            split = make_split(key, "transfer", np.arange(n), np.ones(n, bool), rng.random(n) < 0.6, n)
            write_answer_key(key, split, np.arange(n), ["none"] * n, "bench/test")
        split = load_answer_key(key)
        rng = np.random.default_rng(1)
        upload = tmp / "upload.csv"
        upload.write_text(
            "episode_index,score\n" + "".join(f"{e},{rng.random():.6f}\n" for e in split.episode_index)
        )
        board = Board(ServeConfig(answer_keys=(str(key),), results=str(tmp / "results")))
        check_s, score_s = [], []
        for i in range(args.repeat):
            start = time.perf_counter()
            check_predictions(read_predictions(upload), upload, split)
            check_s.append(time.perf_counter() - start)
            start = time.perf_counter()
            board.submit(upload, f"bench-{i}", split.task)
            score_s.append(time.perf_counter() - start)
    print(f"{split.task}: {len(split.episode_index)} test episodes, best of {args.repeat}")
    print(f"  read + check only   {min(check_s):8.3f} s")
    print(
        f"  submit (scored)     {min(score_s):8.3f} s   ({min(score_s) / min(check_s):.0f}x the check alone)"
    )


if __name__ == "__main__":
    main()
