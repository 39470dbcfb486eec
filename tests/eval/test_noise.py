"""The sensor model on synthetic signals with known answers."""

import numpy as np
import pytest

from eval import noise
from eval.load import Episode
from tests.eval.test_features import ARM, NAMES

FPS = 50


def _episode(state, velocity=None, index=0):
    velocity = np.zeros_like(state) if velocity is None else velocity
    z = np.zeros_like(state)
    return Episode(
        index,
        state.astype(np.float32),
        velocity.astype(np.float32),
        z + 1.0,
        z,
        np.zeros((8, 8, 3), np.uint8),
        NAMES,
        FPS,
    )


def test_hardware_constants():
    """A 12-bit encoder tick is 2*pi/4096 = 1.534e-3 rad; one tick per step at 50 Hz reads 0.077 rad/s."""
    assert pytest.approx(1.534e-3, abs=1e-6) == noise.TICK_RAD
    assert pytest.approx(0.0767, abs=1e-4) == noise.TICK_RAD * FPS


def test_quantized_ramp():
    """A slow ramp quantizes to whole ticks within half a tick; its finite differences read 0 or one tick."""
    slope_ticks = 0.3  # ticks per step
    q = np.arange(400)[:, None] * slope_ticks * noise.TICK_RAD + 0.1
    quantized = noise.quantize(q)
    ticks = quantized / noise.TICK_RAD
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-9)
    assert np.abs(quantized - q).max() <= noise.TICK_RAD / 2 + 1e-12
    v = noise.finite_difference(quantized, FPS)
    assert v[0, 0] == 0
    steps = np.unique(np.round(v[1:, 0] / (noise.TICK_RAD * FPS), 9))
    np.testing.assert_array_equal(steps, [0.0, 1.0])
    # On average the quantized velocity is still the true slope.
    assert v[1:, 0].mean() == pytest.approx(slope_ticks * noise.TICK_RAD * FPS, rel=0.02)


def test_finite_difference_of_sine():
    """Backward differences of sin(wt) equal (2/dt) sin(w dt/2) cos(w(t - dt/2)) exactly."""
    dt, w = 1 / FPS, 2 * np.pi * 0.7
    t = np.arange(400) * dt
    v = noise.finite_difference(np.sin(w * t)[:, None], FPS)[:, 0]
    expected = 2 / dt * np.sin(w * dt / 2) * np.cos(w * (t - dt / 2))
    np.testing.assert_allclose(v[1:], expected[1:], atol=1e-9)
    # ... which approximates the derivative to first order in dt.
    assert np.abs(v[1:] - w * np.cos(w * t[1:])).max() < w * w * dt


def test_clean_level_is_identity():
    """The clean level returns the stored episode itself."""
    ep = _episode(np.zeros((400, 14)))
    assert noise.apply_sensor_model(ep, noise.parse_level("clean"), seed=0) is ep


def test_quantized_level_models_only_arm_position_and_velocity():
    """Quantized: arm positions on ticks, velocity recomputed from them; grippers and effort untouched."""
    t = np.arange(400) / FPS
    state = np.tile(0.5 * np.sin(t)[:, None], (1, 14)) + 0.01
    ep = _episode(state, velocity=np.full((400, 14), 9.0))
    out = noise.apply_sensor_model(ep, noise.parse_level("quantized"), seed=0)
    arm = list(ARM)
    ticks = out.state[:, arm].astype(np.float64) / noise.TICK_RAD
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-3)
    np.testing.assert_array_equal(out.state[:, [6, 13]], ep.state[:, [6, 13]])
    np.testing.assert_array_equal(out.velocity[:, [6, 13]], ep.velocity[:, [6, 13]])
    np.testing.assert_allclose(
        out.velocity[:, arm], noise.finite_difference(noise.quantize(ep.state[:, arm]), FPS), atol=1e-5
    )
    assert out.effort is ep.effort and out.final_frame is ep.final_frame
    assert not out.state.flags.writeable and not out.velocity.flags.writeable
    assert out.state.dtype == ep.state.dtype == np.float32


def test_velocity_noise_is_seeded_and_scaled():
    """Added noise has the requested sigma, repeats for a seed, and every sigma scales the same draws."""
    ep = _episode(np.zeros((400, 14)), index=7)
    q = noise.apply_sensor_model(ep, noise.parse_level("quantized"), seed=1).velocity[:, list(ARM)]
    low = noise.apply_sensor_model(ep, noise.parse_level("0.01"), seed=1).velocity[:, list(ARM)] - q
    high = noise.apply_sensor_model(ep, noise.parse_level("0.03"), seed=1).velocity[:, list(ARM)] - q
    assert low.std() == pytest.approx(0.01, rel=0.05)
    np.testing.assert_allclose(high, 3 * low, atol=1e-6)
    again = noise.apply_sensor_model(ep, noise.parse_level("0.01"), seed=1).velocity[:, list(ARM)] - q
    np.testing.assert_array_equal(again, low)
    other = noise.apply_sensor_model(ep, noise.parse_level("0.01"), seed=2).velocity[:, list(ARM)] - q
    assert not np.allclose(other, low)


@pytest.mark.parametrize("name", ["loud", "-0.1", "inf", "nan", ""])
def test_bad_levels(name):
    """An unknown level is a ValueError naming the choices."""
    with pytest.raises(ValueError, match="noise must be"):
        noise.parse_level(name)
