"""Shared factories of the leaderboard tests: real releases of tiny real builds, and their answer keys."""

from __future__ import annotations

from pathlib import Path

import pytest

from silentfail.eval.leaderboard.private_set.release import ReleaseConfig, release

# The builds test_release.py and test_private_set.py release, so that one session builds each once.
from .test_private_set import N_EPISODES, SECRET_SEED


@pytest.fixture(scope="session")
def released_key(tiny_dataset, tmp_path_factory):
    """Factory: ``released_key(kind) -> Path``, the answer key of a real release of a tiny transfer build.

    ``"split"`` cuts a 5-episode build into train and test (``silentfail release``); ``"private"``
    publishes a build from a secret seed whole (``silentfail release --test-set``). Each is released
    once per session; the key lies outside the published folder, as ``release`` requires.
    """
    made: dict[str, Path] = {}

    def make(kind: str) -> Path:
        if kind not in made:
            base = tmp_path_factory.mktemp(f"released_{kind}")
            if kind == "split":
                config = ReleaseConfig(
                    root=str(tiny_dataset("transfer", n_episodes=5)),
                    out=str(base / "public"),
                    answer_key=str(base / "keys" / "transfer.json"),
                )
            elif kind == "private":
                config = ReleaseConfig(
                    root=str(tiny_dataset("transfer", n_episodes=N_EPISODES, seed=SECRET_SEED)),
                    out=str(base / "public"),
                    answer_key=str(base / "keys" / "transfer.json"),
                    test_set=True,
                )
            else:
                raise ValueError(f"kind must be split or private, got {kind!r}")
            made[kind] = Path(release(config)["answer_key"])
        return made[kind]

    return make
