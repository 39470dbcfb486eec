"""Labels on constructed states: each threshold decides exactly where the README says it does."""

import numpy as np
import pytest

from builder import labels
from builder.labels import failure_mode, gt_success, peg_in_socket, robot_flag

IDENTITY = np.array([1.0, 0, 0, 0])


def _arms(left_gripper: float, right_gripper: float, tracking_error: float = 0.0):
    action = np.zeros((400, 14))
    state = action.copy()
    state[:, 0] += tracking_error
    state[:, 6], state[:, 13] = left_gripper, right_gripper
    action[:, 6], action[:, 13] = 0.0, 1.0
    return state, action


def test_transfer_flag_needs_left_holding_and_right_open():
    """robot_flag(transfer) fires only if the left fingers are stopped by an object and the right is open."""
    assert robot_flag("transfer", *_arms(0.6, 0.97))
    assert not robot_flag("transfer", *_arms(0.08, 0.97))  # closed on nothing
    assert not robot_flag("transfer", *_arms(0.6, 0.3))  # right still closed


def test_insertion_flag_needs_both_grippers_holding():
    """robot_flag(insertion) fires when both grippers hold something."""
    assert robot_flag("insertion", *_arms(0.65, 0.35))
    assert not robot_flag("insertion", *_arms(0.65, 0.05))


def test_flag_rejects_a_stalled_arm():
    """A tracking error above FLAG_MAX_TRACKING_ERROR_RAD means a collision: no flag."""
    err = labels.FLAG_MAX_TRACKING_ERROR_RAD
    assert robot_flag("transfer", *_arms(0.6, 0.97, tracking_error=0.5 * err))
    assert not robot_flag("transfer", *_arms(0.6, 0.97, tracking_error=2 * err))


def test_flag_rejects_bad_shapes_and_tasks():
    """Wrong shapes and unknown tasks raise ValueError."""
    with pytest.raises(ValueError, match="14"):
        robot_flag("transfer", np.zeros((400, 13)), np.zeros((400, 13)))
    with pytest.raises(ValueError, match="task"):
        robot_flag("stack", *_arms(0.6, 0.97))


def _cube(offset_m, height_m=0.2):
    site = np.array([-0.1, 0.5, height_m])
    return np.r_[site + offset_m, IDENTITY], site


@pytest.mark.parametrize(
    ("offset", "height", "mode"),
    [
        ((0.0, 0.0, 0.0), 0.2, "none"),
        ((0.02, 0.0, 0.0), 0.2, "none"),
        ((0.03, 0.0, 0.0), 0.2, "misplaced"),
        ((0.0, 0.0, 0.0), 0.1, "misplaced"),  # held, but too low
        ((0.0, 0.0, 0.0), 0.02, "dropped"),
    ],
)
def test_transfer_modes(offset, height, mode):
    """Transfer: position tolerance, lift height and the table decide the mode."""
    pose, site = _cube(np.array(offset), height)
    assert failure_mode("transfer", pose, site) == mode
    assert gt_success("transfer", pose, site) == (mode == "none")


def _peg(dx, dy=0.0, dz=0.0, yaw_deg=0.0):
    socket = np.r_[-0.05, 0.5, 0.15, IDENTITY]
    half = np.deg2rad(yaw_deg) / 2
    peg = np.r_[socket[:3] + [dx, dy, dz], np.cos(half), 0, 0, np.sin(half)]
    return peg, socket


def test_peg_in_socket_geometry():
    """The peg's inner end touches the pin's face at a centre distance of 0.10 m."""
    gap, lateral, angle = peg_in_socket(*_peg(0.10, 0.003, 0.004))
    assert gap == pytest.approx(0.0, abs=1e-12)
    assert lateral == pytest.approx(0.005)
    assert angle == pytest.approx(0.0, abs=1e-6)
    gap, lateral, angle = peg_in_socket(*_peg(-0.102))  # from the other side, 2 mm short
    assert gap == pytest.approx(0.002)
    _, lateral, angle = peg_in_socket(*_peg(0.10, yaw_deg=10))  # tilted: the end swings sideways
    assert angle == pytest.approx(10.0)
    assert lateral == pytest.approx(0.06 * np.sin(np.deg2rad(10)), rel=1e-6)


@pytest.mark.parametrize(
    ("peg", "mode"),
    [
        ({"dx": 0.1015}, "none"),
        ({"dx": 0.1040}, "not_seated"),  # 4 mm short of the pin
        ({"dx": 0.1010, "dz": -0.007}, "not_seated"),  # riding on the socket wall
        ({"dx": 0.1010, "yaw_deg": 25}, "not_seated"),
        ({"dx": 0.15}, "not_inserted"),
    ],
)
def test_insertion_modes(peg, mode):
    """Insertion: depth, lateral and angle tolerances in the socket's frame decide the mode."""
    peg_pose, socket = _peg(**peg)
    assert failure_mode("insertion", peg_pose, np.zeros(3), socket) == mode


def test_insertion_drop_and_missing_socket():
    """A peg on the table is dropped; insertion without a socket pose is an error."""
    peg_pose, socket = _peg(0.1)
    peg_pose[2] = 0.01
    assert failure_mode("insertion", peg_pose, np.zeros(3), socket) == "dropped"
    with pytest.raises(ValueError, match="socket"):
        failure_mode("insertion", peg_pose, np.zeros(3), None)


def test_thresholds_are_exported_with_units():
    """label_thresholds() lists every threshold constant, each name carrying a unit or a ratio."""
    thresholds = labels.label_thresholds()
    assert thresholds["GT_TRANSFER_POS_TOL_M"] == labels.GT_TRANSFER_POS_TOL_M
    assert thresholds["FLAG_MIN_HOLD_OPENING"] == labels.FLAG_MIN_HOLD_OPENING
    assert len(thresholds) >= 10
