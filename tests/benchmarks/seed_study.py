"""The dataset-seed study: each task built from several base seeds at one size, evaluated together.

Every (task, seed) dataset is built into ``DATASETS/<task>_seed<seed>`` (or taken from ``--reuse``, for
the published seed-42 roots), resuming an interrupted build and skipping a complete one; then one eval
scores them all on clean data (:func:`silentfail.eval.evaluate.evaluate`, which puts each seed's Table II
rows and the mean ± SD across seeds in its report). On top of that, this script checks the paper's two
conclusions on every seed, by paired bootstrap differences on the same test episodes:

- insertion: vision and force each beat proprioception (balanced accuracy, interval above zero);
- transfer: every paper detector is near 1 (balanced accuracy at least ``NEAR_ONE``).

Usage (the study of the published size; it takes hours on a 2-core machine and resumes after a kill)::

    PYTHONPATH=. nice python tests/benchmarks/seed_study.py --tasks transfer,insertion \\
        --seeds 42,1,2,3,4 --reuse transfer:42=datasets/transfer --reuse insertion:42=datasets/insertion \\
        --datasets datasets/seeds --out eval/results/seed_study

Writes ``OUT/eval`` (the eval's report), ``OUT/builds/<task>_seed<seed>.json`` (each build's summary
with its wall and CPU seconds, kept from the run that built it), and ``OUT/seed_study.md`` and
``.json`` (the conclusions per seed and the build times). The last stdout line is the JSON record.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from silentfail.builder.build import build
from silentfail.builder.config import BuildConfig
from silentfail.contract import WORK_DIR
from silentfail.eval.config import EvalConfig
from silentfail.eval.evaluate import evaluate
from silentfail.eval.measure.compare import paired_bootstrap_ci
from silentfail.eval.measure.metrics import N_RESAMPLES, balanced_accuracy
from tests.benchmarks.appearance_effect import labels

# Balanced accuracy from which a transfer detector counts as "near 1", the paper's transfer claim.
NEAR_ONE = 0.95
# The paper's detectors, whose conclusions the study checks.
PAPER_DETECTORS = ("proprio", "vision", "force", "fused")
# The detectors that must beat proprioception on insertion.
INSERTION_WINNERS = ("vision", "force")


def parse_reuse(items: list[str]) -> dict[tuple[str, int], str]:
    """``["task:seed=path", ...]`` as ``{(task, seed): path}``; one clear error for a malformed item."""
    out = {}
    for item in items:
        key, sep, path = item.partition("=")
        task, sep2, seed = key.partition(":")
        if not (sep and sep2 and task and path and seed.lstrip("-").isdigit()):
            raise ValueError(f"--reuse must be task:seed=path, got {item!r}")
        out[(task, int(seed))] = path
    return out


def build_all(args, reuse: dict[tuple[str, int], str], out: Path) -> list[dict]:
    """Build (or resume, or skip) every (task, seed) dataset; return one record per dataset."""
    records = []
    for task in args.tasks:
        for seed in args.seeds:
            root = reuse.get((task, seed), str(Path(args.datasets) / f"{task}_seed{seed}"))
            summary_path = out / "builds" / f"{task}_seed{seed}.json"
            cfg = BuildConfig(
                task=task,
                root=root,
                n_episodes=args.episodes,
                seed=seed,
                image_size=args.image_size,
                workers=args.workers,
            )
            # A build interrupted earlier resumes; its time then covers only the run that finished it.
            resumed = (Path(root) / WORK_DIR).exists()
            start = time.perf_counter()
            summary = build(cfg)
            if summary.get("status") != "complete":
                # Only the run that built (or finished) the dataset has its timings: keep them.
                summary["study_wall_s"] = time.perf_counter() - start
                summary["study_resumed"] = resumed
                summary_path.parent.mkdir(parents=True, exist_ok=True)
                summary_path.write_text(json.dumps(summary, indent=1))
            recorded = json.loads(summary_path.read_text()) if summary_path.exists() else {}
            records.append(
                {
                    "task": task,
                    "seed": seed,
                    "root": root,
                    "build_wall_s": recorded.get("study_wall_s"),
                    "build_resumed": bool(recorded.get("study_resumed")),
                    "build_cpu_s": sum(recorded.get("stage_cpu_s", {}).values()) or None,
                    "false_success_rate": _fs_rate(Path(root)),
                }
            )
    return records


def _fs_rate(root: Path) -> float:
    return float(labels(root).mean())


def _scores(entry: dict):
    """A per-task entry's test scores as (episode indices, scores)."""
    rows = entry["per_episode"]
    return np.array([r["episode_index"] for r in rows]), np.array([r["score"] for r in rows], float)


def conclusions(results: dict, records: list[dict], n_resamples: int) -> list[dict]:
    """For each dataset of the study: its paper detectors' balanced accuracy and whether the claim holds."""
    by_root = {str(Path(r["root"]).resolve()): r for r in records}
    rows = []
    for d in results["datasets"]:
        record = by_root.get(str(Path(d["root"]).resolve()))
        if record is None:
            continue
        entries = {
            e["detector"]: e
            for e in results["per_task"]
            if e["dataset"] == d["name"] and e["noise"] == "clean" and e["detector"] in PAPER_DETECTORS
        }
        y_all = labels(Path(d["root"]))
        row = {
            "task": record["task"],
            "seed": record["seed"],
            "dataset": d["name"],
            "balanced_accuracy": {
                k: [e["aggregated"]["balanced_accuracy"][f] for f in ("point", "ci_low", "ci_high")]
                for k, e in entries.items()
            },
            "differences": {},
        }
        if record["task"] == "insertion":
            episodes, proprio = _scores(entries["proprio"])
            y = y_all.loc[episodes].to_numpy()
            for name in INSERTION_WINNERS:
                other_episodes, score = _scores(entries[name])
                if not np.array_equal(episodes, other_episodes):
                    raise ValueError(f"{d['name']}: {name} and proprio were scored on different episodes")
                row["differences"][f"{name}-proprio"] = list(
                    paired_bootstrap_ci(balanced_accuracy, y, score, proprio, n_resamples=n_resamples)
                )
            row["holds"] = all(v[1] > 0 for v in row["differences"].values())
            row["claim"] = "vision and force beat proprio (paired interval above 0)"
        else:
            row["holds"] = all(v[0] >= NEAR_ONE for v in row["balanced_accuracy"].values())
            row["claim"] = f"every paper detector's balanced accuracy >= {NEAR_ONE}"
        row["build_wall_s"] = record["build_wall_s"]
        row["build_resumed"] = record["build_resumed"]
        row["false_success_rate"] = record["false_success_rate"]
        rows.append(row)
    return rows


def _cell(v) -> str:
    return f"{v[0]:.3f} [{v[1]:.3f}, {v[2]:.3f}]"


def markdown(rows: list[dict], results: dict, n_resamples: int) -> str:
    """The conclusions table, one row per seed, and the spread across seeds of each detector."""
    detectors = [d for d in PAPER_DETECTORS if any(d in r["balanced_accuracy"] for r in rows)]
    header = [
        "Task",
        "Seed",
        "FS rate",
        *detectors,
        "Paired difference vs proprio",
        "Claim holds",
        "Build (min)",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        diffs = "; ".join(f"{k} {v[0]:+.3f} [{v[1]:+.3f}, {v[2]:+.3f}]" for k, v in r["differences"].items())
        wall = f"{r['build_wall_s'] / 60:.0f}" if r["build_wall_s"] else "not timed here"
        wall += " (its last run; resumed)" if r["build_resumed"] else ""
        cells = [_cell(r["balanced_accuracy"][d]) if d in r["balanced_accuracy"] else "—" for d in detectors]
        lines.append(
            "| "
            + " | ".join(
                [
                    r["task"],
                    str(r["seed"]),
                    f"{r['false_success_rate']:.3f}",
                    *cells,
                    diffs or "—",
                    "yes" if r["holds"] else "**no**",
                    wall,
                ]
            )
            + " |"
        )
    spread = [
        "| Task | Detector | seeds | mean ± SD | range |",
        "|---|---|---|---|---|",
    ]
    for s in results.get("across_seeds", []):
        if s["noise"] == "clean" and s["detector"] in detectors:
            m = s["metrics"]["balanced_accuracy"]
            spread.append(
                f"| {s['task']} | {s['detector']} | {m['n']} | {m['mean']:.3f} ± {m['std']:.3f} | "
                f"{m['min']:.3f} to {m['max']:.3f} |"
            )
    return "\n".join(
        [
            "# Dataset-seed study",
            "",
            "Balanced accuracy on each seed's test split, with 95% bootstrap intervals; the paired "
            f"differences are on the same test episodes ({n_resamples} resamples). Produced by "
            "`tests/benchmarks/seed_study.py`; every seed's Table II rows are in `eval/report.md`.",
            "",
            *lines,
            "",
            "## Spread across seeds (balanced accuracy)",
            "",
            *spread,
            "",
        ]
    )


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", default="transfer,insertion", type=lambda s: s.split(","))
    parser.add_argument("--seeds", default="42,1,2,3,4", type=lambda s: [int(x) for x in s.split(",")])
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--image-size", default="480x640")
    parser.add_argument("--workers", type=int, default=0)
    parser.add_argument("--datasets", default="datasets/seeds", help="parent folder of the new builds")
    parser.add_argument("--reuse", action="append", default=[], help="task:seed=path of an existing build")
    parser.add_argument("--out", default="eval/results/seed_study")
    parser.add_argument("--n-bootstrap", type=int, default=N_RESAMPLES)
    parser.add_argument("--no-figures", action="store_true")
    args = parser.parse_args(argv)
    if len(set(args.seeds)) < 2:
        raise SystemExit(
            f"seed_study: error: --seeds must name at least two distinct seeds, got {args.seeds}"
        )
    out = Path(args.out)
    records = build_all(args, parse_reuse(args.reuse), out)
    start = time.perf_counter()
    evaluate(
        EvalConfig(
            roots=tuple(r["root"] for r in records),
            out=str(out / "eval"),
            # The study is about Table II on clean data: no noise ladder, tolerance table or curation.
            noise=("clean",),
            tolerance_scales=(),
            curation_folds=0,
            n_bootstrap=args.n_bootstrap,
            figures=not args.no_figures,
            overwrite=True,
        )
    )
    eval_s = time.perf_counter() - start
    results = json.loads((out / "eval" / "results.json").read_text())
    rows = conclusions(results, records, args.n_bootstrap)
    text = markdown(rows, results, args.n_bootstrap)
    (out / "seed_study.md").write_text(text)
    record = {"rows": rows, "eval_s": eval_s, "builds": records}
    (out / "seed_study.json").write_text(json.dumps(record, indent=1))
    print(text)
    print(json.dumps({"out": str(out), "eval_s": eval_s, "holds": [r["holds"] for r in rows]}))
    return record


if __name__ == "__main__":
    main()
