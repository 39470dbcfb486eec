"""Per-episode appearance of the rendered scene: the top camera's mount, the lights and the table.

Vision detectors trained on one fixed view learn the pixels of that view. A lab's camera is remounted,
its lights differ by time of day and its tables differ, so the varied regime draws, per episode from
the attempt's seed, what a remounted camera, other lights and another table would give:

- the top camera's position shifted by up to ``CAMERA_SHIFT_M`` on each axis and its orientation
  turned by up to ``CAMERA_TILT_DEG`` about each of its own axes (a camera taken off and put back);
- each directional light's direction turned by up to ``LIGHT_AZIMUTH_DEG`` about the vertical and
  ``LIGHT_ELEVATION_DEG`` in elevation, and its diffuse intensity scaled by ``LIGHT_SCALE``; the
  headlight's ambient scaled by ``AMBIENT_SCALE``;
- the table top's colour: a grey of brightness ``TABLE_GREY`` with each channel tinted by up to
  ``TABLE_TINT`` (from dark grey through warm and cool greys, as table tops are).

Only the render model is edited, so physics, the recorded ``qpos`` and every label are untouched: a
build with and without it writes the same parquet data and differs only in its videos. The draws use
their own stream of the attempt's seed (``SeedSequence([seed, attempt, APPEARANCE_STREAM])``), so
turning them on changes no physics draw.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from silentfail.contract import CAMERA

# The third word of the appearance draws' SeedSequence; physics uses [seed, attempt].
APPEARANCE_STREAM = 0xA99EA2
CAMERA_SHIFT_M = 0.004
CAMERA_TILT_DEG = 1.0
LIGHT_AZIMUTH_DEG = 25.0
LIGHT_ELEVATION_DEG = 10.0
LIGHT_SCALE = (0.6, 1.4)
AMBIENT_SCALE = (0.75, 1.25)
TABLE_GREY = (0.12, 0.34)
TABLE_TINT = 0.15
# The table top's geom in the joint scenes and their render models.
TABLE_GEOM = "table"


@dataclass(frozen=True)
class Appearance:
    """One episode's appearance; every value is stored in the attempts table (``appearance_*``).

    Attributes:
        camera_shift_m: World-frame (x, y, z) shift of the top camera (m).
        camera_tilt_deg: Rotation of the top camera about its own (x, y, z) axes (degrees).
        light_azimuth_deg: Per directional light, its direction's turn about the vertical (degrees).
        light_elevation_deg: Per directional light, its direction's change of elevation (degrees).
        light_scale: Per directional light, the factor on its diffuse intensity.
        ambient_scale: The factor on the headlight's ambient intensity.
        table_rgb: The table top's colour, (r, g, b) in [0, 1].
    """

    camera_shift_m: tuple[float, float, float]
    camera_tilt_deg: tuple[float, float, float]
    light_azimuth_deg: tuple[float, ...]
    light_elevation_deg: tuple[float, ...]
    light_scale: tuple[float, ...]
    ambient_scale: float
    table_rgb: tuple[float, float, float]

    def to_row(self) -> dict:
        """Flatten into scalar ``appearance_*`` columns for the attempts table."""
        row = {}
        for key, value in asdict(self).items():
            if not isinstance(value, tuple):
                row[f"appearance_{key}"] = float(value)
                continue
            names = "rgb" if key == "table_rgb" else "xyz" if key.startswith("camera") else range(len(value))
            for name, v in zip(names, value, strict=True):
                row[f"appearance_{key}_{name}"] = float(v)
        return row


def draw_appearance(seed: int, attempt_index: int, n_lights: int) -> Appearance:
    """Draw attempt ``attempt_index``'s appearance from its own stream of the build's ``seed``.

    Args:
        seed: The build's seed.
        attempt_index: The attempt.
        n_lights: How many directional lights the scene has (each gets its own draws).
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, attempt_index, APPEARANCE_STREAM]))
    shift = rng.uniform(-1, 1, 3) * CAMERA_SHIFT_M
    tilt = rng.uniform(-1, 1, 3) * CAMERA_TILT_DEG
    azimuth = rng.uniform(-1, 1, n_lights) * LIGHT_AZIMUTH_DEG
    elevation = rng.uniform(-1, 1, n_lights) * LIGHT_ELEVATION_DEG
    scale = rng.uniform(*LIGHT_SCALE, n_lights)
    ambient = rng.uniform(*AMBIENT_SCALE)
    grey = rng.uniform(*TABLE_GREY)
    rgb = np.clip(grey * (1 + rng.uniform(-1, 1, 3) * TABLE_TINT), 0, 1)
    return Appearance(
        camera_shift_m=tuple(float(v) for v in shift),
        camera_tilt_deg=tuple(float(v) for v in tilt),
        light_azimuth_deg=tuple(float(v) for v in azimuth),
        light_elevation_deg=tuple(float(v) for v in elevation),
        light_scale=tuple(float(v) for v in scale),
        ambient_scale=float(ambient),
        table_rgb=tuple(float(v) for v in rgb),
    )


def directional_lights(model: mujoco.MjModel) -> list[int]:
    """Indices of the scene's directional lights, the ones an appearance turns and scales."""
    return [i for i in range(model.nlight) if _is_directional(model, i)]


def _is_directional(model: mujoco.MjModel, i: int) -> bool:
    # MuJoCo >= 3.3 has light_type (mjLIGHT_DIRECTIONAL = 1); earlier versions light_directional.
    if hasattr(model, "light_type"):
        return int(model.light_type[i]) == int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    return bool(model.light_directional[i])


def _rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, axis, angle_rad)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


def _turn(direction: np.ndarray, azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """``direction`` turned about the vertical, then tilted up or down in its vertical plane."""
    d = _rotation(np.array([0.0, 0.0, 1.0]), np.deg2rad(azimuth_deg)) @ direction
    horizontal = np.array([-d[1], d[0], 0.0])
    if np.linalg.norm(horizontal) > 1e-9:  # a vertical light has no plane to tilt in
        d = _rotation(horizontal / np.linalg.norm(horizontal), np.deg2rad(elevation_deg)) @ d
    return d / np.linalg.norm(d)


def appearance_setter(model: mujoco.MjModel) -> Callable[[Appearance], None]:
    """A function that puts an :class:`Appearance` on ``model`` (in place), from its original values.

    The top camera tracks the table, which never moves, so its pose is the same in every frame; it is
    taken once, and the camera becomes a fixed one at that pose, shifted and turned by each
    appearance. With no appearance applied the model is untouched.
    """
    cam = model.camera(CAMERA).id
    table = model.geom(TABLE_GEOM).id
    lights = directional_lights(model)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    # The camera's body is the world, so its local pose is its world pose.
    if model.cam_bodyid[cam] != 0:
        raise ValueError(f"camera {CAMERA!r} must be mounted on the world body to be remounted")
    base_pos, base_mat = data.cam_xpos[cam].copy(), data.cam_xmat[cam].reshape(3, 3).copy()
    base_dir = model.light_dir[lights].copy()
    base_diffuse = model.light_diffuse[lights].copy()
    base_ambient = model.vis.headlight.ambient.copy()

    def apply(appearance: Appearance) -> None:
        if len(appearance.light_scale) != len(lights):
            raise ValueError(
                f"appearance has {len(appearance.light_scale)} lights, the model {len(lights)} directional"
            )
        mat = base_mat
        for axis, angle in zip(np.eye(3), appearance.camera_tilt_deg, strict=True):
            mat = mat @ _rotation(axis, np.deg2rad(angle))
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, mat.reshape(-1))
        model.cam_mode[cam] = mujoco.mjtCamLight.mjCAMLIGHT_FIXED
        model.cam_pos[cam] = base_pos + np.asarray(appearance.camera_shift_m)
        model.cam_quat[cam] = quat
        for k, light in enumerate(lights):
            model.light_dir[light] = _turn(
                base_dir[k], appearance.light_azimuth_deg[k], appearance.light_elevation_deg[k]
            )
            model.light_diffuse[light] = base_diffuse[k] * appearance.light_scale[k]
        model.vis.headlight.ambient = base_ambient * appearance.ambient_scale
        model.geom_rgba[table, :3] = appearance.table_rgb

    return apply
