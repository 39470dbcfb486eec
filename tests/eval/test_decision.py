"""Where each regime's failure is decided: gripper commands and the bump's step, read from recorded data."""

import numpy as np
import pandas as pd
import pytest

from silentfail.eval.data.decision import closing_span, decision_of, decision_window, read_decision
from silentfail.eval.data.load import load_task
from tests.eval.test_features import NAMES


def test_closing_span_of_a_constructed_command():
    """The span runs from the last fully open step before the close to the first fully closed one."""
    command = np.r_[np.linspace(0, 1, 11), np.ones(9), np.linspace(1, 0, 6), np.zeros(10)]
    assert closing_span(command) == (20, 25)  # the ramp down starts at 1.0 on step 20
    assert closing_span(np.zeros(20)) is None and closing_span(np.ones(20)) is None


def test_bump_window_is_read_from_the_attempts_of_false_successes():
    """insertion_bump's event is bump_step of its kept false successes; true successes' draws are ignored."""
    attempts = pd.DataFrame(
        {
            "kept": [True, True, True, False, True],
            "episode_index": [0, 1, 2, -1, 3],
            "bump_step": [375, 380, 374, 376, -1],
        }
    )
    found = decision_window("insertion_bump", attempts=attempts, episode_index=[0, 1, 2, 3], y=[1, 1, 0, 0])
    assert (found["event"], found["first_step"], found["last_step"], found["n_episodes"]) == (
        "bump",
        375,
        380,
        2,
    )
    assert decision_window("insertion_bump", attempts=attempts, episode_index=[2, 3], y=[0, 0]) is None
    with pytest.raises(ValueError, match="must include 'right_gripper'"):
        decision_window("transfer", np.zeros((1, 10, 14)), NAMES[:6])


def test_transfer_pick_from_a_real_build(tiny_dataset):
    """On a real transfer build the pick is the right gripper closing, steps 130-170, read the same
    way from the loaded episodes and from the files."""
    root = tiny_dataset("transfer", n_episodes=12)
    found = decision_of(load_task(str(root)))
    assert (found["event"], found["first_step"], found["last_step"]) == ("pick", 130, 170)
    assert read_decision(root) == found
