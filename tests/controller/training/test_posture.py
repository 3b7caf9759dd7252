"""Squat postures: the pelvis at the asked height, soles flat, centre of mass over the feet, joints in range."""

from __future__ import annotations

import mujoco
import numpy as np

from ulc_teleop.controller.training.physics import FEET, build_training_model
from ulc_teleop.controller.training.posture import (
    BOW_WAIST_PITCH,
    HEIGHT_GRID,
    bow_posture,
    lowest_torso_pitch,
    pelvis_pitch,
    pelvis_quat,
    place,
    posture,
    squat_torso_reach_table,
)
from ulc_teleop.robots.g1.joints import G1_JOINTS


def _assert_balanced(q: np.ndarray, pitch: float, height: float) -> None:
    """Joints in range; with the pelvis pitched by ``pitch``, soles flat ``height`` below it and the centre of
    mass over their middle."""
    model = build_training_model()
    data = mujoco.MjData(model)
    soles = [model.site(s).id for s in ("left_ankle_sole_ref", "right_ankle_sole_ref")]
    assert np.all(q >= G1_JOINTS.lower) and np.all(q <= G1_JOINTS.upper)
    place(model, data, q, pitch)
    assert abs(-data.site_xpos[soles, 2].mean() - height) < 0.01  # pelvis this high above the soles
    for foot in FEET:
        sole_up = data.xmat[model.body(foot).id].reshape(3, 3)[:, 2]
        assert sole_up[2] > np.cos(0.02)  # flat within ~1°
    com_x = data.subtree_com[model.body("pelvis").id, 0]
    assert abs(com_x - (data.xpos[[model.body(f).id for f in FEET], 0].mean() + 0.035)) < 0.01


def test_postures_reach_the_height_balanced_with_flat_soles():
    knee = G1_JOINTS.index["left_knee_joint"]
    previous_knee = -np.inf
    for height in (0.74, 0.6, 0.45, 0.32):
        q = posture(np.array(height))
        _assert_balanced(q, float(pelvis_pitch(height)), height)
        assert q[knee] > previous_knee  # lower means more folded
        previous_knee = q[knee]


def test_bows_bend_the_waist_to_its_share_and_the_hips_the_rest_balanced_at_standing_height():
    hip, waist = G1_JOINTS.index["left_hip_pitch_joint"], G1_JOINTS.index["waist_pitch_joint"]
    previous_hip = np.inf
    for pitch in (0.0, 0.25, 0.5, 0.8):
        q = bow_posture(np.array(pitch))
        _assert_balanced(q, pitch, 0.75)
        assert q[waist] == BOW_WAIST_PITCH
        assert q[hip] < previous_hip  # a deeper bow flexes the hips further
        previous_hip = q[hip]


def test_the_pelvis_quaternion_turns_then_pitches():
    yaw, pitch = 0.7, 0.4
    w, x, y, z = pelvis_quat(pitch, yaw)
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, np.array([w, x, y, z]))
    forward = rotation.reshape(3, 3)[:, 0]  # the pelvis's x axis: along the heading, tipped down by the pitch
    np.testing.assert_allclose(forward, [np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)], atol=1e-12)


def test_the_lowest_torso_pitch_leans_forward_only_in_a_deep_squat():
    waist_pitch = G1_JOINTS.index["waist_pitch_joint"]
    assert lowest_torso_pitch(0.75) < -0.45  # standing: the waist can pitch the torso back to near its limit
    assert lowest_torso_pitch(0.35) > 0.25  # deep: the torso must lean forward
    lowest = lowest_torso_pitch(HEIGHT_GRID)
    leaning = lowest > 0  # where the squat posture has its waist at the limit, its torso pitch is the lowest
    torso = pelvis_pitch(HEIGHT_GRID) + posture(HEIGHT_GRID)[:, waist_pitch]
    np.testing.assert_allclose(torso[leaning], lowest[leaning], atol=1e-9)
    table = squat_torso_reach_table(1.0)  # untwisted, its floor is the lowest torso pitch
    untwisted_floor = np.interp(0.4, table["height"], table["pelvis_pitch"]) + table["waist_pitch_low"]
    np.testing.assert_allclose(untwisted_floor, lowest_torso_pitch(0.4), atol=1e-3)
