"""VelocityBias (swarmlink/control/motion.py): how far a vehicle's reported velocity is off the
motion of its reported positions, which is what the agent adds to its setpoints."""

from __future__ import annotations

import numpy as np
import pytest

from swarmlink.control.motion import VelocityBias


def fly(bias: VelocityBias, seconds: float, pos_at, vel_at, rate_hz: float = 50.0,
        noise_m: float = 0.0, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for t in np.arange(0.0, seconds, 1.0 / rate_hz):
        bias.add(float(t), pos_at(t) + rng.normal(0.0, noise_m, 3), vel_at(t))


def test_a_steady_error_of_the_reported_velocity_is_found():
    true_vel = np.array([0.8, -0.3, 0.0])
    error = np.array([-0.2, 0.35, 0.1])
    b = VelocityBias(noise_floor_m_s=0.05)
    fly(b, 6.0, lambda t: true_vel * t, lambda t: true_vel + error, noise_m=0.01)
    # All of it but the noise floor, in its direction.
    np.testing.assert_allclose(b.bias(), error * (1 - 0.05 / np.linalg.norm(error)), atol=0.03)


def test_an_accelerating_vehicle_with_a_true_velocity_estimate_shows_no_bias():
    # 1 m/s^2 along north for 3 s, then a turn: the reported velocity is exact, so whatever the
    # window sees is the same motion twice (the mean velocity equals the positions' slope).
    def pos(t):
        return np.array([0.5 * t * t, np.sin(t), 0.0])

    def vel(t):
        return np.array([t, np.cos(t), 0.0])

    b = VelocityBias(noise_floor_m_s=0.0)
    fly(b, 3.0, pos, vel)
    assert np.linalg.norm(b.bias()) < 0.01
    # Exact telemetry received with millisecond jitter reads as a bias below the floor: none.
    rng = np.random.default_rng(3)
    b = VelocityBias()
    for t in np.arange(0.0, 3.0, 0.02):
        b.add(float(t) + rng.uniform(0.0, 0.004), pos(t), vel(t))
    assert np.all(b.bias() == 0.0)


def test_the_bias_is_smoothed_and_bounded():
    b = VelocityBias(time_constant_s=1.0, max_m_s=0.6, noise_floor_m_s=0.05)
    still = np.zeros(3)
    fly(b, 3.0, lambda t: still, lambda t: still)
    assert np.linalg.norm(b.bias()) < 1e-9
    # From now the velocity reads 2 m/s east while the vehicle stays put: the bias rises
    # with a 1 s time constant and is capped at 0.6 m/s.
    for t in np.arange(3.0, 3.3, 0.02):
        b.add(float(t), still, np.array([0.0, 2.0, 0.0]))
    early = b.bias()
    assert 0.0 < early[1] <= 0.6
    for t in np.arange(3.3, 8.0, 0.02):
        b.add(float(t), still, np.array([0.0, 2.0, 0.0]))
    assert np.linalg.norm(b.bias()) == pytest.approx(0.6)
    assert b.bias()[1] == pytest.approx(0.6)


def test_repeated_samples_are_ignored_and_nothing_is_known_at_first():
    b = VelocityBias()
    assert np.all(b.bias() == 0.0)
    b.add(1.0, np.zeros(3), np.ones(3))
    b.add(1.0, np.ones(3) * 100.0, np.ones(3))
    assert np.all(b.bias() == 0.0)  # one sample spans no time
