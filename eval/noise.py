"""A seeded sensor model of the ALOHA hardware, applied to observable episodes before any detector.

ALOHA's ViperX 300 arms are driven by Dynamixel X-series servos (XM430/XM540) whose absolute encoders
have 12 bits, 4096 ticks per revolution: one tick is 2*pi/4096 = 1.534e-3 rad (ROBOTIS e-Manual,
"Present Position", 0.088 deg per unit). The model quantizes arm joint positions to ticks, recomputes
velocity by backward finite differences at the control rate (at 50 Hz one tick per step reads
0.077 rad/s), then adds Gaussian velocity noise of a given sigma. The stored dataset never changes.

Levels: ``clean`` (the simulator's values as stored), ``quantized`` (ticks and finite differences,
no added noise) and a number, the added velocity sigma in rad/s on top of quantization. Only the arm
joints' position and velocity are modelled: grippers are stored normalized, not in radians, and
effort and action pass through unchanged.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .config import parse_noise_name

ENCODER_TICKS_PER_REV = 4096
TICK_RAD = 2 * np.pi / ENCODER_TICKS_PER_REV


@dataclass(frozen=True)
class NoiseLevel:
    """One rung of the noise ladder.

    Attributes:
        name: ``"clean"``, ``"quantized"`` or the sigma as written (``"0.03"``).
        sigma_rad_s: Added Gaussian velocity noise (rad/s); None for ``clean`` (no sensor model).
    """

    name: str
    sigma_rad_s: float | None

    @property
    def description(self) -> str:
        """One line for the report."""
        if self.sigma_rad_s is None:
            return "stored simulator values, no sensor model"
        if self.sigma_rad_s == 0:
            return "12-bit encoder ticks (1.534e-3 rad), velocity by finite differences"
        return f"12-bit ticks, finite-difference velocity, + N(0, {self.sigma_rad_s:g}^2) rad/s"


def parse_level(name: str) -> NoiseLevel:
    """Parse a level name (see the module docstring).

    Raises:
        ValueError: If ``name`` is not a level.
    """
    return NoiseLevel(name=name, sigma_rad_s=parse_noise_name(name))


def quantize(position_rad: np.ndarray, tick_rad: float = TICK_RAD) -> np.ndarray:
    """Round joint positions to the nearest encoder tick.

    Args:
        position_rad: (..., T, k) joint positions (rad).
        tick_rad: Encoder resolution (rad per tick).

    Returns:
        Array of the same shape, float64, an integer number of ticks everywhere.
    """
    return np.round(np.asarray(position_rad, dtype=np.float64) / tick_rad) * tick_rad


def finite_difference(position_rad: np.ndarray, fps: float) -> np.ndarray:
    """Backward-difference velocity, as a servo's controller estimates it from successive positions.

    ``v[t] = (q[t] - q[t-1]) * fps``; the first step has no predecessor and reads 0 (every episode
    starts at rest).

    Args:
        position_rad: (T, k) joint positions (rad), time on axis 0.
        fps: Sampling rate (Hz).

    Returns:
        (T, k) velocity (rad/s).
    """
    q = np.asarray(position_rad, dtype=np.float64)
    return np.diff(q, axis=0, prepend=q[:1]) * fps


def velocity_noise(episode_index: int, shape: tuple[int, ...], seed: int) -> np.ndarray:
    """Standard-normal draws for one episode, from ``SeedSequence([seed, episode_index])``.

    Every sigma scales the same draws, so the ladder's rungs differ only in sigma.
    """
    return np.random.default_rng(np.random.SeedSequence([seed, episode_index])).standard_normal(shape)


def apply_sensor_model(episode, level: NoiseLevel, seed: int):
    """Pass one episode's observable channels through the sensor model.

    Args:
        episode: An ``eval.load.Episode``.
        level: The noise level.
        seed: Base seed of the velocity noise.

    Returns:
        The episode itself for ``clean``, otherwise a new episode with modelled ``state`` and
        ``velocity`` (same shapes and dtypes); every other field is shared.
    """
    if level.sigma_rad_s is None:
        return episode
    arm = list(episode.arm_indices)
    q = quantize(episode.state[:, arm])
    v = finite_difference(q, episode.fps)
    if level.sigma_rad_s > 0:
        v = v + level.sigma_rad_s * velocity_noise(episode.episode_index, v.shape, seed)
    state, velocity = episode.state.copy(), episode.velocity.copy()
    state[:, arm], velocity[:, arm] = q, v
    state.flags.writeable = velocity.flags.writeable = False
    return dataclasses.replace(episode, state=state, velocity=velocity)


def apply_level(episodes: Sequence, level: NoiseLevel, seed: int) -> list:
    """:func:`apply_sensor_model` over a list of episodes."""
    return [apply_sensor_model(ep, level, seed) for ep in episodes]
