"""Statically balanced squat postures of the G1, from its own model.

For a pelvis height h the legs fold symmetrically (hip pitch, knee, ankle
pitch) with the soles flat and the whole-body centre of mass over the middle
of the feet.  Below ~0.6 m the ankle's dorsiflexion limit (−0.87 rad) stops
an upright pelvis, so the pelvis may pitch forward (the waist pitches back by
as much, keeping the torso upright as a zero torso command asks, until the
waist reaches its limit); a small cost keeps that pitch at zero where it is
not needed.  Solved once on a grid
with the training model's kinematics and interpolated.

Used as guidance while the policy learns stage T2: the kickstarting teacher
(the distilled walker) knows only standing height, so its targets are shifted
by ``posture(h) − posture(h_default)`` for a commanded height h.
"""

from __future__ import annotations

from functools import cache

import mujoco
import numpy as np
from scipy.optimize import least_squares

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.training.physics import FEET, build_training_model
from ulc_teleop.robots.g1.joints import G1_JOINTS

_PITCH_CHAINS = [tuple(G1_JOINTS.index[f"{side}_{j}_joint"] for j in ("hip_pitch", "knee", "ankle_pitch")) for side in ("left", "right")]
HEIGHT_GRID = np.linspace(C.LOWER[C.HEIGHT], C.UPPER[C.HEIGHT], 19)


_WAIST_PITCH = G1_JOINTS.index["waist_pitch_joint"]
_ANKLE_MARGIN = 0.05  # rad inside the ankle and waist pitch limits


def _joints(pelvis_pitch: float, hip: float, knee: float) -> np.ndarray:
    q = G1_JOINTS.default.copy()
    flat = sum(G1_JOINTS.default[i] for i in _PITCH_CHAINS[0])  # default hip + knee + ankle pitch (≈ 0: flat soles)
    for h, k, a in _PITCH_CHAINS:
        q[h], q[k], q[a] = hip, knee, flat - pelvis_pitch - hip - knee
    q[_WAIST_PITCH] = max(-pelvis_pitch, G1_JOINTS.lower[_WAIST_PITCH] + _ANKLE_MARGIN)  # the torso leans once the waist is at its limit
    return q


def _pelvis_quat(pitch: float) -> np.ndarray:
    return np.array([np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0])


@cache
def posture_table() -> np.ndarray:
    """Joint positions (len(HEIGHT_GRID), 29) of the balanced squat at each grid height."""
    model = build_training_model()
    data = mujoco.MjData(model)
    joint_qpos = np.array([model.joint(n).qposadr[0] for n in G1_JOINTS.names])
    feet = [model.body(f).id for f in FEET]
    pelvis = model.body("pelvis").id
    soles = [model.site(s).id for s in ("left_ankle_sole_ref", "right_ankle_sole_ref")]
    ankle = _PITCH_CHAINS[0][2]
    ankle_low, ankle_high = G1_JOINTS.lower[ankle] + _ANKLE_MARGIN, G1_JOINTS.upper[ankle] - _ANKLE_MARGIN

    def residual(x: np.ndarray, height: float) -> np.ndarray:
        q = _joints(*x)
        data.qpos[:] = model.key("default").qpos
        data.qpos[0:3] = 0.0
        data.qpos[3:7] = _pelvis_quat(x[0])
        data.qpos[joint_qpos] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        sole_z = np.mean(data.site_xpos[soles, 2])
        foot_x = np.mean(data.xpos[feet, 0] + 0.035)  # middle of the sole, ahead of the ankle
        com_x = data.subtree_com[pelvis, 0]
        ankle_excess = max(ankle_low - q[ankle], 0.0) + max(q[ankle] - ankle_high, 0.0)
        return np.array([-sole_z - height, 2.0 * (com_x - foot_x), 10.0 * ankle_excess, 0.05 * x[0]])

    chain = _PITCH_CHAINS[0]
    lower = [0.0, G1_JOINTS.lower[chain[0]], G1_JOINTS.lower[chain[1]]]
    upper = [1.2, G1_JOINTS.upper[chain[0]], G1_JOINTS.upper[chain[1]]]
    table = []
    guess = np.array([0.0, G1_JOINTS.default[chain[0]], G1_JOINTS.default[chain[1]]])
    for height in HEIGHT_GRID[::-1]:  # from standing down, each solution seeding the next
        guess = least_squares(residual, guess, args=(height,), bounds=(lower, upper)).x
        table.append(np.concatenate([_joints(*guess), [guess[0]]]))
    return np.array(table[::-1])


def pelvis_pitch(height: np.ndarray) -> np.ndarray:
    """Forward pelvis pitch (rad) of the balanced squat at pelvis heights (…)."""
    height = np.clip(np.asarray(height, dtype=np.float64), HEIGHT_GRID[0], HEIGHT_GRID[-1])
    return np.interp(height, HEIGHT_GRID, posture_table()[:, -1])


def lowest_torso_pitch(height: np.ndarray) -> np.ndarray:
    """The most backward torso pitch (rad, pelvis heading frame) the balanced squat at pelvis heights (…)
    allows: its pelvis pitch with the waist pitched back to its limit (less the margin).  It is
    above zero below ~0.53 m: there the squat has the torso lean forward."""
    return pelvis_pitch(height) + G1_JOINTS.lower[_WAIST_PITCH] + _ANKLE_MARGIN


def lowest_torso_pitch_table() -> dict[str, list[float]]:
    """:func:`lowest_torso_pitch` on the grid, as a policy's metadata carries it (``ulc_policy.lean_for_squat``)."""
    return {"height": [round(float(h), 4) for h in HEIGHT_GRID], "pitch": [round(float(p), 4) for p in lowest_torso_pitch(HEIGHT_GRID)]}


def pelvis_pitch_allowance(height: np.ndarray, torso_pitch: np.ndarray) -> np.ndarray:
    """Forward pelvis pitch (rad) a command needs: the squat's, or the part of a torso bend past the waist's reach.

    The torso pitch command is measured in the pelvis heading frame, so with the
    torso untwisted it is about pelvis pitch + waist pitch; the waist reaches
    ``G1_JOINTS.upper`` of waist pitch, and a deeper bend is the hips' to make.
    """
    waist_reach = G1_JOINTS.upper[_WAIST_PITCH]
    return np.maximum(pelvis_pitch(height), np.asarray(torso_pitch, dtype=np.float64) - waist_reach)


def posture(height: np.ndarray) -> np.ndarray:
    """Balanced squat joint positions (…, 29) for pelvis heights (…), interpolated on the grid."""
    table = posture_table()
    height = np.clip(np.asarray(height, dtype=np.float64), HEIGHT_GRID[0], HEIGHT_GRID[-1])
    return np.stack([np.interp(height, HEIGHT_GRID, table[:, j]) for j in range(G1_JOINTS.count)], axis=-1)
