import mujoco
import numpy as np

from ulc_teleop.controller.frames import torso_yaw_roll_pitch, waist_angles_for_torso, zxy_angles, zxy_matrix
from ulc_teleop.robots.g1.joints import G1_JOINTS, WAIST_JOINTS
from ulc_teleop.robots.g1.mjcf import build_spec


def test_zxy_angles_invert_zxy_matrix():
    angles = np.random.default_rng(0).uniform([-3.0, -1.4, -3.0], [3.0, 1.4, 3.0], size=(50, 3))
    np.testing.assert_allclose(zxy_angles(zxy_matrix(angles)), angles, atol=1e-12)


def test_with_the_pelvis_level_the_waist_angles_are_the_torso_command():
    command = np.array([0.7, -0.2, 0.4])
    np.testing.assert_allclose(waist_angles_for_torso(np.array([1.0, 0, 0, 0]), command), command, atol=1e-12)


def test_the_waist_angles_put_the_g1_torso_at_the_command_with_the_pelvis_tilted():
    """On the G1 model: pelvis tilted (and turned) at random, waist set to the angles, the torso measures the command."""
    model = build_spec("training").compile()
    data = mujoco.MjData(model)
    torso = model.body("torso_link").id
    waist_qpos = [model.joint(G1_JOINTS.names[j]).qposadr[0] for j in WAIST_JOINTS]
    rng = np.random.default_rng(1)
    for _ in range(10):
        pelvis_quat = np.zeros(4)
        mujoco.mju_mat2Quat(pelvis_quat, zxy_matrix(rng.uniform([-3.0, -0.4, -0.6], [3.0, 0.4, 0.6])).ravel())
        command = rng.uniform([-1.5, -0.4, -0.4], [1.5, 0.4, 0.5])
        data.qpos[3:7] = pelvis_quat
        data.qpos[waist_qpos] = waist_angles_for_torso(pelvis_quat, command)
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(torso_yaw_roll_pitch(pelvis_quat, data.xquat[torso]), command, atol=1e-9)
