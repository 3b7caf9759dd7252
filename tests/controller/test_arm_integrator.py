"""Integral action on the arm targets: accumulation, limit, reset, and its use by the baseline."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.arm_integrator import ARM_INTEGRAL_LIMIT, DEFAULT_GAIN, ArmIntegrator
from ulc_teleop.robots.g1.joints import G1_JOINTS
from ulc_teleop.robots.mujoco_backend import MujocoG1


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


def test_the_baseline_integrates_its_arm_error_and_leaves_the_legs_alone():
    from ulc_teleop.controller.baseline import BaselineController

    robot = MujocoG1()
    robot.connect()
    state = robot.read_state()
    robot.disconnect()
    elbow = G1_JOINTS.index["right_elbow_joint"]
    sagged = state.q.copy()
    sagged[elbow] -= 0.1
    state = dataclasses.replace(state, q=sagged)
    controller = BaselineController()
    controller.reset(state)
    first = controller.compute(state, C.default_command())
    second = controller.compute(state, C.default_command())
    step = DEFAULT_GAIN * controller.arm_integrator.dt * 0.1
    assert first[elbow] == pytest.approx(G1_JOINTS.default[elbow] + step)
    assert second[elbow] == pytest.approx(G1_JOINTS.default[elbow] + 2 * step)
    controller.reset(state)
    assert controller.compute(state, C.default_command())[elbow] == pytest.approx(first[elbow])
