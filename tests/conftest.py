"""Shared factories: tiny real builds (real MuJoCo, real LeRobot writer, real video encoding)."""

from __future__ import annotations

from pathlib import Path

import pytest

from silentfail.builder.build import build
from silentfail.builder.config import BuildConfig, PerturbationConfig


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """Factory: ``tiny_dataset(task, n_episodes=3, image_size="48x64", seed=0, slip=False,
    appearance=None, workers=2) -> Path``.

    Each distinct request is built once per test session with the default perturbations;
    ``appearance`` is ``BuildConfig.vary_appearance`` (None: the task's default).
    """
    built: dict[tuple, Path] = {}

    def make(
        task: str,
        n_episodes: int = 3,
        image_size: str = "48x64",
        seed: int = 0,
        slip: bool = False,
        appearance: bool | None = None,
        workers: int = 2,
    ) -> Path:
        key = (task, n_episodes, image_size, seed, slip, appearance, workers)
        if key not in built:
            root = tmp_path_factory.mktemp(f"{task}_{n_episodes}_{seed}") / "ds"
            cfg = BuildConfig(
                task=task,
                root=str(root),
                n_episodes=n_episodes,
                seed=seed,
                image_size=image_size,
                workers=workers,
                perturbation=PerturbationConfig.default(task, slip=slip),
                vary_appearance=appearance,
            )
            build(cfg, progress=False)
            built[key] = root
        return built[key]

    return make
