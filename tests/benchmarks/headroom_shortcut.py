"""The bump regime's shortcut test: is a false success visible before the bump, in the grasp or the arm?

A false success of ``insertion_bump`` comes from a bump after the peg is seated. If the data let a
detector tell the outcome before the bump, the regime would test that shortcut instead of the
failure. Two measurements, on the stored train and test splits of one built dataset:

1. **The grasp.** Each kept episode's object-to-tool offsets after the grasp (the attempts table's
   ``grasp_*`` columns, recorded at the task's grasp frame): a two-sample Kolmogorov-Smirnov test
   per quantity between true and false successes, and the test-split AUROC of class-balanced
   gradient-boosted trees trained on all of them together.
2. **Everything before the bump.** Every built-in and learned detector (the paper's proprio,
   vision, force and fused ones, the frame CNN and the temporal CNN), trained and scored on episodes
   cut just before the earliest bump step of the dataset: telemetry of frames ``0 .. K-1`` and the
   frame ``K-1`` in place of the final one, where ``K`` is that step.

At chance each AUROC is near 0.5; the regime's target is at most 0.60. Intervals are the eval's
percentile bootstrap over test episodes (2000 resamples). Usage::

    PYTHONPATH=. nice -n 10 .venv/bin/python tests/benchmarks/headroom_shortcut.py \\
        --root datasets/insertion_bump --out eval/results/seed42/headroom

Writes ``OUT/shortcut.json`` and ``OUT/shortcut.md``, and prints the markdown.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from scipy.stats import ks_2samp
from sklearn.ensemble import HistGradientBoostingClassifier

from silentfail.eval.data.load import TaskData, final_frames, load_task
from silentfail.eval.detectors.learned import LEARNED_DETECTORS
from silentfail.eval.detectors.paper import BUILTIN_DETECTORS
from silentfail.eval.measure.metrics import auroc, bootstrap_ci

TARGET_AUROC = 0.60


def cut_before(data: TaskData, frame: int, frames: dict[int, np.ndarray]) -> list:
    """Each episode cut to its first ``frame`` steps, with ``frames[episode]`` as its last image."""
    keys = ("state", "velocity", "effort", "action")
    return [
        dataclasses.replace(
            ep, **{k: getattr(ep, k)[:frame] for k in keys}, final_frame=frames[ep.episode_index]
        )
        for ep in data.episodes
    ]


def grasp_table(data: TaskData) -> tuple[list[str], np.ndarray]:
    """The kept episodes' ``grasp_*`` columns, in episode order: (names, (n_episodes, k) array)."""
    kept = data.attempts[data.attempts["kept"]].set_index("episode_index")
    names = sorted(c for c in kept.columns if c.startswith("grasp_"))
    if not names:
        raise ValueError(
            f"{data.root}: the attempts table has no grasp_* columns (built before they existed)"
        )
    order = [ep.episode_index for ep in data.episodes]
    return names, kept.loc[order, names].to_numpy(float)


def _interval(y, score) -> dict:
    point, low, high = bootstrap_ci(auroc, y, score)
    return {"auroc": point, "low": low, "high": high}


def grasp_shortcut(data: TaskData, seed: int) -> dict:
    """KS tests per grasp quantity over all kept episodes, and trees on all of them (test AUROC)."""
    names, x = grasp_table(data)
    fs = data.y.astype(bool)
    tests = []
    for name, column in zip(names, x.T, strict=True):
        result = ks_2samp(column[~fs], column[fs])
        tests.append({"quantity": name, "ks": float(result.statistic), "p": float(result.pvalue)})
    trees = HistGradientBoostingClassifier(class_weight="balanced", random_state=seed)
    trees.fit(x[data.train], data.y[data.train])
    score = trees.predict_proba(x[data.test])[:, 1]
    return {"tests": tests, "trees": _interval(data.y[data.test], score), "n": int(len(x))}


def before_event(data: TaskData, seed: int) -> dict:
    """Every detector on the episodes cut just before the earliest bump step."""
    kept = data.attempts[data.attempts["kept"]]
    steps = kept.loc[kept["bump_step"] >= 0, "bump_step"]
    if steps.empty:
        raise ValueError(f"{data.root}: no kept episode was bumped (bump_step >= 0)")
    cut = int(steps.min())
    frames = final_frames(data.root, [ep.episode_index for ep in data.episodes], frame=cut - 1)
    episodes = cut_before(data, cut, frames)
    train = [episodes[i] for i in data.train]
    test = [episodes[i] for i in data.test]
    rows = []
    for cls in (*BUILTIN_DETECTORS, *LEARNED_DETECTORS):
        if cls.name == "episode_index":  # the leak audit, not a detector of anything physical
            continue
        start = time.perf_counter()
        detector = cls(random_state=seed).fit(train, data.y[data.train])
        score = detector.predict_proba(test)[:, 1]
        rows.append(
            {
                "detector": cls.name,
                **_interval(data.y[data.test], score),
                "fit_s": time.perf_counter() - start,
            }
        )
    return {"cut_frame": cut, "detectors": rows}


def markdown(result: dict) -> str:
    """The two tables of ``result``."""
    g, b = result["grasp"], result["before_event"]
    lines = [
        f"Dataset `{result['root']}`: {result['n_episodes']} kept episodes, {result['n_test']} in the test "
        f"split, {result['false_success_share']:.1%} false successes.",
        "",
        f"**The grasp** ({g['n']} episodes; KS two-sample test per quantity, true vs false successes):",
        "",
        "| quantity | KS statistic | p |",
        "|---|---|---|",
        *(f"| `{t['quantity']}` | {t['ks']:.3f} | {t['p']:.3f} |" for t in g["tests"]),
        "",
        f"Trees on all grasp quantities, test AUROC {g['trees']['auroc']:.3f} "
        f"[{g['trees']['low']:.3f}, {g['trees']['high']:.3f}] (target <= {TARGET_AUROC:.2f}).",
        "",
        f"**Before the bump** (telemetry of frames 0-{b['cut_frame'] - 1}, the image of frame "
        f"{b['cut_frame'] - 1}; test AUROC with 95% bootstrap interval):",
        "",
        "| detector | AUROC | 95% interval | at most 0.60 |",
        "|---|---|---|---|",
        *(
            f"| {r['detector']} | {r['auroc']:.3f} | [{r['low']:.3f}, {r['high']:.3f}] | "
            f"{'yes' if r['auroc'] <= TARGET_AUROC else 'no'} |"
            for r in b["detectors"]
        ),
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    """Run both measurements on one dataset and write them."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", required=True, help="a built insertion_bump dataset")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--seed", type=int, default=42, help="seed of the classifiers")
    args = parser.parse_args()
    data = load_task(args.root)
    result = {
        "root": args.root,
        "task": data.task,
        "n_episodes": len(data.episodes),
        "n_test": int(len(data.test)),
        "false_success_share": float(data.y.mean()),
        "grasp": grasp_shortcut(data, args.seed),
        "before_event": before_event(data, args.seed),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "shortcut.json").write_text(json.dumps(result, indent=2) + "\n")
    text = markdown(result)
    (out / "shortcut.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
