r"""``silentfail eval`` and ``silentfail verify``: the paper's detectors, tables and figures; dataset checks.

Usage examples::

    # Both tasks, the default noise ladder (clean, fd, quantized, dynamixel, 0.01, 0.03, 0.1 rad/s)
    silentfail eval --root datasets/transfer --root datasets/insertion --out outputs/eval

    # Three seeds of one task, clean data only, plus a detector of your own
    silentfail eval --root ds/transfer_s1 --root ds/transfer_s2 --root ds/transfer_s3 \
        --noise clean --detector my_detector.py:MyDetector --out outputs/seeds

    # Labels re-derived at 10% stricter and looser tolerances instead of the default 0.8 and 1.25
    silentfail eval --root datasets/insertion --tolerance-scales 0.9,1.1 --out outputs/tolerance

    # The success-only and early-detection tracks' baselines on every regime, scored and tabled
    silentfail tracks --root datasets/transfer --root datasets/insertion --root datasets/insertion_bump \
        --out outputs/tracks

``silentfail tracks`` writes ``OUT/tracks.md`` (both tracks' tables per regime), ``OUT/tracks.json``
and the scored baseline entries ``OUT/entries/*.json`` (docs/tracks.md).

``silentfail eval`` writes ``OUT/results.json``, ``OUT/report.md``, ``OUT/predictions/*.csv`` (test split),
``OUT/curation/*.csv`` (out-of-fold calibrated scores for every episode, with their fold: what
``silentfail filter`` takes), ``OUT/fig*.png`` and, for
datasets that publish ``gt_criteria``, the tolerance-sensitivity table and ``OUT/frame_*.png``;
prints one JSON line with the output paths and the headline recall per dataset and detector.
"""

from __future__ import annotations

import argparse


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``eval`` subcommand to the ``silentfail`` parser.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers``.

    Returns:
        The subcommand's parser (its ``func`` default is :func:`run_eval`).
    """
    from silentfail.eval.config import DEFAULT_NOISE, DEFAULT_TOLERANCE_SCALES
    from silentfail.eval.curation.crossfit import DEFAULT_FOLDS
    from silentfail.eval.measure.metrics import N_RESAMPLES

    parser = subparsers.add_parser(
        "eval",
        help="evaluate false-success detectors on built datasets",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_roots_and_out(parser, "dataset root (repeat for several tasks or seeds; a Hub repo id also works)")
    parser.add_argument(
        "--noise",
        default=",".join(DEFAULT_NOISE),
        metavar="LEVELS",
        help="comma-separated sensor-noise levels: clean, fd, quantized, dynamixel, a velocity sigma in "
        "rad/s, or an image rung (pixel3, blur1, exposure-25, crf35, ...; docs/noise.md) "
        "(default: %(default)s)",
    )
    parser.add_argument(
        "--detector",
        action="append",
        default=[],
        metavar="FILE.py:CLASS",
        help="an extra detector class to evaluate (repeatable)",
    )
    _add_seed_and_bootstrap(
        parser,
        "classifier, noise and bootstrap seed (default: 42)",
        N_RESAMPLES,
        "bootstrap resamples, as the leaderboard's scorer (default: %(default)s)",
    )
    parser.add_argument(
        "--tolerance-scales",
        default=",".join(f"{s:g}" for s in DEFAULT_TOLERANCE_SCALES),
        metavar="SCALES",
        help="comma-separated factors on every gt_criteria tolerance for the tolerance-sensitivity "
        "table; empty skips it (default: %(default)s)",
    )
    parser.add_argument(
        "--curation-folds",
        type=int,
        default=DEFAULT_FOLDS,
        metavar="K",
        help="cross-fitting folds of the curation scores for every episode, OUT/curation/*.csv; 0 skips "
        "them (default: %(default)s)",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--overwrite", action="store_true", help="replace results already in OUT")
    parser.set_defaults(func=run_eval)
    register_verify(subparsers)  # `silentfail verify`, whose preflight eval runs first
    register_tracks(subparsers)  # `silentfail tracks`, the leaderboard's extra tracks
    return parser


def _add_roots_and_out(parser: argparse.ArgumentParser, root_help: str) -> None:
    """``--root DIR`` (repeatable, required) and ``--out OUT``, as ``eval`` and ``tracks`` both take them."""
    parser.add_argument("--root", action="append", required=True, metavar="DIR", help=root_help)
    parser.add_argument("--out", required=True, metavar="OUT", help="output directory")


def _add_seed_and_bootstrap(
    parser: argparse.ArgumentParser, seed_help: str, n_resamples: int, bootstrap_help: str
) -> None:
    """``--seed`` (default 42) and ``--n-bootstrap`` (default ``n_resamples``), as ``eval`` and ``tracks``."""
    parser.add_argument("--seed", type=int, default=42, help=seed_help)
    parser.add_argument("--n-bootstrap", type=int, default=n_resamples, help=bootstrap_help)


def _scales(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(part) for part in text.split(",") if part.strip())
    except ValueError as err:
        raise ValueError(f"tolerance_scales must be comma-separated numbers, got {text!r}") from err


def run_eval(args: argparse.Namespace) -> int:
    """Build an ``EvalConfig`` from parsed arguments, evaluate, print a summary line.

    Args:
        args: Parsed arguments of the ``eval`` subcommand.

    Returns:
        0 on success (errors propagate as exceptions to ``cli.main``).
    """
    import json
    import math
    from pathlib import Path

    from silentfail.eval.config import EvalConfig
    from silentfail.eval.evaluate import evaluate

    cfg = EvalConfig(
        roots=tuple(args.root),
        out=args.out,
        noise=tuple(level.strip() for level in args.noise.split(",") if level.strip()),
        detectors=tuple(args.detector),
        seed=args.seed,
        n_bootstrap=args.n_bootstrap,
        tolerance_scales=_scales(args.tolerance_scales),
        curation_folds=args.curation_folds,
        figures=not args.no_figures,
        overwrite=args.overwrite,
    )
    results = evaluate(cfg)
    first = results["noise_levels"][0]["name"]
    headline = {
        f"{e['dataset']}/{e['detector']}": e["aggregated"]["fs_recall"]["point"]
        for e in results["per_task"]
        if e["noise"] == first
    }
    headline = {k: (round(v, 4) if math.isfinite(v) else None) for k, v in headline.items()}
    out = Path(cfg.out)
    summary = {
        "results": str(out / "results.json"),
        "report": str(out / "report.md"),
        "fs_recall": headline,
        "seconds": round(results["timing_s"]["total"], 2),
    }
    print(json.dumps(summary))
    return 0


def register_verify(subparsers) -> argparse.ArgumentParser:
    """Add the ``verify`` subcommand to the ``silentfail`` parser."""
    from silentfail.eval.data import verify

    parser = subparsers.add_parser(
        "verify",
        help="check datasets end to end: files, schema, frames, labels, splits, stats",
        description=verify.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--root", action="append", required=True, metavar="DIR", help="dataset root (repeatable)"
    )
    parser.add_argument(
        "--no-decode", action="store_true", help="count video frames from packets instead of decoding them"
    )
    parser.set_defaults(func=run_verify)
    return parser


def run_verify(args: argparse.Namespace) -> int:
    """Verify each root; print one line per problem and one summary line per root.

    Returns:
        0 if every root is sound, 1 otherwise.
    """
    from silentfail.eval.data import verify
    from silentfail.eval.data.schema import read_info

    bad = 0
    for root in args.root:
        problems = verify.verify(root, decode=not args.no_decode)
        for problem in problems:
            print(problem)
        if problems:
            bad += 1
            print(f"{root}: {len(problems)} problem(s)")
        else:
            info = read_info(root)
            print(f"{root}: ok ({info['total_episodes']} episodes, {info.get('total_frames')} frames)")
    return 1 if bad else 0


def register_tracks(subparsers) -> argparse.ArgumentParser:
    """Add the ``tracks`` subcommand: the success-only and early-detection tracks' baselines."""
    from silentfail.eval.measure.metrics import N_RESAMPLES

    parser = subparsers.add_parser(
        "tracks",
        help="run, score and table the success-only and early-detection tracks' baselines",
        description="Run the success-only and early-detection tracks' baselines on each regime, score them "
        "with the leaderboard's scorer and write their tables: OUT/tracks.md, OUT/tracks.json, "
        "OUT/entries/*.json (docs/tracks.md).",
    )
    _add_roots_and_out(parser, "dataset root, one per regime (repeatable)")
    parser.add_argument(
        "--one-class",
        action="append",
        default=[],
        metavar="FILE.py:CLASS",
        help="an extra success-only detector: fit(episodes), score_samples(episodes) (repeatable)",
    )
    parser.add_argument(
        "--detector",
        action="append",
        default=[],
        metavar="FILE.py:CLASS",
        help="an extra early-detection detector, fit and scored at every prefix (repeatable)",
    )
    parser.add_argument(
        "--no-learned", action="store_true", help="skip the learned baselines (the autoencoder and the TCN)"
    )
    _add_seed_and_bootstrap(
        parser,
        "detector seed and bootstrap seed (default: 42)",
        N_RESAMPLES,
        "bootstrap resamples (default: %(default)s)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier run in OUT")
    parser.set_defaults(func=run_tracks)
    return parser


def run_tracks(args: argparse.Namespace) -> int:
    """Build a ``TracksConfig``, run it, print one JSON line with the outputs.

    Returns:
        0 on success (errors propagate as exceptions to ``cli.main``).
    """
    import json
    from pathlib import Path

    from silentfail.eval.tracks.run import TracksConfig
    from silentfail.eval.tracks.run import run_tracks as run

    cfg = TracksConfig(
        roots=tuple(args.root),
        out=args.out,
        one_class=tuple(args.one_class),
        detectors=tuple(args.detector),
        learned=not args.no_learned,
        seed=args.seed,
        n_bootstrap=args.n_bootstrap,
        overwrite=args.overwrite,
    )
    record = run(cfg)
    out = Path(cfg.out)
    summary = {
        "tables": str(out / "tracks.md"),
        "record": str(out / "tracks.json"),
        "entries": len(record["entries"]),
        "seconds": round(record["seconds"], 1),
    }
    print(json.dumps(summary))
    return 0
