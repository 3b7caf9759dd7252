"""Reward terms against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from ulc_teleop.controller.training import rewards as R


def test_tracking_kernels():
    v = np.array([[0.5, 0.0]])
    cmd = np.array([[0.0, 0.0]])
    assert R.track_velocity(v, cmd, 0.5)[0] == pytest.approx(np.exp(-1.0))
    assert R.track_scalar(np.array([0.7]), np.array([0.3]), 0.4)[0] == pytest.approx(np.exp(-1.0))
    q = np.zeros((1, 14))
    q[0, 0] = 0.35
    assert R.track_joints(q, np.zeros((1, 14)), 0.35)[0] == pytest.approx(np.exp(-1.0))


def test_com_over_feet_uses_ankle_midpoint():
    com = np.array([[0.2, 0.0]])
    value = R.com_over_feet(com, np.array([[0.0, 0.1]]), np.array([[0.0, -0.1]]), 0.2)
    assert value[0] == pytest.approx(np.exp(-1.0))


def test_penalties():
    assert R.lin_vel_z(np.array([0.5]))[0] == 0.25
    assert R.power(np.array([[2.0, -3.0]]), np.array([[1.0, 2.0]]))[0] == 8.0
    assert R.joint_acc(np.array([[1.0]]), np.array([[0.0]]), 0.02)[0] == pytest.approx(2500.0)
    assert R.action_rate(np.array([[1.0, 2.0]]), np.array([[0.0, 0.0]]))[0] == 5.0
    assert R.action_magnitude(np.array([[1.0, -2.0], [0.0, 0.5]])).tolist() == [5.0, 0.25]
    assert R.soft_limit_excess(np.array([[-1.5, 1.2]]), np.array([-1.0, -1.0]), np.array([1.0, 1.0]))[0] == pytest.approx(0.7)
    assert R.torque_limit_excess(np.array([[50.0, -10.0]]), np.array([40.0, 40.0]))[0] == pytest.approx(50 - 0.999 * 40)
    assert R.joint_deviation(np.array([[0.1, -0.2]]), np.zeros(2))[0] == pytest.approx(0.3)
    # with an allowed posture only the part outside [default, allowed] counts: 0 + 0.2 + 0.1
    assert R.joint_deviation(np.array([[0.1, -0.2, 0.5]]), np.zeros(3), np.array([0.3, 0.0, 0.4]))[0] == pytest.approx(0.3)
    # an allowed position below the default: −0.2 is inside [−0.3, 0], −0.5 is 0.2 past it
    assert R.joint_deviation(np.array([[-0.2, -0.5]]), np.zeros(2), np.array([-0.3, -0.3]))[0] == pytest.approx(0.2)
    assert R.feet_force(np.array([[600.0, 1000.0]]))[0] == pytest.approx(100 + 400)
    assert R.feet_orientation(np.array([[[0.1, 0.0], [0.0, 0.2]]]))[0] == pytest.approx(0.05)


def test_base_orientation_mask_turns_off_commanded_rotation():
    roll, pitch = np.array([0.2, 0.2]), np.array([0.3, 0.3])
    value = R.base_orientation(roll, pitch, np.array([1.0, 1.0]), np.array([1.0, 0.0]))
    np.testing.assert_allclose(value, [0.04 + 0.09, 0.04])


def test_feet_air_time_counts_single_touchdowns_when_moving():
    first = np.array([[True, False], [True, True], [True, False]])
    air = np.array([[0.6, 0.1], [0.3, 0.3], [0.2, 0.0]])
    moving = np.array([True, True, False])
    np.testing.assert_allclose(R.feet_air_time(first, air, moving), [0.4, 0.0, 0.0])


def test_contact_terms():
    contact = np.array([[True, False], [False, False]])
    np.testing.assert_allclose(R.both_feet_air(contact), [0.0, 1.0])
    vel = np.array([[[3.0, 4.0], [1.0, 0.0]], [[1.0, 0.0], [1.0, 0.0]]])
    np.testing.assert_allclose(R.feet_slip(vel, contact), [5.0, 0.0])
