"""Measure what each MuJoCo-3 fix does: nominal success per task with each subset of the fixes.

Run: python tests/benchmarks/verify_mujoco3_fixes.py [--episodes 20]

Prints, per task and fix subset, how many nominal (unperturbed) episodes end in gt_success after the
end-effector pass and after the joint replay, and the replay's robot_flag count.
"""

from __future__ import annotations

import argparse

import mujoco

from builder.labels import failure_mode, robot_flag
from builder.perturb import draw_setup
from builder.rollout import Simulator
from builder.scenes import MUJOCO3_FIXES
from builder.tasks import get_task

SUBSETS = {
    "both fixes": MUJOCO3_FIXES,
    "weld torquescale only": frozenset({"weld_torquescale"}),
    "multi-CCD off only": frozenset({"no_multiccd"}),
    "no fixes": frozenset(),
}


def ee_success(sim: Simulator, setup) -> bool:
    """Whether the end-effector pass by itself ends with the object at its target."""
    seen: dict = {}
    sim.end_effector_pass(setup, observe=lambda model, data: seen.update(data=data))
    data = seen["data"]  # the pass's own state, after its last step
    mujoco.mj_forward(sim.ee_model, data)
    return failure_mode(sim.task.name, *sim.privileged_pose(sim.ee_model, data)) == "none"


def main() -> None:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    print(f"mujoco {mujoco.__version__}, {args.episodes} nominal episodes per cell (seed 42)")
    print(f"{'task':<10} {'fixes':<24} {'ee pass ok':>10} {'replay ok':>10} {'flagged':>8}")
    for name in ("transfer", "insertion"):
        task = get_task(name)
        for label, subset in SUBSETS.items():
            sim = Simulator(task, fixes=subset)
            ee_ok = replay_ok = flagged = 0
            for i in range(args.episodes):
                setup = draw_setup(task, 42, i, 0.0, 0.0, None, "true")
                ee_ok += ee_success(sim, setup)
                record = sim.run(setup)
                fixture = record.fixture_pose[-1] if record.fixture_pose is not None else None
                replay_ok += (
                    failure_mode(name, record.object_pose[-1], record.grasp_site[-1], fixture) == "none"
                )
                flagged += robot_flag(name, record.state, record.action)
            print(f"{name:<10} {label:<24} {ee_ok:>10} {replay_ok:>10} {flagged:>8}", flush=True)


if __name__ == "__main__":
    main()
