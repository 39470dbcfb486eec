"""Load the bimanual ViperX scenes from gym-aloha's installed assets, fixed for MuJoCo 3.

Two scene kinds exist per task, as in ACT's generator:

* ``"ee"``: the arms follow two mocap bodies through weld constraints; the scripted controllers drive
  these mocaps in end-effector space.
* ``"joint"``: position actuators on every joint; the joint trajectory of the end-effector pass is
  replayed here and recorded.

The asset files are read unchanged; what we alter is applied to the compiled model in
:func:`apply_mujoco3_fixes`, so the changes are visible in one place.
"""

from __future__ import annotations

import importlib.resources
from typing import Literal

import mujoco
import numpy as np

SceneKind = Literal["ee", "joint"]

_SCENE_FILES = {
    ("transfer", "ee"): "bimanual_viperx_end_effector_transfer_cube.xml",
    ("transfer", "joint"): "bimanual_viperx_transfer_cube.xml",
    ("insertion", "ee"): "bimanual_viperx_end_effector_insertion.xml",
    ("insertion", "joint"): "bimanual_viperx_insertion.xml",
}

# MuJoCo 3.0 corrected efc_diagApprox for weld constraints, which made the rotational rows of the
# mocap welds about 400x softer than under 2.3.7 (the inverse weights are 589.65 rotational against
# 1.4816 translational). With the wrist's friction loss the gripper then lags 13-30 degrees behind
# its commanded orientation and a finger lands on the cube's top edge. Scaling the weld's torque by
# sqrt(589.65 / 1.4816) ~= 20 restores the stiffness the ACT controllers were written against.
WELD_TORQUESCALE = float(np.sqrt(589.65 / 1.4816))
# Index of `torquescale` in a weld's eq_data row (anchor 3, relpose 7, torquescale 1).
_WELD_TORQUESCALE_INDEX = 10

# Physics substeps per control step: the scenes keep MuJoCo's default 2 ms timestep, and the
# controllers run at 50 Hz.
DEFAULT_TIMESTEP_S = 0.002


def assets_dir():
    """Return the directory of gym-aloha's installed ViperX assets.

    Raises:
        FileNotFoundError: If gym-aloha is not installed or has no assets folder.
    """
    try:
        root = importlib.resources.files("gym_aloha") / "assets"
    except ModuleNotFoundError as err:
        raise FileNotFoundError("gym-aloha is not installed; it provides the ViperX scene assets") from err
    if not root.is_dir():
        raise FileNotFoundError(f"gym-aloha has no assets folder at {root}")
    return root


MUJOCO3_FIXES = frozenset({"weld_torquescale", "no_multiccd"})


def apply_mujoco3_fixes(model: mujoco.MjModel, fixes: frozenset[str] = MUJOCO3_FIXES) -> None:
    """Restore the contact and weld behaviour the scripted ALOHA controllers were tuned on (in place).

    Args:
        model: A compiled ALOHA scene.
        fixes: Which fixes to apply (all by default; a subset only to measure each one's effect).
    """
    if "weld_torquescale" in fixes:
        welds = np.flatnonzero(model.eq_type == mujoco.mjtEq.mjEQ_WELD)
        model.eq_data[welds, _WELD_TORQUESCALE_INDEX] = WELD_TORQUESCALE
    # MuJoCo 3.8 enabled multi-point CCD for mesh contacts by default (up to 4 contact points); the
    # replayed peg then stops 0.2-1.5 mm short of the pin. Disabling it restores the contact model
    # of the earlier releases. Older 3.x releases have no such flag (multi-CCD was opt-in there).
    multiccd = getattr(mujoco.mjtDisableBit, "mjDSBL_MULTICCD", None)
    if "no_multiccd" in fixes and multiccd is not None:
        model.opt.disableflags |= int(multiccd)


def load_scene(task: str, kind: SceneKind, fixes: bool | frozenset[str] = True) -> mujoco.MjModel:
    """Compile one ALOHA scene from gym-aloha's assets.

    Args:
        task: ``"transfer"`` or ``"insertion"``.
        kind: ``"ee"`` (mocap-driven) or ``"joint"`` (position-actuated).
        fixes: Apply :func:`apply_mujoco3_fixes` (True), none of them (False), or the named subset.
            Anything but True only serves to measure what the fixes change.

    Returns:
        The compiled model.

    Raises:
        ValueError: If the task or kind is unknown.
    """
    if (task, kind) not in _SCENE_FILES:
        raise ValueError(
            f"no scene for task={task!r}, kind={kind!r}; tasks: transfer, insertion; kinds: ee, joint"
        )
    path = assets_dir() / _SCENE_FILES[(task, kind)]
    model = mujoco.MjModel.from_xml_path(str(path))
    if fixes:
        apply_mujoco3_fixes(model, MUJOCO3_FIXES if fixes is True else frozenset(fixes))
    return model
