"""Integral action on the arm targets: accumulation, limit, reset."""

from __future__ import annotations

import numpy as np
import pytest

from ulc_teleop.controller.arm_integrator import ARM_INTEGRAL_LIMIT, ArmIntegrator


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
