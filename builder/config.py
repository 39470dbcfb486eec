"""Typed, validated job configurations of the builder, stored with the dataset for resume checks."""

from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass
from pathlib import Path

from .sim.labels import FLAG_MODES
from .sim.perturb import BumpDistribution
from .sim.render_model import MESHES as RENDER_MESHES
from .sim.tasks import TASKS, get_task

PRESETS = ("default", "paper")
# The Hub's repo id form, which lerobot records in the dataset's metadata.
_REPO_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[A-Za-z0-9][\w.-]*$")
# Slip perturbation (beyond the paper): speed range of the pulse on the held object during the final
# hold (each task's entry in silentfail.builder.sim.tasks gives its window and direction).
SLIP_VELOCITY_RANGE_M_S = (0.2, 0.8)
# Bump (beyond the paper; the insertion_bump task): a 20 ms force on the held object during the final
# hold (the task's entry gives its window and direction). A mixture, so the outcome is decided rather than
# graded: 40% strong bumps, well above the 2.2-4 N at which a seated peg starts to slide in the fingers,
# back it out 10-45 mm; 30% weak ones, at most 0.7 of the lowest of those forces, leave it on the pin;
# 30% none. Calibrated on attempts 0-11 of seed 42 (tasks.py); over attempts 0-299 (`silentfail
# simulate --task insertion_bump --episodes 300`) every strong bump backed the peg out 11-39 mm and no
# weak one moved it (gap to the pin at most 0.3 mm).
BUMP = BumpDistribution(
    strong_probability=0.4,
    weak_probability=0.3,
    strong_force_range_n=(4.5, 5.5),
    weak_force_range_n=(0.3, 1.5),
)


@dataclass(frozen=True)
class PerturbationConfig:
    """How each attempt is perturbed.

    Attributes:
        planar_jitter_m: Half-width of the uniform x/y jitter of the object's start (m); 0 for none.
        yaw_jitter_deg: Half-width of the uniform yaw jitter (degrees); 0 for none.
        friction_range: ``(low, high)`` of the object's friction coefficient, or None for the scene's 1.0.
        slip: Add the slip pulse during the final hold.
        bump: Add the bump (``BUMP``) during the final hold; only for a task with a bump window.
    """

    planar_jitter_m: float = 0.0
    yaw_jitter_deg: float = 0.0
    friction_range: tuple[float, float] | None = None
    slip: bool = False
    bump: bool = False

    def __post_init__(self):
        """Validate ranges."""
        if self.planar_jitter_m < 0 or self.planar_jitter_m > 0.05:
            raise ValueError(f"planar_jitter_m must be in [0, 0.05], got {self.planar_jitter_m!r}")
        if self.yaw_jitter_deg < 0 or self.yaw_jitter_deg > 90:
            raise ValueError(f"yaw_jitter_deg must be in [0, 90], got {self.yaw_jitter_deg!r}")
        if self.friction_range is not None:
            low, high = self.friction_range
            if not 0 < low <= high <= 2:
                raise ValueError(
                    f"friction_range must satisfy 0 < low <= high <= 2, got {self.friction_range!r}"
                )
            object.__setattr__(self, "friction_range", (float(low), float(high)))

    @classmethod
    def table_i(cls, task: str, slip: bool = False) -> PerturbationConfig:
        """The paper's perturbations for ``task`` (Table I)."""
        return cls(**get_task(task).table_i, slip=slip)

    @classmethod
    def default(cls, task: str, slip: bool = False) -> PerturbationConfig:
        """The testbed's default perturbations for ``task`` (its entry's ``default_perturbation``)."""
        return cls(**get_task(task).default_perturbation, slip=slip)

    @classmethod
    def preset(cls, name: str, task: str, slip: bool = False) -> PerturbationConfig:
        """``"default"`` or ``"paper"`` perturbations for ``task``."""
        if name not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS}, got {name!r}")
        return cls.default(task, slip) if name == "default" else cls.table_i(task, slip)

    @staticmethod
    def preset_plan_from(name: str, task: str) -> str:
        """Which object pose the controller plans from under preset ``name``."""
        if name not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS}, got {name!r}")
        spec = get_task(task)
        return spec.default_plan_from if name == "default" else spec.paper_plan_from

    @classmethod
    def none(cls) -> PerturbationConfig:
        """No perturbation at all: nominal episodes."""
        return cls()


def _parse_image_size(value) -> tuple[int, int]:
    if isinstance(value, str):
        parts = value.lower().split("x")
        if len(parts) != 2 or not all(p.isdigit() for p in parts):
            raise ValueError(f"image_size must be HxW, like 480x640, got {value!r}")
        value = (int(parts[0]), int(parts[1]))
    height, width = value
    if not (16 <= height <= 2160 and 16 <= width <= 3840):
        raise ValueError(f"image_size must be between 16x16 and 2160x3840, got {height}x{width}")
    if height % 2 or width % 2:
        # lerobot encodes every codec as yuv420p, whose chroma planes are half the height and width.
        raise ValueError(
            f"image_size must have an even height and width (4:2:0 video halves both), got {height}x{width}"
        )
    return int(height), int(width)


@dataclass(frozen=True)
class SimulateConfig:
    """A physics-only run: attempts are simulated and labelled, nothing is rendered or written.

    Attributes:
        task: Task name.
        n_attempts: Number of attempts to simulate.
        seed: Base seed; attempt i uses SeedSequence([seed, i]).
        perturbation: How attempts are perturbed (None: the task's default, as for a build).
        plan_from: ``"nominal"`` or ``"true"``: which object pose the controller plans from.
        flag_mode: Strictness of the robot's check, ``"loose"`` or ``"strict"``; empty: the task's.
        workers: Worker processes (0: one per CPU).
    """

    task: str
    n_attempts: int = 100
    seed: int = 42
    perturbation: PerturbationConfig | None = None
    plan_from: str = ""
    flag_mode: str = ""
    workers: int = 0

    def __post_init__(self):
        """Validate and fill defaults."""
        _check_task(self.task)
        _fill_perturbation(self)
        if not isinstance(self.n_attempts, int) or self.n_attempts < 1:
            raise ValueError(f"n_attempts must be an integer >= 1, got {self.n_attempts!r}")
        _check_seed(self.seed)
        _check_plan_from(self, self.task)
        _check_flag_mode(self, self.task)
        _check_workers(self, self.workers)


@dataclass(frozen=True)
class BuildConfig:
    """A dataset build: simulate until ``n_episodes`` flagged-success episodes are kept, then write them.

    Attributes:
        task: Task name.
        root: Dataset root directory (created; must not hold a different build).
        n_episodes: Flagged-success episodes to keep.
        seed: Base seed; attempt i uses SeedSequence([seed, i]).
        perturbation: How attempts are perturbed.
        plan_from: ``"nominal"`` or ``"true"``; empty selects the task's default.
        flag_mode: Strictness of the robot's check, ``"loose"`` or ``"strict"``; empty: the task's.
        image_size: ``(height, width)`` of the top camera in pixels.
        workers: Worker processes (0: one per CPU).
        max_attempts: Give up after this many attempts (0: 20 per requested episode).
        vcodec: Video codec for LeRobot's encoder (``"h264"``, ``"hevc"`` or ``"libsvtav1"``).
        repo_id: LeRobot repo id recorded in the dataset's metadata.
        backend: ``"local"`` (process pool) or ``"ray"``.
        ray_address: Ray cluster address for the ray backend (empty: start or join a local one).
        pin_workers: Hold each local worker to its own share of the CPUs
            (``silentfail.builder.backends.core_groups``).
        render_meshes: What the frames are drawn with: ``"simplified"`` (a render-only copy of the joint
            scene with simplified meshes, :mod:`silentfail.builder.sim.render_model`), ``"hulls"`` (the
            same with the meshes' small parts drawn as convex hulls) or ``"full"`` (gym-aloha's meshes,
            as physics uses them). Only the video differs.
        vary_appearance: Draw each episode's camera mount, lights and table colour from its attempt's
            seed (:mod:`silentfail.builder.sim.appearance`); None: the task's default. Only the video
            differs.
    """

    task: str
    root: str
    n_episodes: int = 500
    seed: int = 42
    perturbation: PerturbationConfig | None = None
    plan_from: str = ""
    flag_mode: str = ""
    image_size: tuple[int, int] | str = (480, 640)
    workers: int = 0
    max_attempts: int = 0
    vcodec: str = "h264"
    repo_id: str = ""
    backend: str = "local"
    ray_address: str = ""
    pin_workers: bool = True
    render_meshes: str = "simplified"
    vary_appearance: bool | None = None

    def __post_init__(self):
        """Validate and fill defaults."""
        _check_task(self.task)
        if not isinstance(self.n_episodes, int) or self.n_episodes < 1:
            raise ValueError(f"n_episodes must be an integer >= 1, got {self.n_episodes!r}")
        _check_seed(self.seed)
        _fill_perturbation(self)
        _check_plan_from(self, self.task)
        _check_flag_mode(self, self.task)
        object.__setattr__(self, "image_size", _parse_image_size(self.image_size))
        _check_workers(self, self.workers)
        if not isinstance(self.max_attempts, int) or self.max_attempts < 0:
            raise ValueError(f"max_attempts must be an integer >= 0, got {self.max_attempts!r}")
        if self.max_attempts == 0:
            object.__setattr__(self, "max_attempts", 20 * self.n_episodes)
        if self.max_attempts < self.n_episodes:
            raise ValueError(
                f"max_attempts must be >= n_episodes ({self.n_episodes}), got {self.max_attempts!r}"
            )
        if self.vcodec not in ("h264", "hevc", "libsvtav1"):
            raise ValueError(f"vcodec must be one of h264, hevc, libsvtav1, got {self.vcodec!r}")
        if not self.repo_id:
            object.__setattr__(self, "repo_id", f"silentfail/aloha_{self.task}")
        if not _REPO_ID.match(self.repo_id):
            raise ValueError(f"repo_id must look like USER/NAME, got {self.repo_id!r}")
        if self.backend not in ("local", "ray"):
            raise ValueError(f"backend must be 'local' or 'ray', got {self.backend!r}")
        if self.ray_address and self.backend != "ray":
            raise ValueError(f"ray_address is for backend 'ray', got it with backend {self.backend!r}")
        if not isinstance(self.pin_workers, bool):
            raise ValueError(f"pin_workers must be true or false, got {self.pin_workers!r}")
        if self.render_meshes not in RENDER_MESHES:
            raise ValueError(
                f"render_meshes must be one of {', '.join(RENDER_MESHES)}, got {self.render_meshes!r}"
            )
        if self.vary_appearance is None:
            object.__setattr__(self, "vary_appearance", get_task(self.task).vary_appearance)
        if not isinstance(self.vary_appearance, bool):
            raise ValueError(f"vary_appearance must be true, false or null, got {self.vary_appearance!r}")
        if not str(self.root):
            raise ValueError("root must be a directory path, got ''")
        object.__setattr__(self, "root", str(Path(self.root).expanduser().absolute()))

    @property
    def n_test(self) -> int:
        """Size of the fixed test split: 150 at 500 episodes, 30% otherwise."""
        return 150 if self.n_episodes == 500 else round(0.3 * self.n_episodes)

    def data_fingerprint(self) -> dict:
        """The fields that determine the data; a resumed build must match them exactly.

        Workers, their pinning, backend and address change only how fast the data is made, not what it
        is; nor does ``max_attempts``, which only decides when a build gives up, so a build that gave up
        resumes with a larger one.
        """
        d = self.to_dict()
        for key in ("workers", "pin_workers", "backend", "ray_address", "root", "max_attempts"):
            d.pop(key)
        return d

    def to_dict(self) -> dict:
        """JSON-ready dict of every field."""
        d = dataclasses.asdict(self)
        d["image_size"] = list(self.image_size)
        pert = d["perturbation"]
        if pert["friction_range"] is not None:
            pert["friction_range"] = list(pert["friction_range"])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> BuildConfig:
        """Inverse of :meth:`to_dict`."""
        # A record from before render_meshes existed was drawn with the full meshes, and one from before
        # vary_appearance with the scene's one appearance.
        d = {"render_meshes": "full", "vary_appearance": False, **d}
        pert = dict(d.pop("perturbation"))
        if pert.get("friction_range") is not None:
            pert["friction_range"] = tuple(pert["friction_range"])
        return cls(perturbation=PerturbationConfig(**pert), **{**d, "image_size": tuple(d["image_size"])})


def _check_task(task: str) -> None:
    if task not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {task!r}")


def _fill_perturbation(cfg) -> None:
    """Give a frozen config without perturbations its task's default, then check its bump.

    Builds and physics-only runs share the default, so a physics-only run of a build's seed has the
    build's attempts.
    """
    if cfg.perturbation is None:
        object.__setattr__(cfg, "perturbation", PerturbationConfig.default(cfg.task))
    if cfg.perturbation.bump and get_task(cfg.task).bump_window is None:
        raise ValueError(f"perturbation.bump needs a task with a bump window, got task {cfg.task!r}")


def _check_seed(seed) -> None:
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")


def _check_plan_from(cfg, task: str) -> None:
    if not cfg.plan_from:
        object.__setattr__(cfg, "plan_from", get_task(task).default_plan_from)
    if cfg.plan_from not in ("nominal", "true"):
        raise ValueError(f"plan_from must be 'nominal' or 'true', got {cfg.plan_from!r}")


def _check_flag_mode(cfg, task: str) -> None:
    if not cfg.flag_mode:
        object.__setattr__(cfg, "flag_mode", get_task(task).flag_mode)
    if cfg.flag_mode not in FLAG_MODES:
        raise ValueError(f"flag_mode must be one of {FLAG_MODES}, got {cfg.flag_mode!r}")


def _check_workers(cfg, workers) -> None:
    if not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an integer >= 0, got {workers!r}")
    if workers == 0:
        object.__setattr__(cfg, "workers", os.cpu_count() or 1)
