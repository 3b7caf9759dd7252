"""Squat postures: the pelvis at the asked height, soles flat, centre of mass over the feet, joints in range."""

from __future__ import annotations

import mujoco
import numpy as np

from ulc_teleop.controller.training.physics import FEET, build_training_model
from ulc_teleop.controller.training.posture import (
    BEND_PELVIS_GRID,
    HEIGHT_GRID,
    bend_posture_table,
    lowest_torso_pitch,
    lowest_torso_pitch_table,
    pelvis_pitch,
    posture,
)
from ulc_teleop.robots.g1.joints import G1_JOINTS


def _stance(q: np.ndarray, pelvis_pitch: float) -> tuple[float, float, float]:
    """(pelvis height above the soles, worst sole tilt in rad, centre of mass ahead of the soles' middle)
    of joint positions ``q`` with the pelvis pitched forward ``pelvis_pitch``."""
    model = build_training_model()
    data = mujoco.MjData(model)
    joint_qpos = np.array([model.joint(n).qposadr[0] for n in G1_JOINTS.names])
    soles = [model.site(s).id for s in ("left_ankle_sole_ref", "right_ankle_sole_ref")]
    data.qpos[:] = model.key("default").qpos
    data.qpos[0:3] = 0.0
    data.qpos[3:7] = [np.cos(pelvis_pitch / 2), 0.0, np.sin(pelvis_pitch / 2), 0.0]
    data.qpos[joint_qpos] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    feet = [model.body(f).id for f in FEET]
    tilt = max(np.arccos(np.clip(data.xmat[f].reshape(3, 3)[2, 2], -1.0, 1.0)) for f in feet)
    com_ahead = data.subtree_com[model.body("pelvis").id, 0] - (data.xpos[feet, 0].mean() + 0.035)
    return -data.site_xpos[soles, 2].mean(), tilt, com_ahead


def test_postures_reach_the_height_balanced_with_flat_soles():
    knee = G1_JOINTS.index["left_knee_joint"]
    previous_knee = -np.inf
    for height in (0.74, 0.6, 0.45, 0.32):
        q = posture(np.array(height))
        assert np.all(q >= G1_JOINTS.lower) and np.all(q <= G1_JOINTS.upper)
        reached, tilt, com_ahead = _stance(q, float(pelvis_pitch(height)))
        assert abs(reached - height) < 0.01  # pelvis this high above the soles
        assert tilt < 0.02  # flat within ~1°
        assert abs(com_ahead) < 0.01
        assert q[knee] > previous_knee  # lower means more folded
        previous_knee = q[knee]


def test_bow_postures_push_the_hips_back_and_stay_balanced():
    """Past the waist's reach the pelvis pitches forward; the hips flex and the centre of mass stays over the feet."""
    table = bend_posture_table()
    chain = [G1_JOINTS.index[f"{side}_{j}_joint"] for j in ("hip_pitch", "knee", "ankle_pitch") for side in ("left", "right")]
    waist = G1_JOINTS.index["waist_pitch_joint"]
    for height in (0.75, 0.6, 0.45):
        i = int(np.argmin(np.abs(HEIGHT_GRID - height)))
        hips = []
        for j, pitch in enumerate(BEND_PELVIS_GRID):
            if pitch < pelvis_pitch(HEIGHT_GRID[i]) or pitch > 0.85:  # deeper than the squat's, and short of the knees' stop standing
                continue
            q = G1_JOINTS.default.copy()
            q[chain] = np.repeat(table[i, j], 2)
            q[waist] = G1_JOINTS.upper[waist]
            assert np.all(q >= G1_JOINTS.lower - 1e-9) and np.all(q <= G1_JOINTS.upper + 1e-9)
            reached, tilt, com_ahead = _stance(q, float(pitch))
            assert abs(reached - HEIGHT_GRID[i]) < 0.01 and tilt < 0.02 and abs(com_ahead) < 0.01, (height, pitch)
            hips.append(table[i, j, 0])
        assert len(hips) >= 2 and np.all(np.diff(hips) < 0)  # a deeper bow flexes the hips further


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
