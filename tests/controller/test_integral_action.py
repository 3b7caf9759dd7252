"""Integral action on the arm and waist targets: accumulation, limit, reset, angle wrapping."""

from __future__ import annotations

import numpy as np
import pytest

from ulc_teleop.controller.integral_action import ARM_INTEGRAL_LIMIT, TORSO_INTEGRAL_LIMIT, ArmIntegrator, TorsoIntegrator


def test_arm_integrator_accumulates_the_error_within_its_limit_and_resets():
    integrator = ArmIntegrator(2, gain=2.0, dt=0.02)
    error = np.full((2, 14), 0.1)
    error[1] = -0.1
    offset = integrator(np.zeros((2, 14)), error)
    np.testing.assert_allclose(offset, 2.0 * 0.02 * error)
    for _ in range(1000):
        offset = integrator(np.zeros((2, 14)), error)
    np.testing.assert_allclose(offset[0], ARM_INTEGRAL_LIMIT)
    np.testing.assert_allclose(offset[1], -ARM_INTEGRAL_LIMIT)
    integrator.reset([1])
    assert np.all(integrator.offset[1] == 0.0) and np.all(integrator.offset[0] == ARM_INTEGRAL_LIMIT)
    assert not np.any(ArmIntegrator(1, gain=0.0)(np.zeros((1, 14)), np.ones((1, 14))))  # policies trained without one
    with pytest.raises(ValueError, match="integral gain"):
        ArmIntegrator(1, gain=float("nan"))


def test_torso_integrator_accumulates_the_wrapped_torso_error_within_its_limit():
    integrator = TorsoIntegrator(1, gain=2.0, dt=0.02)
    torso = np.array([[np.pi - 0.05, 0.1, -0.2]])  # yaw just short of +pi
    command = np.array([[-np.pi + 0.05, 0.0, 0.0]])  # ... and a command just past it: 0.1 rad ahead, not 6.18 behind
    offset = integrator(torso, command)
    np.testing.assert_allclose(offset, 2.0 * 0.02 * np.array([[0.1, -0.1, 0.2]]), atol=1e-12)
    for _ in range(1000):
        offset = integrator(torso, command)
    np.testing.assert_allclose(offset, [[TORSO_INTEGRAL_LIMIT, -TORSO_INTEGRAL_LIMIT, TORSO_INTEGRAL_LIMIT]])
    assert not np.any(TorsoIntegrator(1, gain=0.0)(torso, command))  # policies trained without one
    with pytest.raises(ValueError, match="torso integral gain"):
        TorsoIntegrator(1, gain=-1.0)
