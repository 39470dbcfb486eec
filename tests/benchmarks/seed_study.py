"""The dataset-seed study: each task built from several base seeds at one size, each seed evaluated alone.

For every (task, seed), seed by seed, this script builds ``DATASETS/<task>_seed<seed>`` (or takes a
``--reuse`` root), resuming an interrupted build and skipping a complete one, evaluates it on clean data
(:func:`silentfail.eval.evaluate.evaluate`, no noise ladder, tolerance table or curation) into
``OUT/seeds/<task>_seed<seed>/``, and writes that seed's **record**, ``OUT/seeds/<task>_seed<seed>.json``:
its build's times, its false-success rate, its paper detectors' metrics with intervals, and its test
episodes' labels and scores. A seed with a record is never built or evaluated again, so the study
accumulates across runs (and machines: the records are small and committed, the datasets are not).

The table is made from the records alone, so a reader re-derives it from what is published. It checks
the paper's two conclusions on every seed, by paired bootstrap differences on the same test episodes:

- insertion: vision and force each beat proprioception (balanced accuracy, interval above zero);
- transfer: every paper detector is near 1 (balanced accuracy at least ``NEAR_ONE``);

and gives each detector's spread across seeds (mean, SD, range, and a t interval of the mean). Seeds
without a record yet are listed as missing.

``--scores-from task:seed=RESULTS.json`` makes a record from an existing eval of that seed's dataset (the
published seed-42 eval) without the dataset: the scores are that eval's, the labels are re-derived by
re-simulating the seed's attempts (physics only; labels are a function of the seed, and the re-simulated
counts must match the eval's composition, or the record is refused).

Usage (the study of the published size; hours on a 2-core machine; it resumes after a kill)::

    PYTHONPATH=. python tests/benchmarks/seed_study.py --tasks transfer,insertion --seeds 42,1,2,3,4 \\
        --scores-from transfer:42=eval/results/seed42/render_model/results.json \\
        --scores-from insertion:42=eval/results/seed42/render_model/results.json \\
        --datasets datasets/seeds --out eval/results/seed_study

``--table-only`` builds nothing and tabulates the records there are. Writes ``OUT/seed_study.md`` and
``.json``; the last stdout line is a JSON summary.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from scipy import stats

from silentfail.builder.build import build, simulate_rows
from silentfail.builder.config import BuildConfig, SimulateConfig
from silentfail.contract import WORK_DIR
from silentfail.eval.config import EvalConfig
from silentfail.eval.evaluate import across_seeds, evaluate
from silentfail.eval.leaderboard.main_track.groups import headroom
from silentfail.eval.leaderboard.main_track.table import headroom_text
from silentfail.eval.measure.compare import paired_bootstrap_ci
from silentfail.eval.measure.metrics import N_RESAMPLES, balanced_accuracy
from tests.benchmarks.appearance_effect import labels

# Balanced accuracy from which a transfer detector counts as "near 1", the paper's transfer claim.
NEAR_ONE = 0.95
# The paper's detectors, whose conclusions the study checks.
PAPER_DETECTORS = ("proprio", "vision", "force", "fused")
# The detectors that must beat proprioception on insertion.
INSERTION_WINNERS = ("vision", "force")
# The metrics a record keeps per detector (point and interval) and the table's spread reports.
METRICS = ("balanced_accuracy", "auroc", "fs_recall")
# The metric the claims and the headroom are read on.
KEY = "balanced_accuracy"


def parse_pairs(items: list[str], option: str) -> dict[tuple[str, int], str]:
    """``["task:seed=path", ...]`` as ``{(task, seed): path}``; one clear error for a malformed item."""
    out = {}
    for item in items:
        key, sep, path = item.partition("=")
        task, sep2, seed = key.partition(":")
        if not (sep and sep2 and task and path and seed.lstrip("-").isdigit()):
            raise ValueError(f"{option} must be task:seed=path, got {item!r}")
        out[(task, int(seed))] = path
    return out


def record_path(out: Path, task: str, seed: int) -> Path:
    return out / "seeds" / f"{task}_seed{seed}.json"


# --- one seed: build, evaluate, record ---------------------------------------------------------------


def build_one(args, task: str, seed: int, root: str, out: Path) -> dict:
    """Build (or resume, or skip) one dataset; return its build times, kept from the run that built it."""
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
        summary["study_wall_s"] = time.perf_counter() - start
        summary["study_resumed"] = resumed
        summary_path.parent.mkdir(parents=True, exist_ok=True)
        summary_path.write_text(json.dumps(summary, indent=1))
    recorded = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    return {
        "wall_s": recorded.get("study_wall_s"),
        "resumed": bool(recorded.get("study_resumed")),
        "cpu_s": sum(recorded.get("stage_cpu_s", {}).values()) or None,
    }


def evaluate_one(args, root: str, out_dir: Path) -> dict:
    """The clean eval of one dataset (its own report in ``out_dir``); returns its results.json."""
    evaluate(
        EvalConfig(
            roots=(root,),
            out=str(out_dir),
            noise=("clean",),
            tolerance_scales=(),
            curation_folds=0,
            n_bootstrap=args.n_bootstrap,
            figures=False,
            overwrite=True,
        )
    )
    return json.loads((out_dir / "results.json").read_text())


def make_record(task: str, seed: int, results: dict, dataset: str, y_of: dict[int, int], source: str) -> dict:
    """A seed's record from one dataset of an eval's results and the labels of its episodes."""
    entries = {
        e["detector"]: e
        for e in results["per_task"]
        if e["dataset"] == dataset and e["noise"] == "clean" and e["detector"] in PAPER_DETECTORS
    }
    missing = set(PAPER_DETECTORS) - set(entries)
    if missing:
        raise ValueError(f"{task} seed {seed}: the eval has no clean rows of {sorted(missing)}")
    episodes = [r["episode_index"] for r in entries["proprio"]["per_episode"]]
    scores = {}
    for name, e in entries.items():
        if [r["episode_index"] for r in e["per_episode"]] != episodes:
            raise ValueError(f"{task} seed {seed}: {name} and proprio were scored on different episodes")
        scores[name] = [r["score"] for r in e["per_episode"]]
    (info,) = [d for d in results["datasets"] if d["name"] == dataset]
    composition = info["composition"]
    return {
        "task": task,
        "seed": seed,
        "source": source,
        "n_episodes": info["n_episodes"],
        "false_success_rate": composition["false_success"] / composition["kept"],
        "composition": {k: composition[k] for k in ("attempts", "flagged", "kept", "false_success")},
        "metrics": {
            name: {k: [e["aggregated"][k][f] for f in ("point", "ci_low", "ci_high")] for k in METRICS}
            for name, e in entries.items()
        },
        "test": {"episode_index": episodes, "y": [int(y_of[i]) for i in episodes], "scores": scores},
        # across_seeds() takes the eval's own per-task entries; the per-episode rows are in "test".
        "per_task": [{k: v for k, v in e.items() if k != "per_episode"} for e in entries.values()],
    }


def resimulated_labels(
    task: str, seed: int, composition: dict, n_episodes: int, workers: int
) -> dict[int, int]:
    """1 for a false success by episode index, from a physics-only rerun of a build's attempts.

    The kept episodes are the first ``n_episodes`` flagged attempts by index (``builder/build.py``), so
    the rerun of the build's attempts gives every episode's label; its counts must match the build's.
    """
    cfg = SimulateConfig(task=task, n_attempts=composition["attempts"], seed=seed, workers=workers)
    rows = simulate_rows(cfg, progress=False)
    flagged = [r for r in rows if r["robot_flag"]]
    y = {e: int(not r["gt_success"]) for e, r in enumerate(flagged[:n_episodes])}
    if len(flagged) != composition["flagged"] or sum(y.values()) != composition["false_success"]:
        raise ValueError(
            f"{task} seed {seed}: the re-simulated attempts give {len(flagged)} flagged and "
            f"{sum(y.values())} false successes, the eval's dataset {composition['flagged']} and "
            f"{composition['false_success']}: they are not the same build"
        )
    return y


def run_seed(args, task: str, seed: int, reuse: dict, scores_from: dict, out: Path) -> dict:
    """Make one seed's record (building and evaluating it, or from an existing eval) and save it."""
    if (task, seed) in scores_from:
        results_path = Path(scores_from[(task, seed)])
        results = json.loads(results_path.read_text())
        (info,) = [d for d in results["datasets"] if d["task"] == task and d["seed"] == seed]
        y_of = resimulated_labels(task, seed, info["composition"], info["n_episodes"], args.workers)
        source = f"scores from {results_path}, labels re-simulated"
        record = make_record(task, seed, results, info["name"], y_of, source)
        record["build"] = {"wall_s": None, "resumed": False, "cpu_s": None}
    else:
        root = reuse.get((task, seed), str(Path(args.datasets) / f"{task}_seed{seed}"))
        build_times = build_one(args, task, seed, root, out)
        eval_dir = out / "seeds" / f"{task}_seed{seed}"
        start = time.perf_counter()
        results = evaluate_one(args, root, eval_dir)
        y = labels(Path(root))
        record = make_record(
            task, seed, results, results["datasets"][0]["name"], y.to_dict(), f"built, {eval_dir}"
        )
        record["build"] = build_times
        record["eval_s"] = time.perf_counter() - start
    path = record_path(out, task, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=1))
    return record


# --- the table, from the records ---------------------------------------------------------------------


def verdict(record: dict, n_resamples: int) -> dict:
    """Whether the paper's conclusion for the record's task holds on its seed, with the evidence."""
    metrics = record["metrics"]
    row = {"task": record["task"], "seed": record["seed"], "differences": {}}
    if record["task"] == "insertion":
        test = record["test"]
        y = np.array(test["y"])
        proprio = np.array(test["scores"]["proprio"], float)
        for name in INSERTION_WINNERS:
            score = np.array(test["scores"][name], float)
            row["differences"][f"{name}-proprio"] = list(
                paired_bootstrap_ci(balanced_accuracy, y, score, proprio, n_resamples=n_resamples)
            )
        row["holds"] = all(v[1] > 0 for v in row["differences"].values())
        row["claim"] = "vision and force beat proprio (paired interval above 0)"
    else:
        row["holds"] = all(metrics[d]["balanced_accuracy"][0] >= NEAR_ONE for d in PAPER_DETECTORS)
        row["claim"] = f"every paper detector's balanced accuracy >= {NEAR_ONE}"
    return row


def spread(records: list[dict], confidence: float = 0.95) -> list[dict]:
    """Each task and detector's point estimates across seeds: mean, SD, range, t interval of the mean."""
    per_task = [e for r in records for e in r["per_task"]]
    rows = []
    for s in across_seeds(per_task):
        if s["noise"] != "clean" or s["detector"] not in PAPER_DETECTORS:
            continue
        for key in METRICS:
            m = dict(s["metrics"][key])
            half = (
                stats.t.ppf(0.5 + confidence / 2, m["n"] - 1) * m["std"] / math.sqrt(m["n"])
                if m["n"] > 1
                else math.nan
            )
            # Every metric here lies in [0, 1], and so does its mean: the interval is clipped to it.
            m["mean_ci"] = [max(m["mean"] - half, 0.0), min(m["mean"] + half, 1.0)]
            rows.append({"task": s["task"], "detector": s["detector"], "metric": key, **m})
    return rows


def headroom_rows(records: list[dict], spreads: list[dict]) -> list[dict]:
    """How far each task's best detector is from a perfect balanced accuracy, against its interval.

    One row per task across seeds (the best mean of the seeds' points, with its t interval) and one per
    record (the seed's best point, with its bootstrap interval), by the leaderboard's rule
    (:func:`silentfail.eval.leaderboard.main_track.groups.headroom`).
    """

    def room(task, scope, detector, point, low, high):
        # The row is also the metric's value as the leaderboard keeps it (point, ci_low, ci_high).
        value = {"point": float(point), "ci_low": float(low), "ci_high": float(high)}
        return {"task": task, "scope": scope, "detector": detector, **value, **_headroom(value)}

    rows = []
    for task in dict.fromkeys(r["task"] for r in records):
        across = [s for s in spreads if s["task"] == task and s["metric"] == KEY]
        if across:
            best = max(across, key=lambda s: s["mean"])
            rows.append(room(task, "across seeds", best["detector"], best["mean"], *best["mean_ci"]))
        for r in (r for r in records if r["task"] == task):
            detector = max(PAPER_DETECTORS, key=lambda d: r["metrics"][d][KEY][0])
            rows.append(room(task, f"seed {r['seed']}", detector, *r["metrics"][detector][KEY]))
    return rows


def _headroom(value: dict) -> dict:
    return headroom({"aggregated": {KEY: value}}, KEY)


def _headroom_line(row: dict) -> str:
    """A headroom row in the words the leaderboard gives its leader's headroom."""
    scope = f"- {row['task']}, {row['scope']}, {row['detector']} {row['point']:.3f}: "
    return scope + headroom_text({"aggregated": {KEY: row}}, KEY)


def _cell(v) -> str:
    return f"{v[0]:.3f} [{v[1]:.3f}, {v[2]:.3f}]"


def _minutes(build: dict) -> str:
    if not build.get("wall_s"):
        return "not timed here (see its source)"
    return f"{build['wall_s'] / 60:.0f}" + (" (its last run; resumed)" if build["resumed"] else "")


def markdown(
    records: list[dict],
    verdicts: list[dict],
    spreads: list[dict],
    rooms: list[dict],
    missing: list,
    n_resamples: int,
) -> str:
    """The per-seed table, the spread across seeds, the headroom, and the seeds still missing."""
    header = [
        "Task",
        "Seed",
        "FS rate",
        *PAPER_DETECTORS,
        "Paired difference vs proprio",
        "Claim holds",
        "Build (min)",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r, v in zip(records, verdicts, strict=True):
        diffs = "; ".join(f"{k} {d[0]:+.3f} [{d[1]:+.3f}, {d[2]:+.3f}]" for k, d in v["differences"].items())
        cells = [_cell(r["metrics"][d]["balanced_accuracy"]) for d in PAPER_DETECTORS]
        row = [r["task"], str(r["seed"]), f"{r['false_success_rate']:.3f}", *cells, diffs or "—"]
        lines.append(
            "| " + " | ".join([*row, "yes" if v["holds"] else "**no**", _minutes(r["build"])]) + " |"
        )
    labels = {"balanced_accuracy": "balanced accuracy", "auroc": "AUROC", "fs_recall": "FS recall"}
    spread_lines = [
        "| Task | Detector | seeds | " + " | ".join(labels[k] for k in METRICS) + " |",
        "|" + "---|" * (3 + len(METRICS)),
    ]
    by_row = {}
    for s in spreads:
        by_row.setdefault((s["task"], s["detector"], s["n"]), {})[s["metric"]] = s
    for (task, detector, n), cells in by_row.items():
        spread_lines.append(
            f"| {task} | {detector} | {n} | "
            + " | ".join(
                f"{c['mean']:.3f} [{c['mean_ci'][0]:.3f}, {c['mean_ci'][1]:.3f}] "
                f"(SD {c['std']:.3f}; {c['min']:.3f} to {c['max']:.3f})"
                for c in (cells[k] for k in METRICS)
            )
            + " |"
        )
    sources = sorted({f"- {r['task']} seed {r['seed']}: {r['source']}" for r in records})
    n_test = "/".join(str(n) for n in sorted({len(r["test"]["episode_index"]) for r in records})) or "no"
    return "\n".join(
        [
            "# Dataset-seed study",
            "",
            f"Balanced accuracy on each seed's {n_test} test episodes, with 95% bootstrap intervals; the "
            f"paired differences are on the same test episodes ({n_resamples} resamples). Produced by "
            "`tests/benchmarks/seed_study.py` from the per-seed records in `seeds/` (each seed's Table II "
            "rows are in `seeds/<task>_seed<seed>/report.md`).",
            "",
            *lines,
            "",
            "## Spread across seeds",
            "",
            "Each cell: the mean over seeds of the seeds' point estimates, a 95% t interval of that "
            "mean (clipped to [0, 1]), their SD and range.",
            "",
            *spread_lines,
            "",
            "## Headroom",
            "",
            "How far each task's best detector is from a perfect balanced accuracy, against the width of "
            "its interval: across seeds the t interval above, per seed the bootstrap interval.",
            "",
            *[_headroom_line(row) for row in rooms],
            "",
            "## Seeds not yet in the study",
            "",
            *([f"- {t} seed {s}" for t, s in missing] or ["- none"]),
            "",
            "## Where each record comes from",
            "",
            *sources,
            "",
        ]
    )


def tabulate(out: Path, tasks: list[str], seeds: list[int], n_resamples: int) -> dict:
    """Write ``OUT/seed_study.md`` and ``.json`` from the records there are."""
    records, missing = [], []
    for task in tasks:
        for seed in seeds:
            path = record_path(out, task, seed)
            if path.exists():
                records.append(json.loads(path.read_text()))
            else:
                missing.append((task, seed))
    verdicts = [verdict(r, n_resamples) for r in records]
    spreads = spread(records)
    rooms = headroom_rows(records, spreads)
    text = markdown(records, verdicts, spreads, rooms, missing, n_resamples)
    (out / "seed_study.md").write_text(text)
    table = {"verdicts": verdicts, "spread": spreads, "headroom": rooms, "missing": missing}
    (out / "seed_study.json").write_text(json.dumps(table, indent=1))
    return {"text": text, "records": records, **table}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", default="transfer,insertion", type=lambda s: s.split(","))
    parser.add_argument("--seeds", default="42,1,2,3,4", type=lambda s: [int(x) for x in s.split(",")])
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--image-size", default="480x640")
    parser.add_argument("--workers", type=int, default=0)
    parser.add_argument("--datasets", default="datasets/seeds", help="parent folder of the new builds")
    parser.add_argument("--reuse", action="append", default=[], help="task:seed=path of an existing build")
    parser.add_argument(
        "--scores-from", action="append", default=[], help="task:seed=results.json of an existing eval"
    )
    parser.add_argument("--out", default="eval/results/seed_study")
    parser.add_argument("--n-bootstrap", type=int, default=N_RESAMPLES)
    parser.add_argument("--table-only", action="store_true", help="build nothing; tabulate the records")
    args = parser.parse_args(argv)
    if len(set(args.seeds)) < 2:
        raise SystemExit(
            f"seed_study: error: --seeds must name at least two distinct seeds, got {args.seeds}"
        )
    try:
        reuse = parse_pairs(args.reuse, "--reuse")
        scores_from = parse_pairs(args.scores_from, "--scores-from")
    except ValueError as err:
        raise SystemExit(f"seed_study: error: {err}") from None
    out = Path(args.out)
    if not args.table_only:
        for seed in args.seeds:  # seed by seed, so an unfinished study has whole seeds
            for task in args.tasks:
                if not record_path(out, task, seed).exists():
                    run_seed(args, task, seed, reuse, scores_from, out)
    out.mkdir(parents=True, exist_ok=True)
    table = tabulate(out, args.tasks, args.seeds, args.n_bootstrap)
    print(table["text"])
    print(
        json.dumps(
            {"out": str(out), "holds": [v["holds"] for v in table["verdicts"]], "missing": table["missing"]}
        )
    )
    return table


if __name__ == "__main__":
    main()
