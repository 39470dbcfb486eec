"""The ALOHA tasks, each one entry holding every fact of its own.

A task's entry names its scene files and the physics fixes they need, its bodies, how it places its
objects, its planner, its slip and bump, its perturbation presets and how strict the robot's check is.
``insertion_bump`` is a second regime of the insertion scene (its own name, dataset and presets) whose
false successes come from one event after the insertion, a bump on the held peg. A task's
success criteria, failure modes and the outcome geometry they read live in :mod:`.labels`, keyed by the task's
name. Adding a task is one entry here, its planner, and its entries there. A task holds no state: every pose
is passed in or returned.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import controllers

# Table-top height of the objects' centres at the start (m), as in ACT's pose samplers.
OBJECT_Z_M = 0.05


@dataclass(frozen=True)
class Task:
    """One ALOHA task.

    Attributes:
        name: Task key used on the CLI and in the dataset.
        description: The natural-language task string stored in every frame.
        scene_files: gym-aloha XML file per scene kind (``"ee"``, ``"joint"``).
        physics_fixes: Names of the fixes of :func:`silentfail.builder.sim.scenes.apply_fixes` this task's
        scenes get.
        object_body: The manipulated (red) object, the one that is perturbed.
        object_joint: Its free joint.
        object_geoms: Its collision geoms, whose contacts the friction perturbation governs.
        object_x_range_m: Nominal x range of the manipulated object's centre.
        object_y_range_m: Nominal y range of the manipulated object's centre.
        planner: ``planner(left_start, right_start, object_xyz, fixture_xyz)`` -> (left, right)
            :class:`silentfail.builder.sim.controllers.ArmTrajectory`.
        flag_mode: Default strictness of the robot's check (``labels.FLAG_MODES``).
        table_i: The paper's perturbations (Table I): planar_jitter_m, yaw_jitter_deg, friction_range.
        default_perturbation: The testbed's default perturbations (same keys).
        paper_plan_from: Which object pose the paper's controller plans from.
        default_plan_from: Which pose the testbed's controller plans from.
        slip_window: ``(first, last)`` control steps of the slip pulse, in the final hold.
        slip_direction: World-frame unit direction of the slip pulse on the held object.
        bump_window: ``(first, last)`` control steps at which the bump may hit the held object, or None
            for a task without one (:func:`silentfail.builder.sim.perturb.draw_setup` draws the step).
        bump_direction: World-frame unit direction of the bump's force on the held object.
        vary_appearance: Whether the task's builds vary the camera mount, lights and table per episode
            by default (:mod:`silentfail.builder.sim.appearance`); off for the paper's two regimes.
        grasp_frame: Frame at which the objects' offsets from the tool points holding them are recorded
            (after the grasp, before any slip or bump), or None for none.
        fixture_body: The second object (the socket) or None.
        fixture_joint: Its free joint, or None.
        fixture_x_range_m: Nominal x range of the fixture's centre.
        fixture_y_range_m: Nominal y range of the fixture's centre.
    """

    name: str
    description: str
    scene_files: dict[str, str]
    physics_fixes: frozenset[str]
    object_body: str
    object_joint: str
    object_geoms: tuple[str, ...]
    object_x_range_m: tuple[float, float]
    object_y_range_m: tuple[float, float]
    planner: Callable
    flag_mode: str
    table_i: dict
    default_perturbation: dict
    paper_plan_from: str
    default_plan_from: str
    slip_window: tuple[int, int]
    slip_direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    bump_window: tuple[int, int] | None = None
    bump_direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    grasp_frame: int | None = None
    vary_appearance: bool = False
    fixture_body: str | None = None
    fixture_joint: str | None = None
    fixture_x_range_m: tuple[float, float] = (0.0, 0.0)
    fixture_y_range_m: tuple[float, float] = (0.0, 0.0)

    def sample_nominal_layout(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Draw the nominal (unperturbed) object positions for one episode.

        Args:
            rng: The episode's generator.

        Returns:
            ``{"object": (3,), "fixture": (3,)}`` centre positions in metres (the fixture only if the
            task has one).
        """
        layout = {"object": _uniform_xy(rng, self.object_x_range_m, self.object_y_range_m)}
        if self.fixture_body is not None:
            layout["fixture"] = _uniform_xy(rng, self.fixture_x_range_m, self.fixture_y_range_m)
        return layout


def _uniform_xy(rng: np.random.Generator, x_range, y_range) -> np.ndarray:
    return np.array([rng.uniform(*x_range), rng.uniform(*y_range), OBJECT_Z_M])


def _plan_transfer(left_start, right_start, object_xyz, fixture_xyz):
    return controllers.plan_transfer(left_start, right_start, object_xyz)


TRANSFER = Task(
    name="transfer",
    description="Pick up the red cube with the right arm and hand it over to the left arm.",
    scene_files={
        "ee": "bimanual_viperx_end_effector_transfer_cube.xml",
        "joint": "bimanual_viperx_transfer_cube.xml",
    },
    # Multi-point CCD stays on (MuJoCo 3.8's default): with one contact point per finger a held object
    # pivots about the line through the two points and creeps out of the fingers (see scenes.py).
    physics_fixes=frozenset({"weld_torquescale", "elliptic_cone"}),
    object_body="box",
    object_joint="red_box_joint",
    object_geoms=("red_box",),
    object_x_range_m=(0.0, 0.2),
    object_y_range_m=(0.4, 0.6),
    planner=_plan_transfer,
    # The paper's regime: execution failures (a cube dropped or never handed over) that a loose,
    # telemetry-only check accepts because every arm joint tracked its command to the end.
    flag_mode="loose",
    table_i={"planar_jitter_m": 0.015, "yaw_jitter_deg": 15.0, "friction_range": (0.15, 0.9)},
    # Wider than Table I: once the grasp holds (no creep), Table I's jitter drops 3-8% of the cubes,
    # below a useful positive class; 2.5 cm / 20 degrees drops or misses about 27% (measured over
    # attempts 0-39 of seed 42 with `silentfail simulate`).
    default_perturbation={"planar_jitter_m": 0.025, "yaw_jitter_deg": 20.0, "friction_range": (0.15, 0.9)},
    # The transfer controller plans from the nominal pose, so the jitter is a real position error.
    paper_plan_from="nominal",
    default_plan_from="nominal",
    slip_window=(330, 360),
)


INSERTION = Task(
    name="insertion",
    description="Pick up the red peg and the blue socket, and insert the peg into the socket in mid-air.",
    scene_files={
        "ee": "bimanual_viperx_end_effector_insertion.xml",
        "joint": "bimanual_viperx_insertion.xml",
    },
    physics_fixes=frozenset({"weld_torquescale", "elliptic_cone"}),
    object_body="peg",
    object_joint="red_peg_joint",
    object_geoms=("red_peg",),
    object_x_range_m=(0.1, 0.2),
    object_y_range_m=(0.4, 0.6),
    planner=controllers.plan_insertion,
    # The subtle regime: both grippers hold something, and the failure is a peg that is not seated.
    flag_mode="strict",
    table_i={"planar_jitter_m": 0.005, "yaw_jitter_deg": 5.0, "friction_range": (0.15, 0.9)},
    # Planning from the nominal pose, the grippers close on the peg and the socket off their planned
    # points by up to the jitter, and the controller's meeting distance is then off by as much: at 2 cm /
    # 10 degrees 40% of the pegs stop inside the bore short of the pin (32 of attempts 0-79 of seed 42,
    # `silentfail simulate`). At 1 cm / 5 degrees none did (0 of 40) before the multi-point contacts.
    default_perturbation={"planar_jitter_m": 0.020, "yaw_jitter_deg": 10.0, "friction_range": (0.15, 0.9)},
    # The paper's insertion controller steers to the true (jittered) peg pose; ours plans from the
    # nominal one, so a peg grasped off its planned point is a real error.
    paper_plan_from="true",
    default_plan_from="nominal",
    slip_window=(345, 375),
    # The slip pushes the seated peg back out along its own axis, through the right gripper's fingers.
    slip_direction=(1.0, 0.0, 0.0),
    fixture_body="socket",
    fixture_joint="blue_socket_joint",
    fixture_x_range_m=(-0.2, -0.1),
    fixture_y_range_m=(0.4, 0.6),
    # The end of the push's waypoints. From the lift (frame 285) to the bump window (374) a held peg or
    # socket moves under 1 mm in its gripper, so this is the grasp as the rest of the episode holds it.
    grasp_frame=340,
)


INSERTION_BUMP = dataclasses.replace(
    INSERTION,
    name="insertion_bump",
    # The paper's insertion (Table I), planned from the true peg pose, so the grasp itself seats the peg:
    # every failure comes from the bump after it. The friction range is narrowed from 0.15-0.9 because
    # the force at which the seated peg starts to slide in the fingers is proportional to it (about
    # 6.5 N per unit of friction; 2.2-4 N over 0.4-0.6, measured on attempts 0-11 of seed 42): over the
    # full range no force distribution keeps clear of it, which would make the outcome a continuum of
    # partial slides. Over 0.4-0.6 a weak bump (<= 1.5 N) never moves a seated peg and a strong one
    # (4.5-5.5 N) backs it out 10-45 mm without pulling it from the fingers (at 7 N some drop).
    table_i={"planar_jitter_m": 0.005, "yaw_jitter_deg": 5.0, "friction_range": (0.15, 0.9), "bump": True},
    default_perturbation={
        "planar_jitter_m": 0.005,
        "yaw_jitter_deg": 5.0,
        "friction_range": (0.4, 0.6),
        "bump": True,
    },
    paper_plan_from="true",
    default_plan_from="true",
    # Every peg is seated by frame 373 (attempts 0-11 of seed 42: seated, gap below 0.5 mm, at frames
    # 359-373); the window ends 20 frames (0.4 s) before the last, and a backed-out peg stops within 0.1 s.
    bump_window=(374, 380),
    # Outward along the socket-peg line (world +x): the push backs the peg out of the bore, through the
    # right gripper's fingers.
    bump_direction=(1.0, 0.0, 0.0),
    # A view that changes from episode to episode, so vision cannot learn one fixed set of pixels.
    vary_appearance=True,
)

TASKS: dict[str, Task] = {t.name: t for t in (TRANSFER, INSERTION, INSERTION_BUMP)}


def get_task(name: str) -> Task:
    """Look a task up by name.

    Raises:
        ValueError: If no task has that name.
    """
    if name not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {name!r}")
    return TASKS[name]
