"""What the card says about each label threshold, outcome column, failure mode and drawn quantity.

The builder's names (thresholds, ``outcome_*`` and ``appearance_*`` columns, failure modes) come from
the data; this module gives them the units, groups and prose a reader needs, keyed by task. A name
not listed here is still shown, with its name only.
"""

from __future__ import annotations

# Label thresholds by name prefix: which label they belong to.
LABEL_GROUPS = (("FLAG_", "robot_flag"), ("GT_", "gt_success"), ("TABLE_", "gt_success"))
# The robot_flag thresholds each flag mode reads, by task (builder/sim/labels.py `robot_flag`): the
# loose flag checks only that the arm joints tracked their commands; the strict one also reads the
# grippers' final openings (the releasing right gripper's only in transfer). A flag mode not listed
# here shows every FLAG_ threshold.
_TRACKING = ("FLAG_MAX_TRACKING_ERROR_RAD", "FLAG_WINDOW_S")
FLAG_THRESHOLDS = {
    ("loose", "transfer"): _TRACKING,
    ("loose", "insertion"): _TRACKING,
    ("strict", "transfer"): (*_TRACKING, "FLAG_MIN_HOLD_OPENING", "FLAG_MIN_RELEASE_OPENING"),
    ("strict", "insertion"): (*_TRACKING, "FLAG_MIN_HOLD_OPENING"),
    ("loose", "insertion_bump"): _TRACKING,
    ("strict", "insertion_bump"): (*_TRACKING, "FLAG_MIN_HOLD_OPENING"),
}
# Thresholds that name a failure mode but enter none of the task's gt_success criteria (transfer's
# table clearance tells a cube left behind from one dropped; builder/sim/labels.py `failure_mode`).
FAILURE_MODE_ONLY = {"transfer": ("TABLE_CLEARANCE_M",)}
# Threshold name suffix -> unit shown on the card; a name without one is a normalized gripper opening.
UNITS = (("_RAD", "rad"), ("_DEG", "deg"), ("_M", "m"), ("_S", "s"))
# A threshold whose name holds one of these belongs to that task only (builder naming: GT_INSERT_*).
TASK_TOKENS = {"transfer": "_TRANSFER_", "insertion": "_INSERT_", "insertion_bump": "_INSERT_"}
# Prose for the outcome columns and failure modes the builder is known to write; a column or mode
# not listed here is still shown, with its name only (the names come from the data).
OUTCOME_DESCRIPTIONS = {
    "outcome_object_height_m": "height of the manipulated object's centre (cube or peg) above the table top",
    "outcome_object_to_left_tool_m": "distance from the cube's centre to the left gripper's tool point "
    "(the point between its fingertips)",
    "outcome_fixture_height_m": "height of the socket's centre above the table top",
    "outcome_peg_gap_m": "distance along the socket's axis from the pin's face to the peg's inner end "
    "(positive: short of the pin; negative: pressed past it)",
    "outcome_peg_lateral_m": "offset of the peg's inner end from the socket's axis, the larger of its "
    "two components (the bore is square)",
}
# The same mode name can mean different things per task (builder/sim/labels.py `failure_mode`).
MODE_DESCRIPTIONS = {
    "transfer": {
        "none": "the task succeeded (`gt_success` true)",
        "left_behind": "the cube never left the table",
        "dropped": "lifted, then back on the table",
        "in_right_gripper": "the hand-over did not happen: the cube is still in the right gripper",
        "misplaced": "in the air, in neither gripper",
    },
    "insertion": {
        "none": "the task succeeded (`gt_success` true)",
        "dropped": "the peg or the socket ends on the table (its centre below the table clearance)",
        "not_inserted": "the peg's end is outside the socket's bore",
        "not_seated": "the peg's end is inside the bore but short of the pin",
    },
    "insertion_bump": {
        "none": "the task succeeded (`gt_success` true)",
        "dropped": "the peg or the socket ends on the table (its centre below the table clearance)",
        "not_inserted": "the bump backed the peg's end out of the socket's bore",
        "not_seated": "the bump backed the peg's end off the pin, still inside the bore",
    },
}
# The appearance draws (attempts' appearance_* columns) the card shows, pooled over a prefix's columns:
# (column prefix, name, unit, scale to the unit).
APPEARANCE_RANGES = (
    ("appearance_camera_shift_m_", "camera shift, each axis", "mm", 1000.0),
    ("appearance_camera_tilt_deg_", "camera tilt, each axis", "deg", 1.0),
    ("appearance_light_azimuth_deg_", "light direction, azimuth turn", "deg", 1.0),
    ("appearance_light_elevation_deg_", "light direction, elevation change", "deg", 1.0),
    ("appearance_light_scale_", "light intensity factor", "", 1.0),
    ("appearance_ambient_scale", "ambient light factor", "", 1.0),
    ("appearance_table_rgb_", "table colour, each channel", "", 1.0),
)


def unit(name: str) -> str:
    """The unit of a threshold, from its name's suffix; empty for a normalized gripper opening."""
    return next((u for suffix, u in UNITS if name.endswith(suffix)), "")


def label_rows(labels: dict | None, task: str, flag_mode: str | None) -> list[dict] | None:
    """The build's label thresholds that ``task``'s labels read, or None if the build stored none.

    Another task's thresholds are left out, and so are the flag thresholds its flag mode never reads
    (:data:`FLAG_THRESHOLDS`).
    """
    if labels is None:
        return None
    others = set(TASK_TOKENS.values()) - {TASK_TOKENS.get(task)}
    flag = FLAG_THRESHOLDS.get((flag_mode, task))
    rows = []
    for name, value in sorted(labels.items()):
        if any(token in f"_{name}" for token in others):
            continue
        if flag is not None and name.startswith("FLAG_") and name not in flag:
            continue
        label = next((lab for prefix, lab in LABEL_GROUPS if name.startswith(prefix)), "other")
        if name in FAILURE_MODE_ONLY.get(task, ()):
            label = "failure_mode"
        rows.append({"name": name, "value": value, "unit": unit(name), "label": label})
    return rows
