"""The MuJoCo backend behind the low-level robot interface."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ulc_teleop.robots.base import LOW_CMD_TARGET_OVERSHOOT, InvalidLowCmd, LowCmd
from ulc_teleop.robots.g1.description import FOOT_BODIES
from ulc_teleop.robots.g1.joints import G1_JOINTS
from ulc_teleop.robots.mujoco_backend import MujocoG1


@pytest.fixture
def robot():
    robot = MujocoG1(scene="tabletop")
    robot.connect()
    yield robot
    robot.disconnect()


def test_state_is_in_dds_order_and_starts_at_the_default_pose(robot):
    state = robot.read_state()
    np.testing.assert_allclose(state.q, G1_JOINTS.default, atol=1e-12)
    np.testing.assert_allclose(state.pelvis_imu.quaternion, [1, 0, 0, 0], atol=1e-9)
    assert state.q.shape == state.dq.shape == state.tau_est.shape == (29,)


def test_non_finite_or_misshaped_commands_are_rejected_before_the_motors(robot):
    before = robot.data.ctrl.copy()
    bad = LowCmd.hold(G1_JOINTS.default)
    bad.q[3] = np.nan
    with pytest.raises(InvalidLowCmd, match="non-finite"):
        robot.send_command(bad)
    with pytest.raises(InvalidLowCmd, match="shape"):
        robot.send_command(LowCmd(q=np.zeros(5)))
    negative = LowCmd.hold(G1_JOINTS.default)
    negative.kp[0] = -1.0
    with pytest.raises(InvalidLowCmd, match=r"kp outside \[0, 2 x default\] at motors \[0\]"):
        robot.send_command(negative)
    np.testing.assert_array_equal(robot.data.ctrl, before)


@pytest.mark.parametrize("field, motor, value, reason", [
    ("q", 3, 1e39, "q more than 0.1 rad past the joint limits"),
    ("q", 3, float(G1_JOINTS.upper[3] + LOW_CMD_TARGET_OVERSHOOT[3]) + 0.2, "q more than 0.1 rad past the joint limits"),
    ("kp", 5, 1e6, "kp outside"),
    ("kd", 7, 2.5 * float(G1_JOINTS.kd[7]), "kd outside"),
    ("tau", 12, 1.01 * float(G1_JOINTS.effort[12]), "tau beyond the motor's effort"),
    ("dq", 20, 1.01 * float(G1_JOINTS.velocity[20]), "dq beyond the motor's speed"),
])
def test_finite_commands_past_the_motors_bounds_are_rejected_too(robot, field, motor, value, reason):
    """The backends' last gate, for a command that bypassed the safety layer's clamps."""
    before = robot.data.ctrl.copy()
    command = LowCmd.hold(G1_JOINTS.default)
    getattr(command, field)[motor] = value
    with pytest.raises(InvalidLowCmd, match=rf"{reason}.* at motors \[{motor}\]"):
        robot.send_command(command)
    np.testing.assert_array_equal(robot.data.ctrl, before)


def test_a_limp_joint_may_have_any_finite_target():
    """Damping sends q = 0 with kp = 0: no joint-range check applies where there is no stiffness."""
    from ulc_teleop.robots.base import validate_low_cmd

    limp = LowCmd.damping()
    limp.q[:] = 10.0
    validate_low_cmd(limp)


def test_per_command_gains_reach_the_actuators(robot):
    robot.send_command(LowCmd.damping())
    np.testing.assert_allclose(robot.model.actuator_biasprm[:, 1], 0.0)
    np.testing.assert_allclose(-robot.model.actuator_biasprm[:, 2], G1_JOINTS.kd)
    robot.send_command(LowCmd.hold(G1_JOINTS.default))
    np.testing.assert_allclose(-robot.model.actuator_biasprm[:, 1], G1_JOINTS.kp)


def test_damping_mode_lowers_the_robot_without_torque_spikes(robot):
    robot.send_command(LowCmd.damping())
    state = robot.step(1.0)
    assert np.all(np.abs(state.tau_est) <= G1_JOINTS.effort + 1e-6)
    assert robot.sim.base_position()[2] < 0.7


def test_wrist_payload_adds_mass(robot):
    total = robot.model.body_mass.sum()
    robot.sim.set_wrist_payload(2.0, 1.0)
    assert robot.model.body_mass.sum() == pytest.approx(total + 3.0)
    with pytest.raises(ValueError):
        robot.sim.set_wrist_payload(-1.0, 0.0)


def test_stereo_cameras_render_two_different_views(robot):
    left, right = robot.sim.render_stereo(64, 48)
    assert left.shape == right.shape == (48, 64, 3) and left.dtype == np.uint8
    assert left.std() > 5 and not np.array_equal(left, right)


def test_reset_returns_to_the_named_pose(robot):
    robot.step(0.5)
    state = robot.reset("zero")
    np.testing.assert_allclose(state.q, 0.0, atol=1e-12)
    assert robot.sim.base_position()[2] == pytest.approx(0.793)


def test_foot_contact_forces_carry_the_robot_weight(robot):
    robot.send_command(LowCmd.hold(G1_JOINTS.default))
    robot.step(0.1)
    model, data = robot.model, robot.data
    feet = {model.body(body).id for body in FOOT_BODIES}
    wrench, lift = np.zeros(6), 0.0
    for i in range(data.ncon):  # the normal force of every foot contact with the floor, in the world frame
        contact = data.contact[i]
        bodies = {model.geom_bodyid[contact.geom1], model.geom_bodyid[contact.geom2]}
        if bodies & feet:
            mujoco.mj_contactForce(model, data, i, wrench)
            lift += abs((contact.frame.reshape(3, 3).T @ wrench[:3])[2])
    assert lift == pytest.approx(model.body_mass[1:32].sum() * 9.81, rel=0.3)
