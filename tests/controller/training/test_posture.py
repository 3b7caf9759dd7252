"""Squat postures: the pelvis at the asked height, soles flat, centre of mass over the feet, joints in range."""

from __future__ import annotations

import mujoco
import numpy as np

from ulc_teleop.controller.training.physics import FEET, build_training_model
from ulc_teleop.controller.training.posture import (
    HEIGHT_GRID,
    lowest_torso_pitch,
    lowest_torso_pitch_table,
    pelvis_pitch,
    posture,
)
from ulc_teleop.robots.g1.joints import G1_JOINTS


def test_postures_reach_the_height_balanced_with_flat_soles():
    model = build_training_model()
    data = mujoco.MjData(model)
    joint_qpos = np.array([model.joint(n).qposadr[0] for n in G1_JOINTS.names])
    soles = [model.site(s).id for s in ("left_ankle_sole_ref", "right_ankle_sole_ref")]
    knee = G1_JOINTS.index["left_knee_joint"]
    previous_knee = -np.inf
    for height in (0.74, 0.6, 0.45, 0.32):
        q = posture(np.array(height))
        assert np.all(q >= G1_JOINTS.lower) and np.all(q <= G1_JOINTS.upper)
        data.qpos[:] = model.key("default").qpos
        data.qpos[0:3] = 0.0
        pitch = float(pelvis_pitch(height))
        data.qpos[3:7] = [np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0]
        data.qpos[joint_qpos] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        assert abs(-data.site_xpos[soles, 2].mean() - height) < 0.01  # pelvis this high above the soles
        for foot in FEET:
            sole_up = data.xmat[model.body(foot).id].reshape(3, 3)[:, 2]
            assert sole_up[2] > np.cos(0.02)  # flat within ~1°
        com_x = data.subtree_com[model.body("pelvis").id, 0]
        assert abs(com_x - (data.xpos[[model.body(f).id for f in FEET], 0].mean() + 0.035)) < 0.01
        assert q[knee] > previous_knee  # lower means more folded
        previous_knee = q[knee]


def test_the_lowest_torso_pitch_leans_forward_only_in_a_deep_squat():
    waist_pitch = G1_JOINTS.index["waist_pitch_joint"]
    assert lowest_torso_pitch(0.75) < -0.45  # standing: the waist can pitch the torso back to near its limit
    assert lowest_torso_pitch(0.35) > 0.25  # deep: the torso must lean forward
    lowest = lowest_torso_pitch(HEIGHT_GRID)
    leaning = lowest > 0  # where the squat posture has its waist at the limit, its torso pitch is the lowest
    torso = pelvis_pitch(HEIGHT_GRID) + posture(HEIGHT_GRID)[:, waist_pitch]
    np.testing.assert_allclose(torso[leaning], lowest[leaning], atol=1e-9)
    table = lowest_torso_pitch_table()
    np.testing.assert_allclose(np.interp(0.4, table["height"], table["pitch"]), lowest_torso_pitch(0.4), atol=1e-3)
