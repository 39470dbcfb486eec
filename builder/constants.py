"""Fixed facts of the ALOHA simulation and of the dataset schema, defined once."""

# Control rate of the scripted controllers and of the recorded dataset (ACT's sim tasks).
FPS = 50
CONTROL_DT_S = 1.0 / FPS
# Every episode is exactly this long, so episode length carries no label.
EPISODE_STEPS = 400

ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
# The 14-dimensional ALOHA state/action order: six arm joints, then the normalized gripper, left then right.
JOINT_NAMES = tuple(
    [f"left_{j}" for j in ARM_JOINTS]
    + ["left_gripper"]
    + [f"right_{j}" for j in ARM_JOINTS]
    + ["right_gripper"]
)
N_JOINTS = len(JOINT_NAMES)
# Positions of the 12 arm joints (grippers excluded) inside the 14-vector.
ARM_INDICES = tuple(i for i, name in enumerate(JOINT_NAMES) if not name.endswith("gripper"))
GRIPPER_INDICES = (6, 13)

# ViperX puppet gripper finger travel (m), used to normalize gripper position to 0 (closed) .. 1 (open).
GRIPPER_OPEN_M = 0.05800
GRIPPER_CLOSED_M = 0.01844

# Arm pose at the start of every episode (ACT's START_ARM_POSE): per side, 6 arm joints then the
# two finger slides.
START_ARM_QPOS = (0.0, -0.96, 1.16, 0.0, -0.3, 0.0, 0.02239, -0.02239) * 2

ROBOT_TYPE = "aloha"
CAMERA = "top"

# Dataset feature keys (LeRobot conventions).
STATE_KEY = "observation.state"
VELOCITY_KEY = "observation.velocity"
EFFORT_KEY = "observation.effort"
ACTION_KEY = "action"
IMAGE_KEY = f"observation.images.{CAMERA}"
ROBOT_FLAG_KEY = "robot_flag"
GT_SUCCESS_KEY = "gt_success"
# LeRobot's outcome convention (pusht and lerobot's recording tools): next.done marks the last frame, and
# next.success carries the logged success there, which for this dataset is the robot's flag.
NEXT_DONE_KEY = "next.done"
NEXT_SUCCESS_KEY = "next.success"

# Where the builder puts its own records inside a LeRobot dataset root.
ATTEMPTS_FILE = "meta/attempts.parquet"
BUILD_CONFIG_FILE = "meta/silentfail_build.json"


def normalize_gripper(position_m):
    """Map a finger slide position (m) to ALOHA's normalized gripper value (0 closed, 1 open)."""
    return (position_m - GRIPPER_CLOSED_M) / (GRIPPER_OPEN_M - GRIPPER_CLOSED_M)


def unnormalize_gripper(value):
    """Inverse of :func:`normalize_gripper`: normalized gripper value to finger slide position (m)."""
    return GRIPPER_CLOSED_M + value * (GRIPPER_OPEN_M - GRIPPER_CLOSED_M)
