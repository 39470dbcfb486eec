"""The two ALOHA tasks: which bodies they use, how they place objects, and where the target is.

A task holds no state: every pose is passed in or returned. The privileged target geometry lives
here and is read only by :mod:`builder.labels` through recorded arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Table-top height of the objects' centres at the start (m), as in ACT's pose samplers.
OBJECT_Z_M = 0.05


@dataclass(frozen=True)
class Task:
    """One ALOHA task: body names and the nominal placement ranges of its objects.

    Attributes:
        name: Task key used on the CLI and in the dataset.
        description: The natural-language task string stored in every frame.
        object_body: The manipulated (red) object, the one that is perturbed.
        object_joint: Its free joint.
        object_geoms: Its collision geoms, whose contacts the friction perturbation governs.
        object_x_range_m: Nominal x range of the manipulated object's centre.
        object_y_range_m: Nominal y range of the manipulated object's centre.
        fixture_body: The second object (the socket) or None.
        fixture_joint: Its free joint, or None.
        fixture_x_range_m: Nominal x range of the fixture's centre.
        fixture_y_range_m: Nominal y range of the fixture's centre.
        slip_direction: World-frame unit direction of the slip pulse on the held object.
    """

    name: str
    description: str
    object_body: str
    object_joint: str
    object_geoms: tuple[str, ...]
    object_x_range_m: tuple[float, float]
    object_y_range_m: tuple[float, float]
    fixture_body: str | None = None
    fixture_joint: str | None = None
    fixture_x_range_m: tuple[float, float] = (0.0, 0.0)
    fixture_y_range_m: tuple[float, float] = (0.0, 0.0)
    slip_direction: tuple[float, float, float] = (0.0, 0.0, -1.0)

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


TRANSFER = Task(
    name="transfer",
    description="Pick up the red cube with the right arm and hand it over to the left arm.",
    object_body="box",
    object_joint="red_box_joint",
    object_geoms=("red_box",),
    object_x_range_m=(0.0, 0.2),
    object_y_range_m=(0.4, 0.6),
)

INSERTION = Task(
    name="insertion",
    description="Pick up the red peg and the blue socket, and insert the peg into the socket in mid-air.",
    object_body="peg",
    object_joint="red_peg_joint",
    object_geoms=("red_peg",),
    object_x_range_m=(0.1, 0.2),
    object_y_range_m=(0.4, 0.6),
    fixture_body="socket",
    fixture_joint="blue_socket_joint",
    # The slip pushes the seated peg back out along its own axis, through the right gripper's fingers.
    slip_direction=(1.0, 0.0, 0.0),
    fixture_x_range_m=(-0.2, -0.1),
    fixture_y_range_m=(0.4, 0.6),
)

TASKS: dict[str, Task] = {t.name: t for t in (TRANSFER, INSERTION)}


def get_task(name: str) -> Task:
    """Look a task up by name.

    Raises:
        ValueError: If no task has that name.
    """
    if name not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {name!r}")
    return TASKS[name]
