"""Squat postures: the pelvis at the asked height, soles flat, centre of mass over the feet, joints in range."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.frames import projected_gravity, torso_yaw_roll_pitch
from ulc_teleop.controller.training.physics import FEET, build_training_model
from ulc_teleop.controller.training.posture import (
    BOW_BALANCE_TOLERANCE,
    BOW_TWIST_GRID,
    BOW_WAIST_PITCH,
    HEIGHT_GRID,
    bow_leg_allowance,
    bow_posture,
    bow_table,
    bow_tilt_limit,
    bow_torso_yaw,
    bow_waist_twist,
    commanded_bow,
    lowest_torso_pitch,
    pelvis_pitch,
    pelvis_quat,
    pelvis_tilt_allowance,
    place,
    posture,
    squat_torso_reach_table,
)
from ulc_teleop.robots.g1.joints import G1_JOINTS, LEG_JOINTS


def _assert_balanced(q: np.ndarray, pitch: float, height: float, twist: float = 0.0, tolerance: float = 0.01) -> mujoco.MjData:
    """Joints in range; with the pelvis tilted by ``pitch`` (about the ``twist``ed torso's pitch axis), soles
    flat and level ``height`` below it and the centre of mass over their middle.  Returns the posed data."""
    model = build_training_model()
    data = mujoco.MjData(model)
    soles = [model.site(s).id for s in ("left_ankle_sole_ref", "right_ankle_sole_ref")]
    assert np.all(q >= G1_JOINTS.lower) and np.all(q <= G1_JOINTS.upper)
    place(model, data, q, pitch, twist)
    assert abs(-data.site_xpos[soles, 2].mean() - height) < tolerance  # pelvis this high above the soles
    assert abs(data.site_xpos[soles[0], 2] - data.site_xpos[soles[1], 2]) < tolerance  # both on the floor
    for foot in FEET:
        sole_up = data.xmat[model.body(foot).id].reshape(3, 3)[:, 2]
        assert sole_up[2] > np.cos(0.02)  # flat within ~1°
    com = data.subtree_com[model.body("pelvis").id, :2]
    np.testing.assert_allclose(com, data.xpos[[model.body(f).id for f in FEET], :2].mean(axis=0) + [0.035, 0.0], atol=tolerance)
    return data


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
        assert q[waist] == pytest.approx(BOW_WAIST_PITCH)
        assert q[hip] < previous_hip  # a deeper bow flexes the hips further
        previous_hip = q[hip]


def test_twisted_bows_roll_the_pelvis_to_bend_the_torso_past_the_waists_reach_balanced():
    model = build_training_model()
    torso = model.body("torso_link").id
    for twist in (0.8, 1.6, -1.6, 2.3):
        limit = float(bow_tilt_limit(twist))
        assert 0.3 <= limit < 0.9  # turned aside the hips' roll range stops the bow first
        for tilt in (0.2, limit):
            q = bow_posture(np.array(tilt), np.array(twist))
            data = _assert_balanced(q, tilt, 0.75, twist, tolerance=BOW_BALANCE_TOLERANCE)
            # the torso at the goal the start gets: twisted, bent by the waist's share and the pelvis's tilt
            reached = torso_yaw_roll_pitch(data.qpos[3:7], data.xquat[torso])
            np.testing.assert_allclose(reached, [bow_torso_yaw(tilt, twist), 0.0, BOW_WAIST_PITCH + tilt], atol=1e-9)
            assert abs(reached[0] - twist) < 0.1
        gravity = projected_gravity(pelvis_quat(limit, twist=twist))
        assert np.sign(np.arctan2(gravity[1], -gravity[2])) == np.sign(np.sin(twist))  # rolled towards the side it faces
    assert float(bow_tilt_limit(0.0)) == pytest.approx(0.9)
    worst = bow_table()[1]
    np.testing.assert_allclose(worst, worst[::-1], atol=2e-3)  # a twist and its mirror balance alike
    assert BOW_TWIST_GRID[0] == -BOW_TWIST_GRID[-1]


def test_the_pelvis_tilt_a_bow_needs_follows_the_torsos_twist():
    """The allowance ends exactly at the tilt of the balanced bow that puts the torso at the command."""
    height = C.DEFAULT[C.HEIGHT]
    for twist in (0.0, 0.5, 0.9, 1.6, 2.4, -1.2, -2.6):
        for bend in (0.2, 0.6, 1.05):
            yaw = bow_torso_yaw(bend, twist)  # the command that bow meets
            pitch_low, pitch_high, roll_low, roll_high = pelvis_tilt_allowance(height, commanded_bow(yaw, BOW_WAIST_PITCH + bend))
            gravity = projected_gravity(pelvis_quat(bend, yaw=0.3, twist=twist))  # that bow's pelvis, any heading
            pitch, roll = np.arctan2(gravity[0], -gravity[2]), np.arctan2(gravity[1], -gravity[2])
            # each range runs from upright (or the standing squat's 0.001 rad) to exactly that tilt
            assert pitch == pytest.approx(pitch_high if pitch > 0 else pitch_low, abs=1e-9)
            assert max(pitch_low, -pitch_high) <= 0.0 and pitch_high <= max(pitch, float(pelvis_pitch(height))) + 1e-9
            assert roll == pytest.approx(roll_high if roll > 0 else roll_low, abs=1e-9) and roll_low * roll_high == 0.0
    assert pelvis_tilt_allowance(height, commanded_bow(1.6, BOW_WAIST_PITCH + 0.4))[3] > 0.35  # turned aside: mostly roll
    assert pelvis_tilt_allowance(height, commanded_bow(2.4, BOW_WAIST_PITCH + 0.4))[0] < -0.25  # turned back: the pelvis pitches back
    np.testing.assert_allclose(pelvis_tilt_allowance(0.45, commanded_bow(1.0, 0.3)), (0.0, pelvis_pitch(0.45), 0.0, 0.0))  # a squat's own, no bend


def test_the_waist_twist_of_a_bow_inverts_its_torso_yaw():
    twist = np.linspace(-2.6, 2.6, 53)
    for bend in (0.3, 0.9, 1.1):
        yaw = bow_torso_yaw(bend, twist)
        assert np.abs(yaw - twist).max() > 0.02  # the tilted pelvis's heading moves
        np.testing.assert_allclose(bow_waist_twist(bend, yaw), twist, atol=1e-7)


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


def test_a_bow_allows_its_own_legs_and_a_bend_the_waist_makes_alone_allows_none():
    legs = list(LEG_JOINTS)
    yaw = bow_torso_yaw(np.array([0.4, 0.2]), np.array([1.6, -0.8]))
    allowed = bow_leg_allowance(commanded_bow(np.append(yaw, 1.6), np.array([BOW_WAIST_PITCH + 0.4, BOW_WAIST_PITCH + 0.2, 0.3])))
    np.testing.assert_allclose(allowed[0], bow_posture(0.4, 1.6)[legs], atol=1e-6)
    np.testing.assert_allclose(allowed[1], bow_posture(0.2, -0.8)[legs], atol=1e-6)
    np.testing.assert_array_equal(allowed[2], G1_JOINTS.default[legs])  # the waist bends 0.3 rad alone
