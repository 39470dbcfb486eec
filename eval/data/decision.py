"""Where each regime's failure is decided: the control step at which its cause acts, read from the data.

The early-detection track's curve says what a monitor could know from each prefix; this says when
the outcome was settled, so the two can be read together. Per task, one event:

=================  ===========  ===========================================================================
task               event        read from
=================  ===========  ===========================================================================
``transfer``       pick         ``action``: the right gripper's command closing on the cube (206 of the
                                208 seed-42 false successes are cubes it closed beside, left behind; the
                                hand-over, steps 260-310, decides only the 2 dropped ones)
``insertion``      grasp        ``action``: the right gripper's command closing on the peg (where the
                                fingers close on it sets the insertion's error)
``insertion_bump`` bump         ``meta/attempts.parquet``: ``bump_step`` of the kept false successes
                                (every one of them a strong bump, docs/episodes.md)
=================  ===========  ===========================================================================

A gripper event is the span from the command's last fully open step to its first fully closed one.
The scripted schedule is the same in every episode, so the span is too; it is read from every episode
given and reported as the earliest first step and the latest last step. No simulator state is read:
the commands are recorded observations, and ``bump_step`` is the builder's record of its own draw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# A normalized gripper command at or above this is open, at or below ``GRIPPER_CLOSED`` closed (the
# scripted commands are exactly 1 and 0; the margins take a re-encoded or resampled command).
GRIPPER_OPEN = 0.99
GRIPPER_CLOSED = 0.01


@dataclass(frozen=True)
class DecisionEvent:
    """The event that decides a task's outcome.

    Attributes:
        name: What it is (``"pick"``, ``"grasp"``, ``"bump"``).
        gripper: The joint whose closing command is the event, or "" for an attempts-table event.
        attempts_column: The attempts table's step column of the event, or "".
        description: One line for tables.
    """

    name: str
    gripper: str = ""
    attempts_column: str = ""
    description: str = ""


DECISION_EVENTS: dict[str, DecisionEvent] = {
    "transfer": DecisionEvent(
        "pick", gripper="right_gripper", description="the right gripper closes on the cube"
    ),
    "insertion": DecisionEvent(
        "grasp", gripper="right_gripper", description="the right gripper closes on the peg"
    ),
    "insertion_bump": DecisionEvent(
        "bump", attempts_column="bump_step", description="the bump's force starts"
    ),
}


def closing_span(command: np.ndarray) -> tuple[int, int] | None:
    """The first closing of a gripper command: its last fully open step and its first fully closed one.

    Args:
        command: (T,) normalized gripper command (1 open, 0 closed).

    Returns:
        ``(first, last)`` steps, or None if the command never goes from open to closed.
    """
    c = np.asarray(command, dtype=np.float64)
    opened = np.flatnonzero(c >= GRIPPER_OPEN)
    if opened.size == 0:
        return None
    closed_after = np.flatnonzero((c <= GRIPPER_CLOSED) & (np.arange(c.size) > opened[0]))
    if closed_after.size == 0:
        return None
    last = int(closed_after[0])
    first = int(opened[opened < last].max())
    return first, last


def decision_window(task: str, actions=None, joint_names=(), attempts=None, episode_index=(), y=None):
    """The steps at which a task's failure is decided (module docstring).

    Args:
        task: Task name; one of :data:`DECISION_EVENTS`.
        actions: (n, T, 14) commanded joint positions of the episodes (gripper events).
        joint_names: The 14 joint names.
        attempts: The attempts table (the bump).
        episode_index: (n,) the episodes' indices (the bump: to find their attempts).
        y: (n,) labels, 1 for a false success (the bump: its false successes' steps).

    Returns:
        ``{"task", "event", "description", "first_step", "last_step", "median_step", "n_episodes",
        "source"}``, or None for a task without an event or data that hold none.

    Raises:
        ValueError: If the gripper is not among ``joint_names`` or the attempts table lacks the column.
    """
    event = DECISION_EVENTS.get(task)
    if event is None:
        return None
    if event.gripper:
        if event.gripper not in joint_names:
            raise ValueError(f"joint_names must include {event.gripper!r}, got {list(joint_names)!r}")
        column = list(joint_names).index(event.gripper)
        spans = [s for s in (closing_span(a[:, column]) for a in np.asarray(actions)) if s is not None]
        if not spans:
            return None
        firsts, lasts = np.array([s[0] for s in spans]), np.array([s[1] for s in spans])
        steps, source = (firsts + lasts) / 2, f"action {event.gripper}: its command closing"
    else:
        if event.attempts_column not in attempts.columns:
            raise ValueError(f"the attempts table lacks the column {event.attempts_column!r}")
        kept = attempts[attempts["kept"].astype(bool)].set_index("episode_index")
        wanted = [int(e) for e, label in zip(episode_index, y, strict=True) if label == 1]
        values = kept.loc[[e for e in wanted if e in kept.index], event.attempts_column].to_numpy()
        values = values[values >= 0]  # -1: no bump drawn
        if values.size == 0:
            return None
        firsts = lasts = steps = values.astype(int)
        source = f"meta/attempts.parquet {event.attempts_column} of the kept false successes"
    return {
        "task": task,
        "event": event.name,
        "description": event.description,
        "first_step": int(firsts.min()),
        "last_step": int(lasts.max()),
        "median_step": float(np.median(steps)),
        "n_episodes": int(len(firsts)),
        "source": source,
    }


def decision_of(data) -> dict | None:
    """:func:`decision_window` of a loaded dataset (``silentfail.eval.data.load.TaskData``)."""
    if not data.episodes:
        return None
    return decision_window(
        data.task,
        np.stack([e.action for e in data.episodes]),
        data.episodes[0].joint_names,
        data.attempts,
        [e.episode_index for e in data.episodes],
        data.y,
    )


def read_decision(root) -> dict | None:
    """:func:`decision_window` of a local dataset, read from its files without loading its video.

    The gripper events read every episode's ``action`` column; the bump reads the attempts table and
    every episode's label.

    Raises:
        FileNotFoundError: If the dataset's metadata, data files or attempts table is missing.
        ValueError: As :func:`decision_window`, or if a column is missing.
    """
    from pathlib import Path

    from silentfail.contract import ACTION_KEY, DATA_GLOB, EPISODE_INDEX_KEY, FRAME_INDEX_KEY, GT_SUCCESS_KEY

    from . import schema

    root = Path(root)
    info = schema.read_info(root)
    task = schema.dataset_task(root)
    event = DECISION_EVENTS.get(task)
    if event is None:
        return None
    names = schema.joint_names(info, root)
    if event.gripper:
        schema.require_features(info, (ACTION_KEY,), root)
        files = sorted(root.glob(DATA_GLOB))
        if not files:
            raise FileNotFoundError(f"{root / 'data'} holds no {DATA_GLOB} files")
        import pandas as pd

        columns = [EPISODE_INDEX_KEY, FRAME_INDEX_KEY, ACTION_KEY]
        frames = pd.concat([schema.read_parquet(f, columns) for f in files])
        frames = frames.sort_values([EPISODE_INDEX_KEY, FRAME_INDEX_KEY])
        actions = [np.stack(g[ACTION_KEY].to_numpy()) for _, g in frames.groupby(EPISODE_INDEX_KEY)]
        return decision_window(task, actions, names)
    labels = schema.read_episode_labels(root)
    y = (~labels[GT_SUCCESS_KEY].to_numpy()).astype(int)
    return decision_window(task, None, names, schema.read_attempts(root), labels.index.to_numpy(), y)
