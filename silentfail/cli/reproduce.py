"""``silentfail reproduce``: the main job. Build every published dataset, evaluate them, write their cards.

Usage examples::

    silentfail reproduce                      # seed 42, 500 episodes per task, 480x640
    silentfail reproduce --tasks insertion_bump   # one of the three datasets
    silentfail reproduce --episodes 20 --image-size 96x128 --datasets /tmp/quick --out /tmp/quick

A build that is complete is skipped and one that was interrupted resumes, so a second run re-does only
the eval and the cards. :func:`reproduce` is the pipeline; :func:`run_reproduce` is its subcommand.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .build import add_options

# The datasets the main job publishes, each a task at its default configuration.
TASKS = ("transfer", "insertion", "insertion_bump")


@dataclass(frozen=True)
class ReproduceConfig:
    """The main job.

    Attributes:
        datasets: Parent folder of the dataset roots, one per task (``DATASETS/<task>``).
        out: Outputs folder; the eval writes to ``OUT/eval``.
        episodes: Kept episodes per task.
        seed: Base seed of every build and of the eval.
        image_size: Top camera ``HxW``.
        workers: Worker processes of each build (0: one per CPU).
        tasks: The tasks to build, evaluate and card.
    """

    datasets: str = "datasets"
    out: str = "outputs"
    episodes: int = 500
    seed: int = 42
    image_size: str = "480x640"
    workers: int = 0
    tasks: tuple[str, ...] = TASKS

    def __post_init__(self):
        """Check the task list (the build and eval configs check the rest)."""
        if not self.tasks or len(set(self.tasks)) != len(self.tasks):
            raise ValueError(f"tasks must be distinct and non-empty, got {self.tasks!r}")
        unknown = [t for t in self.tasks if t not in TASKS]
        if unknown:
            raise ValueError(f"tasks must be among {', '.join(TASKS)}, got {', '.join(unknown)}")


def reproduce(cfg: ReproduceConfig, log: Callable[[str], None] = lambda line: None) -> dict:
    """Build each task's dataset, evaluate them together, and write each dataset's card.

    Args:
        cfg: The job.
        log: Called with one line per finished step (each build's JSON summary, each card's path).

    Returns:
        ``{"roots": [...], "results": path of results.json, "report": path of report.md, "cards": [...]}``.
    """
    from silentfail.builder.build import build
    from silentfail.builder.config import BuildConfig
    from silentfail.dataset_card.card import CardConfig, write_card
    from silentfail.eval.config import EvalConfig
    from silentfail.eval.evaluate import evaluate

    roots = []
    for task in cfg.tasks:
        root = Path(cfg.datasets) / task
        build_cfg = BuildConfig(
            task=task,
            root=str(root),
            n_episodes=cfg.episodes,
            seed=cfg.seed,
            image_size=cfg.image_size,
            workers=cfg.workers,
        )
        log(json.dumps(build(build_cfg)))
        roots.append(str(root))
    out = Path(cfg.out) / "eval"
    evaluate(EvalConfig(roots=tuple(roots), out=str(out), seed=cfg.seed, overwrite=True))
    cards = []
    for root in roots:
        cards.append(str(write_card(CardConfig(root=root, results=str(out / "results.json")))))
        log(cards[-1])
    return {
        "roots": roots,
        "results": str(out / "results.json"),
        "report": str(out / "report.md"),
        "cards": cards,
    }


def run_reproduce(args: argparse.Namespace) -> int:
    """Run the main job, printing each step's line and the report's path last."""
    cfg = ReproduceConfig(
        datasets=args.datasets,
        out=args.out,
        episodes=args.episodes,
        seed=args.seed,
        image_size=args.image_size,
        workers=args.workers,
        tasks=tuple(t.strip() for t in args.tasks.split(",") if t.strip()),
    )
    print(reproduce(cfg, log=lambda line: print(line, flush=True))["report"])
    return 0


def register(subparsers) -> None:
    """Add the ``reproduce`` subcommand."""
    defaults = ReproduceConfig()
    rep = subparsers.add_parser(
        "reproduce", help="the main job: build every dataset, evaluate them, write their cards"
    )
    add_options(rep, ("episodes", "seed", "image_size", "workers"), episodes=defaults.episodes)
    rep.add_argument("--datasets", default=defaults.datasets, help="parent folder of the dataset roots")
    rep.add_argument("--out", default=defaults.out, help="eval outputs go to OUT/eval")
    rep.add_argument(
        "--tasks",
        default=",".join(defaults.tasks),
        help=f"comma-separated tasks to build, evaluate and card (default: {','.join(defaults.tasks)})",
    )
    rep.set_defaults(func=run_reproduce)
