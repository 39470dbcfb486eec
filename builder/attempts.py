"""One attempt as a unit of work: draw its setup, simulate it, label it.

Used by both ``simulate`` (physics only) and ``build``; a worker process keeps one compiled
:class:`builder.rollout.Simulator` per task.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np

from .config import SLIP_VELOCITY_RANGE_M_S, SLIP_WINDOW, PerturbationConfig
from .labels import failure_mode, robot_flag
from .perturb import EpisodeSetup, draw_setup
from .rollout import EpisodeRecord, Simulator
from .tasks import get_task


@dataclass(frozen=True)
class AttemptSpec:
    """What every attempt of one job shares (picklable, sent to workers)."""

    task: str
    seed: int
    perturbation: PerturbationConfig
    plan_from: str

    def setup(self, index: int) -> EpisodeSetup:
        """Draw attempt ``index``'s layout and perturbations (see :func:`builder.perturb.draw_setup`)."""
        p = self.perturbation
        return draw_setup(
            get_task(self.task),
            self.seed,
            index,
            p.planar_jitter_m,
            p.yaw_jitter_deg,
            p.friction_range,
            self.plan_from,
            slip_window=SLIP_WINDOW[self.task] if p.slip else None,
            slip_velocity_range_m_s=SLIP_VELOCITY_RANGE_M_S,
        )


@dataclass
class AttemptOutcome:
    """An attempt's row for the attempts table and, if it was flagged, its recorded arrays."""

    row: dict
    record: EpisodeRecord | None


@functools.lru_cache(maxsize=2)
def worker_simulator(task: str) -> Simulator:
    """This process's compiled scenes of ``task``, built once and reused (compiling costs ~50 ms)."""
    return Simulator(get_task(task))


def run_attempt(spec: AttemptSpec, index: int, keep_record: bool = True) -> AttemptOutcome:
    """Simulate and label attempt ``index`` of the job ``spec``.

    Args:
        spec: The job.
        index: Attempt index; its randomness is SeedSequence([spec.seed, index]).
        keep_record: Return the recorded arrays of a flagged attempt (for writing).

    Returns:
        The outcome; ``row`` holds the setup, the labels and the final privileged poses.
    """
    start = time.perf_counter()
    setup = spec.setup(index)
    record = worker_simulator(spec.task).run(setup)
    fixture_final = record.fixture_pose[-1] if record.fixture_pose is not None else None
    flag = robot_flag(spec.task, record.state, record.action)
    mode = failure_mode(spec.task, record.object_pose[-1], record.grasp_site[-1], fixture_final)
    row = setup.to_row()
    row.update(robot_flag=flag, gt_success=mode == "none", failure_mode=mode)
    for name, value in zip(
        ("x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"), record.object_pose[-1], strict=True
    ):
        row[f"final_object_{name}"] = float(value)
    if fixture_final is not None:
        for name, value in zip(("x_m", "y_m", "z_m"), fixture_final[:3], strict=True):
            row[f"final_fixture_{name}"] = float(value)
    row["physics_s"] = time.perf_counter() - start
    return AttemptOutcome(row=row, record=record if (flag and keep_record) else None)


def run_block(spec: AttemptSpec, indices: list[int], keep_record: bool = True) -> list[AttemptOutcome]:
    """Run several attempts in one call (fewer round trips to a worker)."""
    return [run_attempt(spec, i, keep_record) for i in indices]


def summarize(rows: list[dict], task: str) -> dict:
    """Counts of a set of attempts: attempts, flagged, gt successes, false successes, modes."""
    from .labels import FAILURE_MODES

    flagged = [r for r in rows if r["robot_flag"]]
    summary = {
        "task": task,
        "attempts": len(rows),
        "flagged": len(flagged),
        "gt_success": sum(bool(r["gt_success"]) for r in rows),
        "false_success": sum(not r["gt_success"] for r in flagged),
    }
    summary["false_success_rate"] = summary["false_success"] / len(flagged) if flagged else float("nan")
    summary["failure_modes"] = {m: sum(r["failure_mode"] == m for r in rows) for m in FAILURE_MODES[task]}
    summary["failure_modes_flagged"] = {
        m: sum(r["failure_mode"] == m for r in flagged) for m in FAILURE_MODES[task]
    }
    summary["mean_physics_s"] = float(np.mean([r["physics_s"] for r in rows])) if rows else 0.0
    return summary
