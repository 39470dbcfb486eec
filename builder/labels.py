"""The three labels of an attempt, as pure functions of recorded arrays.

``robot_flag`` sees proprioception only, the kind of check a real robot's telemetry allows.
``gt_success`` and ``failure_mode`` see privileged object poses. The split is in the signatures:
``robot_flag`` cannot be handed an object pose.
"""

from __future__ import annotations

import numpy as np

from .constants import ARM_INDICES, FPS, GRIPPER_INDICES

# --- robot_flag: proprioception only -------------------------------------------------------------
# A gripper commanded closed on nothing ends at about 0.07-0.10 normalized opening; one closed on the
# 4 cm cube or on the socket stops near 0.6, on the 2 cm peg near 0.35. Above this opening the
# fingers were stopped by something: the robot believes it is holding an object.
FLAG_MIN_HOLD_OPENING = 0.2
# The releasing gripper (transfer: right) must read at least this open at the end.
FLAG_MIN_RELEASE_OPENING = 0.8
# Arm joints must track their commands this closely over the final window (rad); a larger error means
# a collision or a stall, which a robot's controller would report.
FLAG_MAX_TRACKING_ERROR_RAD = 0.1
FLAG_WINDOW_S = 0.5

# --- gt_success: privileged object state ---------------------------------------------------------
TABLE_CLEARANCE_M = 0.06  # an object whose centre is below this height rests on the table
# Transfer: the cube must end lifted and held at the left gripper's tool point.
GT_TRANSFER_MIN_HEIGHT_M = 0.12
GT_TRANSFER_POS_TOL_M = 0.025
# Insertion, in the socket's frame: the peg's inner end within this distance of the pin's face ...
PEG_HALF_LENGTH_M = 0.06
PIN_HALF_LENGTH_M = 0.04
SOCKET_HALF_LENGTH_M = 0.06
GT_INSERT_DEPTH_TOL_M = 0.003
# ... centred on the pin's face to within half its half-height, so the end bears on the pin rather
# than on the socket's wall ...
GT_INSERT_LATERAL_TOL_M = 0.005
# ... with the two long axes within this angle (the socket's bore lets a seated peg tilt up to ~15
# degrees; beyond 20 it is jammed across the mouth).
GT_INSERT_ANGLE_TOL_DEG = 20.0

FAILURE_MODES = {
    "transfer": ("none", "dropped", "misplaced"),
    "insertion": ("none", "dropped", "not_inserted", "not_seated"),
}


def robot_flag(task: str, state: np.ndarray, action: np.ndarray) -> bool:
    """The robot's own success check, from joint telemetry.

    Args:
        task: ``"transfer"`` or ``"insertion"``.
        state: (T, 14) measured joint positions, grippers normalized (0 closed, 1 open).
        action: (T, 14) commanded joint positions.

    Returns:
        True if the episode looks successful to the robot.

    Raises:
        ValueError: On an unknown task or mismatched shapes.
    """
    if state.shape != action.shape or state.ndim != 2 or state.shape[1] != 14:
        raise ValueError(f"state and action must both be (T, 14), got {state.shape} and {action.shape}")
    window = max(1, int(FLAG_WINDOW_S * FPS))
    arm = list(ARM_INDICES)
    tracking = np.abs(state[-window:, arm] - action[-window:, arm]).max()
    left, right = state[-1, GRIPPER_INDICES[0]], state[-1, GRIPPER_INDICES[1]]
    if task == "transfer":
        holding = left >= FLAG_MIN_HOLD_OPENING and right >= FLAG_MIN_RELEASE_OPENING
    elif task == "insertion":
        holding = left >= FLAG_MIN_HOLD_OPENING and right >= FLAG_MIN_HOLD_OPENING
    else:
        raise ValueError(f"task must be 'transfer' or 'insertion', got {task!r}")
    return bool(holding and tracking <= FLAG_MAX_TRACKING_ERROR_RAD)


def _rotation(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def peg_in_socket(peg_pose: np.ndarray, socket_pose: np.ndarray) -> tuple[float, float, float]:
    """Where the peg's inner end sits in the socket's frame.

    The inner end is the end of the peg's long axis nearer the socket's centre; the pin's face is at
    ``PIN_HALF_LENGTH_M`` from the socket's centre along the socket's axis.

    Args:
        peg_pose: (7,) peg position (m) and quaternion.
        socket_pose: (7,) socket position (m) and quaternion.

    Returns:
        ``(gap_m, lateral_m, angle_deg)``: distance along the socket axis from the pin's face to the
        peg's inner end (positive: short of the pin; negative: pressed past it), the end's distance from
        the socket axis, and the angle between the two long axes.
    """
    rot = _rotation(socket_pose[3:])
    centre = rot.T @ (np.asarray(peg_pose[:3], dtype=float) - np.asarray(socket_pose[:3], dtype=float))
    axis = rot.T @ _rotation(peg_pose[3:])[:, 0]
    side = 1.0 if centre[0] >= 0 else -1.0
    axis = axis * (side if axis[0] >= 0 else -side)  # the axis pointing from the socket out to the peg
    end = centre - PEG_HALF_LENGTH_M * axis
    gap = side * end[0] - PIN_HALF_LENGTH_M
    lateral = float(np.hypot(end[1], end[2]))
    angle = float(np.rad2deg(np.arccos(min(1.0, abs(axis[0])))))
    return float(gap), lateral, angle


def failure_mode(
    task: str, object_pose: np.ndarray, grasp_site: np.ndarray, fixture_pose: np.ndarray | None = None
) -> str:
    """Classify the final privileged state; ``"none"`` means the task succeeded.

    Args:
        task: ``"transfer"`` or ``"insertion"``.
        object_pose: (7,) final pose of the manipulated object (cube or peg).
        grasp_site: (3,) final tool point of the receiving gripper (transfer: left).
        fixture_pose: (7,) final socket pose (insertion only).

    Returns:
        One of ``FAILURE_MODES[task]``.

    Raises:
        ValueError: On an unknown task or a missing socket pose for insertion.
    """
    object_pose = np.asarray(object_pose, dtype=float)
    if task == "transfer":
        if object_pose[2] < TABLE_CLEARANCE_M:
            return "dropped"
        off = float(np.linalg.norm(object_pose[:3] - np.asarray(grasp_site, dtype=float)))
        if object_pose[2] < GT_TRANSFER_MIN_HEIGHT_M or off > GT_TRANSFER_POS_TOL_M:
            return "misplaced"
        return "none"
    if task == "insertion":
        if fixture_pose is None:
            raise ValueError("insertion needs the socket's final pose")
        fixture_pose = np.asarray(fixture_pose, dtype=float)
        if min(object_pose[2], fixture_pose[2]) < TABLE_CLEARANCE_M:
            return "dropped"
        gap, lateral, angle = peg_in_socket(object_pose, fixture_pose)
        if gap > SOCKET_HALF_LENGTH_M - PIN_HALF_LENGTH_M:
            return "not_inserted"  # the peg's end has not entered the socket's mouth
        if (
            gap > GT_INSERT_DEPTH_TOL_M
            or lateral > GT_INSERT_LATERAL_TOL_M
            or angle > GT_INSERT_ANGLE_TOL_DEG
        ):
            return "not_seated"
        return "none"
    raise ValueError(f"task must be 'transfer' or 'insertion', got {task!r}")


def gt_success(
    task: str, object_pose: np.ndarray, grasp_site: np.ndarray, fixture_pose: np.ndarray | None = None
) -> bool:
    """True when the final object pose is at its target (see :func:`failure_mode` for arguments)."""
    return failure_mode(task, object_pose, grasp_site, fixture_pose) == "none"


def label_thresholds() -> dict[str, float]:
    """Every threshold above by name, for the dataset's metadata and card."""
    return {
        name: value
        for name, value in globals().items()
        if name.startswith(("FLAG_", "GT_", "TABLE_")) and isinstance(value, int | float)
    }
