"""``silentfail simulate`` and ``silentfail build``: physics only, and one task's LeRobot dataset.

Usage examples::

    # physics only, to calibrate perturbations; the last stdout line is a JSON summary
    silentfail simulate --task transfer --episodes 100 --seed 42
    silentfail simulate --task insertion --episodes 100 --no-perturb
    silentfail simulate --task insertion_bump --episodes 300 --workers 2

    # a dataset of 500 flagged-success episodes at the default configuration
    silentfail build --task transfer --episodes 500 --seed 42 --root datasets/transfer

    # a quick one: 10 episodes, small frames; or on a Ray cluster
    silentfail build --task insertion --episodes 10 --root /tmp/ins --image-size 96x128
    silentfail build --task transfer --root /shared/transfer --backend ray --ray-address HEAD_IP:6379

Each option is defined once, in :data:`OPTIONS`, and maps to the config field of the same name
(``--image-size`` is ``BuildConfig.image_size``); ``reproduce`` takes its shared options from here.
"""

from __future__ import annotations

import argparse
import json

# Every option of the builder's subcommands, by the config field it sets: (flags, argparse keywords).
OPTIONS: dict[str, tuple[tuple[str, ...], dict]] = {
    "task": (
        ("--task",),
        {"required": True, "help": "transfer, insertion or insertion_bump (insertion, then a bump)"},
    ),
    "episodes": (
        ("--episodes",),
        {"type": int, "default": None, "help": "simulate: attempts; build: kept episodes"},
    ),
    "seed": (
        ("--seed",),
        {"type": int, "default": 42, "help": "base seed (attempt i uses SeedSequence([seed, i]))"},
    ),
    "workers": (
        ("--workers",),
        {"type": int, "default": 0, "help": "worker processes (default: one per CPU)"},
    ),
    "plan_from": (
        ("--plan-from",),
        {
            "choices": ("nominal", "true"),
            "default": None,
            "help": "object pose the controller plans from (default: the task's)",
        },
    ),
    "slip": (("--slip",), {"action": "store_true", "help": "add the slip pulse during the final hold"}),
    "preset": (
        ("--preset",),
        {
            "choices": ("default", "paper"),
            "default": "default",
            "help": "perturbations and plan pose: the testbed's default, or the paper's Table I exactly",
        },
    ),
    "flag": (
        ("--flag",),
        {
            "choices": ("loose", "strict"),
            "default": None,
            "help": "strictness of the robot's success check (default: the task's)",
        },
    ),
    "no_perturb": (("--no-perturb",), {"action": "store_true", "help": "nominal episodes, no perturbation"}),
    "jitter_m": (
        ("--jitter-m",),
        {"type": float, "default": None, "help": "override the planar jitter half-width (m)"},
    ),
    "yaw_deg": (
        ("--yaw-deg",),
        {"type": float, "default": None, "help": "override the yaw jitter half-width (deg)"},
    ),
    "friction": (("--friction",), {"default": None, "help": "override the friction range, LOW,HIGH"}),
    "root": (("--root",), {"required": True, "help": "dataset root (created; resumed if interrupted)"}),
    "image_size": (("--image-size",), {"default": "480x640", "help": "top camera HxW (default 480x640)"}),
    "vcodec": (("--vcodec",), {"default": "h264", "help": "h264 (default), hevc or libsvtav1"}),
    "backend": (("--backend",), {"choices": ("local", "ray"), "default": "local"}),
    "ray_address": (
        ("--ray-address", "--address"),
        {
            "default": "",
            "help": "Ray cluster address, HOST:PORT (backend ray; default: start or join a local one)",
        },
    ),
    "full_meshes": (
        ("--full-meshes",),
        {
            "action": "store_true",
            "help": "draw frames with gym-aloha's full meshes instead of simplified ones",
        },
    ),
    "small_part_hulls": (
        ("--small-part-hulls",),
        {
            "action": "store_true",
            "help": "draw the simplified meshes' small parts (the grippers' bolts) as convex hulls: about "
            "13%% less drawing for the same picture (not how the published datasets were drawn)",
        },
    ),
    "appearance": (
        ("--appearance",),
        {
            "choices": ("fixed", "varied"),
            "default": None,
            "help": "one camera mount, lights and table for every episode, or drawn per episode "
            "(default: the task's; varied for insertion_bump)",
        },
    ),
    "no_pin_workers": (
        ("--no-pin-workers",),
        {
            "action": "store_true",
            "help": "leave local workers to the scheduler instead of holding each to its CPUs",
        },
    ),
}
# What every physics job takes, and what only a build adds.
PHYSICS_OPTIONS = (
    "task", "episodes", "seed", "workers", "plan_from", "slip", "preset", "flag", "no_perturb", "jitter_m",
    "yaw_deg", "friction",
)  # fmt: skip
BUILD_OPTIONS = (
    "root", "image_size", "vcodec", "full_meshes", "small_part_hulls", "appearance", "backend", "ray_address",
    "no_pin_workers",
)  # fmt: skip


def add_options(parser: argparse.ArgumentParser, names, **defaults) -> None:
    """Add the named :data:`OPTIONS` to ``parser``, with ``defaults`` replacing their default values."""
    for name in names:
        flags, kwargs = OPTIONS[name]
        if name in defaults:
            kwargs = {**kwargs, "default": defaults[name]}
        parser.add_argument(*flags, dest=name, **kwargs)


def perturbation(args: argparse.Namespace):
    """The :class:`~silentfail.builder.config.PerturbationConfig` the physics options ask for."""
    from silentfail.builder.config import PerturbationConfig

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
        bump=base.bump,
    )


def physics_fields(args: argparse.Namespace) -> dict:
    """The config fields shared by ``SimulateConfig`` and ``BuildConfig``, from the physics options."""
    from silentfail.builder.config import PerturbationConfig
    from silentfail.builder.sim.tasks import get_task

    get_task(args.task)  # an unknown task is named before anything else is read
    return {
        "task": args.task,
        "seed": args.seed,
        "perturbation": perturbation(args),
        "plan_from": args.plan_from or PerturbationConfig.preset_plan_from(args.preset, args.task),
        "flag_mode": args.flag or "",
        "workers": args.workers,
    }


def run_simulate(args: argparse.Namespace) -> int:
    """Simulate the attempts and print their summary as one JSON line."""
    from silentfail.builder.build import simulate
    from silentfail.builder.config import SimulateConfig

    fields = physics_fields(args)
    cfg = SimulateConfig(n_attempts=100 if args.episodes is None else args.episodes, **fields)
    print(json.dumps(simulate(cfg)))
    return 0


def render_meshes_choice(args: argparse.Namespace) -> str:
    """The build's ``render_meshes`` from ``--full-meshes`` and ``--small-part-hulls``."""
    if args.full_meshes and args.small_part_hulls:
        raise ValueError("--full-meshes and --small-part-hulls exclude each other (hulls simplify meshes)")
    return "full" if args.full_meshes else "hulls" if args.small_part_hulls else "simplified"


def run_build(args: argparse.Namespace) -> int:
    """Build the dataset and print the build's summary as one JSON line."""
    from silentfail.builder.build import build
    from silentfail.builder.config import BuildConfig

    cfg = BuildConfig(
        root=args.root,
        n_episodes=500 if args.episodes is None else args.episodes,
        image_size=args.image_size,
        vcodec=args.vcodec,
        backend=args.backend,
        ray_address=args.ray_address,
        pin_workers=not args.no_pin_workers,
        render_meshes=render_meshes_choice(args),
        vary_appearance=None if args.appearance is None else args.appearance == "varied",
        **physics_fields(args),
    )
    print(json.dumps(build(cfg)))
    return 0


def register(subparsers) -> None:
    """Add the ``simulate`` and ``build`` subcommands."""
    sim = subparsers.add_parser("simulate", help="physics only: count labels over N attempts")
    add_options(sim, PHYSICS_OPTIONS)
    sim.set_defaults(func=run_simulate)

    bld = subparsers.add_parser("build", help="build one task's LeRobot dataset")
    add_options(bld, PHYSICS_OPTIONS + BUILD_OPTIONS)
    bld.set_defaults(func=run_build)
