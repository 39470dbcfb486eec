"""`silentfail`: build, simulate, evaluate and publish the silent-failure testbed.

Usage examples::

    # physics only, to calibrate perturbations; the last stdout line is a JSON summary
    silentfail simulate --task transfer --episodes 100 --seed 42
    silentfail simulate --task insertion --episodes 100 --no-perturb

    # a dataset of 500 flagged-success episodes at the paper's configuration
    silentfail build --task transfer --episodes 500 --seed 42 --root datasets/transfer

    # a quick one: 10 episodes, small frames
    silentfail build --task insertion --episodes 10 --root /tmp/ins --image-size 96x128

    # the main job: both tasks at the default configuration, then eval and cards
    silentfail reproduce
    silentfail reproduce --episodes 20 --image-size 96x128 --datasets /tmp/quick --out /tmp/quick

    silentfail eval --root datasets/transfer --root datasets/insertion --out outputs/eval
    silentfail card --root datasets/transfer --results outputs/eval/results.json

    # the build benchmark (from a source checkout): a one-minute smoke check, then the full run
    silentfail bench --quick
    silentfail bench
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import signal
import sys

# Subcommands owned by the later stages, and the builder's benchmark; each module exposes
# register(subparsers). They are imported only to add their parsers, and import their heavy
# dependencies inside their handlers.
_STAGE_CLIS = ("eval.cli", "eval.leaderboard.cli", "dataset_card.cli", "builder.bench_cli")


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="transfer or insertion")
    p.add_argument("--episodes", type=int, default=None, help="simulate: attempts; build: kept episodes")
    p.add_argument("--seed", type=int, default=42, help="base seed (attempt i uses SeedSequence([seed, i]))")
    p.add_argument("--workers", type=int, default=0, help="worker processes (default: one per CPU)")
    p.add_argument(
        "--plan-from",
        choices=("nominal", "true"),
        default=None,
        help="object pose the controller plans from (default: the task's, see README)",
    )
    p.add_argument("--slip", action="store_true", help="add the slip pulse during the final hold")
    p.add_argument(
        "--preset",
        choices=("default", "paper"),
        default="default",
        help="perturbations and plan pose: the testbed's default, or the paper's Table I exactly",
    )
    p.add_argument(
        "--flag",
        choices=("loose", "strict"),
        default=None,
        help="strictness of the robot's success check (default: transfer loose, insertion strict)",
    )
    p.add_argument("--no-perturb", action="store_true", help="nominal episodes, no perturbation")
    p.add_argument("--jitter-m", type=float, default=None, help="override the planar jitter half-width (m)")
    p.add_argument("--yaw-deg", type=float, default=None, help="override the yaw jitter half-width (deg)")
    p.add_argument("--friction", default=None, help="override the friction range, LOW,HIGH")


def _perturbation(args):
    from .config import PerturbationConfig

    if args.no_perturb:
        return PerturbationConfig(slip=args.slip)
    base = PerturbationConfig.preset(args.preset, args.task, slip=args.slip)
    friction = base.friction_range
    if args.friction is not None:
        try:
            friction = tuple(float(v) for v in args.friction.split(","))
        except ValueError:
            friction = ()
        if len(friction) != 2:
            raise ValueError(f"friction must be LOW,HIGH, got {args.friction!r}")
    return PerturbationConfig(
        planar_jitter_m=base.planar_jitter_m if args.jitter_m is None else args.jitter_m,
        yaw_jitter_deg=base.yaw_jitter_deg if args.yaw_deg is None else args.yaw_deg,
        friction_range=friction,
        slip=args.slip,
    )


def _plan_from(args) -> str:
    from .config import PerturbationConfig

    return args.plan_from or PerturbationConfig.preset_plan_from(args.preset, args.task)


def _run_simulate(args) -> int:
    from .build import simulate
    from .config import SimulateConfig
    from .sim.tasks import get_task

    get_task(args.task)
    cfg = SimulateConfig(
        task=args.task,
        n_attempts=100 if args.episodes is None else args.episodes,
        seed=args.seed,
        perturbation=_perturbation(args),
        plan_from=_plan_from(args),
        flag_mode=args.flag or "",
        workers=args.workers,
    )
    print(json.dumps(simulate(cfg)))
    return 0


def _run_build(args) -> int:
    from .build import build
    from .config import BuildConfig
    from .sim.tasks import get_task

    get_task(args.task)
    cfg = BuildConfig(
        task=args.task,
        root=args.root,
        n_episodes=500 if args.episodes is None else args.episodes,
        seed=args.seed,
        perturbation=_perturbation(args),
        plan_from=_plan_from(args),
        flag_mode=args.flag or "",
        image_size=args.image_size,
        workers=args.workers,
        vcodec=args.vcodec,
        backend=args.backend,
        ray_address=args.address or "",
        pin_workers=not args.no_pin_workers,
    )
    summary = build(cfg)
    print(json.dumps(summary))
    return 0


def _run_reproduce(args) -> int:
    from pathlib import Path

    from dataset_card.card import CardConfig, write_card
    from eval.config import EvalConfig
    from eval.evaluate import evaluate

    from .build import build
    from .config import BuildConfig

    roots = []
    for task in ("transfer", "insertion"):
        root = Path(args.datasets) / task
        cfg = BuildConfig(
            task=task,
            root=str(root),
            n_episodes=args.episodes,
            seed=args.seed,
            image_size=args.image_size,
            workers=args.workers,
        )
        print(json.dumps(build(cfg)))
        roots.append(str(root))
    out = Path(args.out) / "eval"
    evaluate(EvalConfig(roots=tuple(roots), out=str(out), seed=args.seed, overwrite=True))
    for root in roots:
        print(write_card(CardConfig(root=root, results=str(out / "results.json"))))
    print(out / "report.md")
    return 0


def make_parser() -> argparse.ArgumentParser:
    """The `silentfail` argument parser with every stage's subcommands."""
    parser = argparse.ArgumentParser(prog="silentfail", description=__doc__.split("\n")[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("simulate", help="physics only: count labels over N attempts")
    _add_common(sim)
    sim.set_defaults(func=_run_simulate)

    bld = sub.add_parser("build", help="build one task's LeRobot dataset")
    _add_common(bld)
    bld.add_argument("--root", required=True, help="dataset root (created; resumed if interrupted)")
    bld.add_argument("--image-size", default="480x640", help="top camera HxW (default 480x640)")
    bld.add_argument("--vcodec", default="h264", help="h264 (default), hevc or libsvtav1")
    bld.add_argument("--backend", choices=("local", "ray"), default="local")
    bld.add_argument("--address", default=None, help="Ray cluster address (backend ray)")
    bld.add_argument(
        "--no-pin-workers",
        action="store_true",
        help="leave local workers to the scheduler instead of holding each to its own CPUs",
    )
    bld.set_defaults(func=_run_build)

    rep = sub.add_parser("reproduce", help="the main job: build both tasks, evaluate them, write their cards")
    rep.add_argument("--episodes", type=int, default=500, help="kept episodes per task (default 500)")
    rep.add_argument("--seed", type=int, default=42)
    rep.add_argument("--image-size", default="480x640")
    rep.add_argument("--workers", type=int, default=0)
    rep.add_argument("--datasets", default="datasets", help="parent folder of the two dataset roots")
    rep.add_argument("--out", default="outputs", help="eval outputs go to OUT/eval")
    rep.set_defaults(func=_run_reproduce)

    for name in _STAGE_CLIS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; one line on stderr and exit code 2 for bad input."""
    parser = make_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s"
    )
    try:
        return args.func(args)
    except KeyboardInterrupt as stop:
        # A build says how far it got (builder.build.BuildInterrupted); the code is 128 + the signal, the
        # shell's code for a command a signal stopped (130 SIGINT, 143 SIGTERM).
        message = getattr(stop, "message", "interrupted")
        print(f"silentfail {args.command}: {message}", file=sys.stderr)
        return 128 + getattr(stop, "signum", signal.SIGINT)
    except (ValueError, OSError, RuntimeError) as err:
        message = " ".join(str(err).split()) or type(err).__name__  # one line, whatever the library wrote
        print(f"silentfail {args.command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
