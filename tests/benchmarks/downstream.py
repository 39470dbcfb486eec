"""What false successes cost a trained policy: ACT on three training sets of one task, closed loop.

From one silentfail dataset (every episode flagged a success by the robot's check) the study makes
three training sets: **all flagged** (the dataset as recorded), **filtered** (the episodes that
``silentfail filter`` keeps under a detector's curation scores, decided by the same
:func:`silentfail.dataset_card.filter.plan_filter`, without writing a copy) and **true successes only**
(the episodes whose ``gt_success`` holds, an oracle curator). It trains ACT on each with
``lerobot-train`` (same seed, steps, batch and policy settings), evaluates each with ``lerobot-eval``
in the testbed's environment (``--env.type=silentfail``) on the same held-out attempts (episode ``k``
is attempt ``--eval-seed + k``, the same initial state for every policy), records every policy's
outcome on every attempt, and reports:

* each policy's success rate (``gt_success`` of the closed-loop episodes) with its 95% Wilson interval;
* paired against all flagged, on the same attempts: the discordant counts (``b``: all flagged
  succeeded and this one failed; ``c``: the reverse), McNemar's exact test on them, how many
  evaluation episodes would put the observed paired difference 1.96 standard errors from zero, and
  the power the study had to detect a ``--power-delta`` change in success rate at its size.

``--curve-every N`` also saves a checkpoint every N steps and evaluates each on the first
``--curve-episodes`` held-out attempts: a learning curve of closed-loop success against steps.

Usage (a small study on CPU; every size is a knob)::

    PYTHONPATH=. nice -n 15 .venv/bin/python tests/benchmarks/downstream.py \
        --root /tmp/ds/transfer_96 --out /tmp/downstream --steps 2000 --eval-episodes 100 \
        --policy-arg=--policy.dim_model=256 --policy-arg=--policy.chunk_size=50 \
        --policy-arg=--policy.n_action_steps=50

    # At full size on a GPU machine: lerobot's ACT defaults (tests/benchmarks/downstream_gpu.sh)
    python tests/benchmarks/downstream.py --root datasets/transfer_96 --out out/downstream \
        --steps 20000 --eval-episodes 100 --device cuda --eval-device cpu

Curation scores come from ``--scores`` (an ``episode_index,score`` file) or, by default, from
``silentfail eval --curation-folds`` run on the dataset (``OUT/eval/curation/<task>_<detector>.csv``:
out-of-fold calibrated scores for every episode). Each stage is skipped when its output exists, so an
interrupted study resumes. The dataset is only read. Writes ``OUT/downstream.json`` and
``OUT/downstream.md``; prints the JSON summary last.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from paired_stats import REFERENCE, episodes_to_separate, paired_table, wilson  # this script's folder

from silentfail.builder.env.replay import env_config_of_build
from silentfail.eval.data.schema import read_parquet

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SETS = ("all_flagged", "true_success", "filtered")


# Threads per training or evaluation process (--threads): on a shared CPU one OpenMP thread is several
# times faster than two spinning against other work (ResNet-18, batch 8 at 96x128 on the 2-core machine
# under load: 3-7 s per step with one thread, 19-35 s with two).
THREADS = {"n": 1}


def _environment() -> dict:
    threads = str(THREADS["n"])
    return {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "HF_HUB_OFFLINE": "1",
        "WANDB_MODE": "disabled",
        "OMP_NUM_THREADS": threads,
        "MKL_NUM_THREADS": threads,
    }


def _run(command: list[str], log: Path) -> None:
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as stream:
        result = subprocess.run(
            command, stdout=stream, stderr=subprocess.STDOUT, env=_environment(), cwd=REPO, check=False
        )
    if result.returncode != 0:
        raise RuntimeError(f"{command[0]} exited {result.returncode}; see {log}")


def _build_config(root: Path) -> dict:
    path = root / "meta/silentfail_build.json"
    if not path.is_file():
        raise FileNotFoundError(f"no silentfail build record at {path}")
    return json.loads(path.read_text())["config"]


def _curation_scores(args, root: Path, task: str, out: Path) -> Path:
    if args.scores:
        return Path(args.scores)
    eval_out = out / "eval"
    scores = eval_out / "curation" / f"{task}_{args.detector}.csv"
    if not scores.is_file():
        command = [sys.executable, "-m", "silentfail.cli.main", "eval", "--root", str(root)]
        command += ["--out", str(eval_out), "--noise", "clean", "--no-figures", "--overwrite"]
        command += ["--curation-folds", str(args.folds), "--n-bootstrap", "200", "--tolerance-scales", ""]
        _run(command, out / "silentfail.eval.log")
    if not scores.is_file():
        raise FileNotFoundError(f"silentfail eval wrote no curation scores at {scores}")
    return scores


def filtered_episodes(args, root: Path, scores: Path) -> tuple[list[int], list[str]]:
    """The source episodes ``silentfail filter`` keeps at the study's cut, and its description of the cut.

    The same :func:`plan_filter` the CLI runs, without writing the filtered copy. A cut that removes
    nothing keeps every episode.
    """
    from silentfail.dataset_card.filter import FilterConfig, describe, plan_filter, read_scores, select

    config = FilterConfig(
        root=str(root),
        predictions=str(scores),
        out=str(Path(args.out).absolute() / "filtered_dataset_not_written"),
        threshold=None if args.drop_fraction else args.threshold,
        drop_fraction=args.drop_fraction or None,
    )
    predictions = read_scores(scores)
    removed, _ = select(
        predictions["episode_index"].to_numpy(),
        predictions["score"].to_numpy(),
        config.threshold,
        config.drop_fraction,
    )
    if not removed.any():
        every = [int(e) for e in predictions["episode_index"]]
        return every, [f"{root}: {config.operating_point} holds for no episode; the filter keeps all"]
    plan = plan_filter(config)
    return plan.kept, describe(config, plan)


def training_sets(args, root: Path, task: str, out: Path) -> dict:
    """The episode lists of the training sets in ``args.sets``, stored in OUT/sets.json."""
    path = out / "sets.json"
    if path.is_file():
        return json.loads(path.read_text())
    attempts = read_parquet(root / "meta/attempts.parquet")
    kept = attempts[attempts["kept"]].sort_values("episode_index")
    every = [int(e) for e in kept["episode_index"]]
    true = [int(e) for e in kept.loc[kept["gt_success"].astype(bool), "episode_index"]]
    sets = {"all_flagged": every, "true_success": true, "scores": None, "filter": []}
    if "filtered" in args.sets.split(","):
        scores = _curation_scores(args, root, task, out)
        sets["filtered"], sets["filter"] = filtered_episodes(args, root, scores)
        sets["scores"] = str(scores)
    path.write_text(json.dumps(sets))
    return sets


def train(args, root: Path, repo_id: str, episodes: list[int], every: list[int], out: Path) -> Path:
    """Train ACT on ``episodes`` of ``root``; returns the final checkpoint's pretrained_model."""
    model = out / "train" / "checkpoints" / "last" / "pretrained_model"
    if model.is_dir():
        return model
    command = [str(BIN / "lerobot-train"), f"--dataset.repo_id={repo_id}", f"--dataset.root={root}"]
    if episodes != every:
        command.append(f"--dataset.episodes=[{','.join(map(str, episodes))}]")
    command += [
        "--policy.type=act",
        f"--policy.device={args.device}",
        "--policy.push_to_hub=false",
        f"--steps={args.steps}",
        f"--batch_size={args.batch_size}",
        f"--seed={args.seed}",
        f"--num_workers={args.num_workers}",
        f"--save_freq={args.curve_every or args.steps}",
        f"--log_freq={max(1, args.steps // 20)}",
        "--wandb.enable=false",
        f"--output_dir={out / 'train'}",
    ]
    if args.device == "cpu":
        command.append("--policy.pretrained_backbone_weights=null")
    command += args.policy_arg
    _run(command, out / "train.log")
    return model


def evaluate(args, build: dict, image_size: str, model: Path, out: Path, n_episodes: int) -> dict:
    """lerobot-eval of ``model`` on held-out attempts ``eval_seed .. eval_seed + n_episodes - 1``.

    Returns:
        ``attempts`` and ``outcomes`` (one bool each, in attempt order), and ``eval_s_per_episode``.
    """
    info = out / "eval_info.json"
    if not info.is_file():
        preset = env_config_of_build(build["root_used"]).preset
        command = [
            str(BIN / "lerobot-eval"),
            f"--policy.path={model}",
            f"--policy.device={args.eval_device or args.device}",
            "--env.type=silentfail",
            "--env.discover_packages_path=silentfail.builder.env",
            f"--env.task={build['task']}",
            f"--env.seed={build['seed']}",
            f"--env.preset={preset}",
            f"--env.flag_mode={build['flag_mode']}",
            f"--env.image_size={image_size}",
            f"--eval.n_episodes={n_episodes}",
            f"--eval.batch_size={args.eval_batch_size}",
            f"--seed={args.eval_seed}",
            f"--output_dir={out}",
        ]
        _run(command, out.parent / f"{out.name}.log")
    result = json.loads(info.read_text())
    # lerobot-eval seeds batch i's environment j with seed + i * batch_size + j and lists the
    # outcomes in that order, so outcome k is attempt eval_seed + k for every batch size.
    outcomes = [bool(s) for s in result["per_task"][0]["metrics"]["successes"]][:n_episodes]
    return {
        "attempts": [args.eval_seed + k for k in range(len(outcomes))],
        "outcomes": outcomes,
        "eval_s_per_episode": result["overall"].get("eval_ep_s"),
    }


def learning_curve(args, build: dict, image_size: str, out: Path, final: dict) -> list[dict]:
    """Closed-loop success of every saved checkpoint on the first ``curve_episodes`` attempts.

    The last point is the final policy's first ``curve_episodes`` outcomes of the main evaluation
    (the same attempts).
    """
    points = []
    checkpoints = out / "train" / "checkpoints"
    for step in range(args.curve_every, args.steps, args.curve_every):
        model = checkpoints / f"{step:06d}" / "pretrained_model"
        if not model.is_dir():
            raise FileNotFoundError(f"no checkpoint at {model}")
        result = evaluate(args, build, image_size, model, out / f"eval_step{step:06d}", args.curve_episodes)
        points.append({"step": step, **result})
    points.append({"step": args.steps, **final, "outcomes": final["outcomes"][: args.curve_episodes]})
    for point in points:
        k, n = sum(point["outcomes"]), len(point["outcomes"])
        point.update(successes=k, n=n, wilson_95=list(wilson(k, n)))
    return points


def run_set(args, root: Path, build: dict, image_size: str, sets: dict, name: str, gt: dict) -> dict:
    """Train and evaluate one training set; its row, with per-attempt outcomes."""
    episodes = sets[name]
    out = Path(args.out).absolute() / name
    start = time.perf_counter()
    model = train(args, root, build["repo_id"], episodes, sets["all_flagged"], out)
    trained_s = time.perf_counter() - start
    result = evaluate(args, build, image_size, model, out / "eval", args.eval_episodes)
    row = {
        "set": name,
        "train_episodes": len(episodes),
        "train_false_successes": sum(not gt[e] for e in episodes),
        **result,
        "train_s_this_run": trained_s,
    }
    if args.curve_every:
        row["curve"] = learning_curve(args, build, image_size, out, result)
    return row


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The study's knobs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", required=True, help="silentfail dataset root (read only)")
    parser.add_argument("--out", required=True, help="study directory (created; resumed if it exists)")
    parser.add_argument("--scores", default="", help="curation scores, episode_index,score (default: eval's)")
    parser.add_argument("--detector", default="fused", help="detector whose curation scores filter")
    parser.add_argument("--folds", type=int, default=5, help="curation cross-fitting folds (default 5)")
    parser.add_argument("--threshold", type=float, default=0.5, help="filter: drop where score > this")
    parser.add_argument("--drop-fraction", type=float, default=0.0, help="filter: drop this share instead")
    parser.add_argument("--steps", type=int, default=200, help="training steps per policy")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0, help="training seed, the same for all three")
    parser.add_argument("--num-workers", type=int, default=0, help="dataloader workers")
    parser.add_argument("--device", default="cpu", help="training device (and evaluation's by default)")
    parser.add_argument("--eval-device", default="", help="evaluation's policy device (default: --device)")
    parser.add_argument("--threads", type=int, default=1, help="OpenMP threads per lerobot process")
    parser.add_argument("--eval-episodes", type=int, default=100, help="closed-loop episodes per policy")
    parser.add_argument(
        "--eval-batch-size",
        type=int,
        default=1,
        help="environments per lerobot-eval (above 1, lerobot runs each in a subprocess)",
    )
    parser.add_argument("--jobs", type=int, default=1, help="training sets trained and evaluated at once")
    parser.add_argument(
        "--eval-seed", type=int, default=100000, help="first held-out attempt index (the build's seed)"
    )
    parser.add_argument("--power-delta", type=float, default=0.2, help="success-rate change for the power")
    parser.add_argument("--curve-every", type=int, default=0, help="checkpoint and evaluate every N steps")
    parser.add_argument("--curve-episodes", type=int, default=20, help="episodes per learning-curve point")
    parser.add_argument(
        "--policy-arg",
        action="append",
        default=[],
        help="extra lerobot-train argument, e.g. --policy.dim_model=128",
    )
    parser.add_argument("--sets", default=",".join(SETS), help="comma-separated subset of " + ",".join(SETS))
    args = parser.parse_args(argv)
    names = args.sets.split(",")
    if any(n not in SETS for n in names) or len(set(names)) != len(names):
        parser.error(f"--sets must name distinct sets of {SETS}, got {args.sets!r}")
    if min(args.eval_episodes, args.steps, args.jobs, args.eval_batch_size) < 1:
        parser.error("--eval-episodes, --steps, --jobs and --eval-batch-size must be >= 1")
    if args.curve_every and (args.curve_every >= args.steps or args.curve_episodes > args.eval_episodes):
        parser.error("--curve-every must be < --steps, and --curve-episodes <= --eval-episodes")
    return args


def main(argv: list[str] | None = None) -> dict:
    """Run the study; writes OUT/downstream.json and OUT/downstream.md and returns the summary."""
    args = parse_args(argv)
    THREADS["n"] = args.threads
    root, out = Path(args.root).absolute(), Path(args.out).absolute()
    build = {**_build_config(root), "root_used": str(root)}
    info = json.loads((root / "meta/info.json").read_text())
    height, width = info["features"]["observation.images.top"]["shape"][:2]
    image_size = f"{height}x{width}"
    attempts = read_parquet(root / "meta/attempts.parquet")
    if args.eval_seed <= int(attempts["attempt_index"].max()):
        raise SystemExit(f"downstream: error: --eval-seed {args.eval_seed} overlaps the dataset's attempts")
    out.mkdir(parents=True, exist_ok=True)
    sets = training_sets(args, root, build["task"], out)
    kept = attempts[attempts["kept"]]
    gt = dict(zip(kept["episode_index"].astype(int), kept["gt_success"].astype(bool), strict=True))
    # A set with the episodes of one listed before it (a perfect filter keeps exactly the true
    # successes) would train the same policy again: its row is that one's.
    names = args.sets.split(",")
    same_as = {}
    for i, name in enumerate(names):
        earlier = [n for n in names[:i] if n not in same_as and sorted(sets[n]) == sorted(sets[name])]
        if earlier:
            same_as[name] = earlier[0]
    distinct = [n for n in names if n not in same_as]
    # --jobs > 1 trains and evaluates that many sets at once (each in its own lerobot processes).
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        runs = {n: pool.submit(run_set, args, root, build, image_size, sets, n, gt) for n in distinct}
        done = {n: future.result() for n, future in runs.items()}
    rows = [
        {**done[same_as[n]], "set": n, "same_episodes_as": same_as[n]} if n in same_as else done[n]
        for n in names
    ]
    reference = REFERENCE if REFERENCE in [r["set"] for r in rows] else rows[0]["set"]
    rates = [sum(r["outcomes"]) / len(r["outcomes"]) for r in rows]
    summary = {
        "root": str(root),
        "task": build["task"],
        "image_size": image_size,
        "steps": args.steps,
        "batch_size": args.batch_size,
        "seed": args.seed,
        "policy_args": args.policy_arg,
        "eval_seed": args.eval_seed,
        "eval_episodes": args.eval_episodes,
        "scores": sets["scores"],
        "filter": sets["filter"],
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, device {args.device}",
        "reference": reference,
        "power_delta": args.power_delta,
        "rows": rows,
        "paired": paired_table(rows, args.power_delta, reference),
        "episodes_to_separate_observed_extremes": episodes_to_separate(min(rates), max(rates)),
    }
    (out / "downstream.json").write_text(json.dumps(summary, indent=2))
    (out / "downstream.md").write_text(markdown(summary))
    print(markdown(summary))
    print(json.dumps({k: v for k, v in summary.items() if k != "rows"}))
    return summary


def _fmt(value, spec: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "inf"
    return format(value, spec)


def markdown(summary: dict) -> str:
    """The training sets and the paired table, as Markdown."""
    lines = [
        f"ACT on {summary['task']} at {summary['image_size']}, {summary['steps']} steps x batch "
        f"{summary['batch_size']}, seed {summary['seed']}; {summary['eval_episodes']} closed-loop "
        f"episodes per policy, attempts {summary['eval_seed']} on, the same for every policy.",
        "",
        "| training set | episodes | of which false successes | closed-loop success | 95% Wilson |"
        f" b / c vs {summary['reference']} | McNemar exact p | paired episodes to separate |"
        f" power, {summary['power_delta']:+.0%} |",
        "|---|---:|---:|---:|---|---:|---:|---:|---:|",
    ]
    rows = {r["set"]: r for r in summary["rows"]}
    for p in summary["paired"]:
        r = rows[p["set"]]
        low, high = p["wilson_95"]
        name = p["set"] + (f" (= {r['same_episodes_as']}: same episodes)" if "same_episodes_as" in r else "")
        compared = "b" in p
        lines.append(
            f"| {name} | {r['train_episodes']} | {r['train_false_successes']} | "
            f"{p['successes']}/{p['n']} ({p['rate']:.0%}) | [{low:.2f}, {high:.2f}] | "
            + (f"{p['b']} / {p['c']} | " if compared else "(reference) | ")
            + f"{_fmt(p.get('mcnemar_p'), '.3g')} | {_fmt(p.get('paired_episodes_to_separate'), '.0f')} | "
            f"{_fmt(p.get('power'), '.2f')} |"
        )
    for r in summary["rows"]:
        if "curve" in r and "same_episodes_as" not in r:
            lines += [
                "",
                f"Learning curve, {r['set']}:",
                "",
                "| step | success | 95% Wilson |",
                "|---:|---:|---|",
            ]
            for point in r["curve"]:
                low, high = point["wilson_95"]
                lines.append(
                    f"| {point['step']} | {point['successes']}/{point['n']} | [{low:.2f}, {high:.2f}] |"
                )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
