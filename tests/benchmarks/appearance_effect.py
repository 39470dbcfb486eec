"""What the varied view does to the detectors: two builds that differ only in appearance, scored pairwise.

The two datasets must hold the same episodes with the same labels (one seed and settings, built with
``--appearance varied`` and ``--appearance fixed``): the script checks that their frame tables are
byte-identical, then compares each detector's test predictions (the eval's ``predictions/*.csv`` of
each) on the same episodes, with the paired bootstrap difference of the eval
(:func:`silentfail.eval.measure.compare.paired_bootstrap_ci`, 2000 resamples). Usage::

    PYTHONPATH=. python tests/benchmarks/appearance_effect.py \\
        --varied datasets/insertion_bump --varied-eval eval/results/seed42/insertion_bump/learned \\
        --fixed datasets/insertion_bump_fixed --fixed-eval eval/results/seed42/insertion_bump_fixed \\
        --out eval/results/seed42/insertion_bump/headroom/appearance.md

Prints the markdown table and writes it (and a ``.json`` beside it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from silentfail.eval.data.schema import read_parquet
from silentfail.eval.measure.compare import paired_bootstrap_ci
from silentfail.eval.measure.metrics import N_RESAMPLES, auroc, balanced_accuracy, bootstrap_ci

METRICS = {"auroc": auroc, "balanced_accuracy": balanced_accuracy}


def same_frames(a: Path, b: Path) -> bool:
    """Whether two dataset roots hold byte-identical parquet frame files (the same names, the same bytes)."""
    files_a = sorted(p.relative_to(a) for p in a.glob("data/**/*.parquet"))
    files_b = sorted(p.relative_to(b) for p in b.glob("data/**/*.parquet"))
    return (
        bool(files_a)
        and files_a == files_b
        and all((a / f).read_bytes() == (b / f).read_bytes() for f in files_a)
    )


def labels(root: Path) -> pd.Series:
    """1 for a false success, by episode index, from the attempts table of the kept episodes."""
    attempts = read_parquet(root / "meta" / "attempts.parquet")
    kept = attempts[attempts["kept"]].set_index("episode_index")
    return (~kept["gt_success"].astype(bool)).astype(int)


def compare(
    varied_eval: Path, fixed_eval: Path, y: pd.Series, task: str, names: tuple[str, str] = ("varied", "fixed")
) -> list[dict]:
    """Each detector present in both evals: its metrics on each (keys prefixed by ``names``), and the
    paired differences, first minus second."""
    first, second = names
    rows = []
    for path in sorted((varied_eval / "predictions").glob(f"{task}_*.csv")):
        detector = path.stem[len(task) + 1 :]
        other = fixed_eval / "predictions" / path.name
        if detector == "episode_index" or not other.exists():
            continue
        a = pd.read_csv(path).set_index("episode_index")["score"]
        b = pd.read_csv(other).set_index("episode_index")["score"].loc[a.index]
        truth = y.loc[a.index].to_numpy()
        row = {"detector": detector, "n_test": int(len(a))}
        for name, metric in METRICS.items():
            row[f"{first}_{name}"] = bootstrap_ci(metric, truth, a.to_numpy(), n_resamples=N_RESAMPLES)
            row[f"{second}_{name}"] = bootstrap_ci(metric, truth, b.to_numpy(), n_resamples=N_RESAMPLES)
            row[f"difference_{name}"] = paired_bootstrap_ci(
                metric, truth, a.to_numpy(), b.to_numpy(), n_resamples=N_RESAMPLES
            )
        rows.append(row)
    return rows


def _cell(value) -> str:
    point, low, high = value
    return f"{point:.3f} [{low:.3f}, {high:.3f}]" if np.isfinite(low) else f"{point:.3f}"


def _signed(value) -> str:
    point, low, high = value
    return f"{point:+.3f} [{low:+.3f}, {high:+.3f}]"


def markdown(rows: list[dict], names: tuple[str, str] = ("varied", "fixed")) -> str:
    """One row per detector: AUROC and balanced accuracy with each of ``names``, and first minus second."""
    a, b = names
    lines = [
        f"| detector | AUROC, {a} | AUROC, {b} | {a} − {b} | balanced acc., {a} "
        f"| balanced acc., {b} | {a} − {b} |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [_cell(r[f"{a}_auroc"]), _cell(r[f"{b}_auroc"]), _signed(r["difference_auroc"])]
        cells += [_cell(r[f"{a}_balanced_accuracy"]), _cell(r[f"{b}_balanced_accuracy"])]
        cells.append(_signed(r["difference_balanced_accuracy"]))
        lines.append(f"| {r['detector']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_table(out: Path, text: str, rows: list[dict]) -> None:
    """Write the markdown table to ``out`` and its rows to the ``.json`` beside it; print the table."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=2) + "\n")
    print(text)


def main() -> None:
    """Check the two builds share their frames, compare their detectors, write the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--varied", required=True, type=Path, help="dataset built with --appearance varied")
    parser.add_argument("--varied-eval", required=True, type=Path, help="its eval output folder")
    parser.add_argument("--fixed", required=True, type=Path, help="the same build with --appearance fixed")
    parser.add_argument("--fixed-eval", required=True, type=Path, help="its eval output folder")
    parser.add_argument("--out", required=True, type=Path, help="markdown file to write")
    args = parser.parse_args()
    if not same_frames(args.varied, args.fixed):
        raise SystemExit(f"{args.varied} and {args.fixed} do not hold byte-identical frame tables")
    record = json.loads((args.varied / "meta" / "silentfail_build.json").read_text())
    task = record["config"]["task"]
    y = labels(args.varied)
    if not y.equals(labels(args.fixed)):
        raise SystemExit(f"{args.varied} and {args.fixed} do not hold the same labels")
    rows = compare(args.varied_eval, args.fixed_eval, y, task)
    text = (
        f"`{args.varied}` (varied view) against `{args.fixed}` (fixed view): byte-identical frame tables "
        f"and labels; {rows[0]['n_test'] if rows else 0} test episodes; 95 % intervals, paired bootstrap "
        f"({N_RESAMPLES} resamples).\n\n" + markdown(rows)
    )
    write_table(args.out, text, rows)


if __name__ == "__main__":
    main()
