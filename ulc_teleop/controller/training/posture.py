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

The same balance solved for a bow past the waist's reach (``bow_posture``:
waist bent to its limit, pelvis pitched forward, hips pushed back) is where
the training env's bow starts put the robot (``EventsCfg.bow_start_fraction``).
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
WAIST_REACH = G1_JOINTS.upper[_WAIST_PITCH]  # rad: the deepest torso bend the waist makes alone
WAIST_PITCH_LOW = G1_JOINTS.lower[_WAIST_PITCH] + _ANKLE_MARGIN  # rad: how far back a balanced posture pitches the waist


def _joints(pelvis_pitch: float, hip: float, knee: float, waist_pitch: float | None = None) -> np.ndarray:
    """The legs' pitch chains folded (soles flat under a pitched pelvis) and the waist at ``waist_pitch``
    (None: pitched back against the pelvis, keeping the torso upright until the waist's limit)."""
    q = G1_JOINTS.default.copy()
    flat = sum(G1_JOINTS.default[i] for i in _PITCH_CHAINS[0])  # default hip + knee + ankle pitch (≈ 0: flat soles)
    for h, k, a in _PITCH_CHAINS:
        q[h], q[k], q[a] = hip, knee, flat - pelvis_pitch - hip - knee
    if waist_pitch is None:
        waist_pitch = max(-pelvis_pitch, G1_JOINTS.lower[_WAIST_PITCH] + _ANKLE_MARGIN)  # the torso leans once the waist is at its limit
    q[_WAIST_PITCH] = waist_pitch
    return q


def pelvis_quat(pitch: float, yaw: float = 0.0) -> np.ndarray:
    """The pelvis quaternion (w, x, y, z) turned by ``yaw`` and then pitched forward by ``pitch``."""
    cy, sy, cp, sp = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    return np.array([cy * cp, -sy * sp, cy * sp, sy * cp])


def place(model: mujoco.MjModel, data: mujoco.MjData, q: np.ndarray, pitch: float) -> None:
    """Put ``data`` in a posture: the pelvis at the origin pitched forward by ``pitch``, the joints at ``q``
    (DDS order); its kinematics and centres of mass computed."""
    data.qpos[:] = model.key("default").qpos
    data.qpos[0:3] = 0.0
    data.qpos[3:7] = pelvis_quat(pitch)
    data.qpos[[model.joint(n).qposadr[0] for n in G1_JOINTS.names]] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)


@cache
def _balance():
    """A residual that is zero where a posture stands balanced: ``residual(q, pelvis_pitch, height)`` =
    (sole height error, centre of mass ahead of the soles' middle, ankle pitch beyond its limits less the
    margin), on the training model's kinematics."""
    model = build_training_model()
    data = mujoco.MjData(model)
    feet = [model.body(f).id for f in FEET]
    pelvis = model.body("pelvis").id
    soles = [model.site(s).id for s in ("left_ankle_sole_ref", "right_ankle_sole_ref")]
    ankle = _PITCH_CHAINS[0][2]
    ankle_low, ankle_high = G1_JOINTS.lower[ankle] + _ANKLE_MARGIN, G1_JOINTS.upper[ankle] - _ANKLE_MARGIN

    def residual(q: np.ndarray, pitch: float, height: float) -> np.ndarray:
        place(model, data, q, pitch)
        sole_z = np.mean(data.site_xpos[soles, 2])
        foot_x = np.mean(data.xpos[feet, 0] + 0.035)  # middle of the sole, ahead of the ankle
        com_x = data.subtree_com[pelvis, 0]
        ankle_excess = max(ankle_low - q[ankle], 0.0) + max(q[ankle] - ankle_high, 0.0)
        return np.array([-sole_z - height, 2.0 * (com_x - foot_x), 10.0 * ankle_excess])

    return residual


_CHAIN = _PITCH_CHAINS[0]
_HIP_KNEE_LOWER = [G1_JOINTS.lower[_CHAIN[0]], G1_JOINTS.lower[_CHAIN[1]]]
_HIP_KNEE_UPPER = [G1_JOINTS.upper[_CHAIN[0]], G1_JOINTS.upper[_CHAIN[1]]]
_HIP_KNEE_DEFAULT = np.array([G1_JOINTS.default[_CHAIN[0]], G1_JOINTS.default[_CHAIN[1]]])


@cache
def posture_table() -> np.ndarray:
    """Joint positions (len(HEIGHT_GRID), 29) of the balanced squat at each grid height, and its pelvis pitch (last column)."""
    balance = _balance()

    def residual(x: np.ndarray, height: float) -> np.ndarray:
        return np.concatenate([balance(_joints(*x), x[0], height), [0.05 * x[0]]])

    lower, upper = [0.0, *_HIP_KNEE_LOWER], [1.2, *_HIP_KNEE_UPPER]
    table = []
    guess = np.concatenate([[0.0], _HIP_KNEE_DEFAULT])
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
    return pelvis_pitch(height) + WAIST_PITCH_LOW


def squat_torso_reach_table(pelvis_pitch_max: float) -> dict:
    """What a policy's metadata carries for ``ulc_policy.lean_for_squat``: the balanced squat's pelvis
    pitch on the grid, the most the pelvis may pitch (a bow's; ``pelvis_pitch_max``, the tilt the
    episode ends at), and the waist's back pitch limit less the posture's margin."""
    return {"height": [round(float(h), 4) for h in HEIGHT_GRID],
            "pelvis_pitch": [round(float(p), 4) for p in pelvis_pitch(HEIGHT_GRID)],
            "pelvis_pitch_max": float(pelvis_pitch_max),
            "waist_pitch_low": round(float(WAIST_PITCH_LOW), 4)}


def pelvis_pitch_allowance(height: np.ndarray, torso_pitch: np.ndarray) -> np.ndarray:
    """Forward pelvis pitch (rad) a command needs: the squat's, or the part of a torso bend past the waist's reach.

    The torso pitch command is measured in the pelvis heading frame, so with the
    torso untwisted it is about pelvis pitch + waist pitch; the waist reaches
    ``G1_JOINTS.upper`` of waist pitch, and a deeper bend is the hips' to make.
    """
    return np.maximum(pelvis_pitch(height), np.asarray(torso_pitch, dtype=np.float64) - WAIST_REACH)


def posture(height: np.ndarray) -> np.ndarray:
    """Balanced squat joint positions (…, 29) for pelvis heights (…), interpolated on the grid."""
    table = posture_table()
    height = np.clip(np.asarray(height, dtype=np.float64), HEIGHT_GRID[0], HEIGHT_GRID[-1])
    return np.stack([np.interp(height, HEIGHT_GRID, table[:, j]) for j in range(G1_JOINTS.count)], axis=-1)


BOW_PELVIS_GRID = np.linspace(0.0, 1.0, 11)
BOW_WAIST_PITCH = WAIST_REACH - _ANKLE_MARGIN  # the waist's share of a bow past its reach


@cache
def bow_table(height: float = float(C.DEFAULT[C.HEIGHT])) -> np.ndarray:
    """Joint positions (len(BOW_PELVIS_GRID), 29) of a balanced bow at pelvis ``height`` for each forward
    pelvis pitch of the grid: the waist bent forward to ``BOW_WAIST_PITCH``, soles flat, and the hips
    pushed back (knees, ankles) to keep the centre of mass over the feet as the torso goes forward."""
    balance = _balance()

    def residual(x: np.ndarray, pitch: float) -> np.ndarray:
        return balance(_joints(pitch, *x, BOW_WAIST_PITCH), pitch, height)

    table, guess = [], _HIP_KNEE_DEFAULT
    for pitch in BOW_PELVIS_GRID:  # from upright forward, each solution seeding the next
        guess = least_squares(residual, guess, args=(pitch,), bounds=(_HIP_KNEE_LOWER, _HIP_KNEE_UPPER)).x
        table.append(_joints(pitch, *guess, BOW_WAIST_PITCH))
    return np.array(table)


def bow_posture(pelvis_pitch: np.ndarray, height: float = float(C.DEFAULT[C.HEIGHT])) -> np.ndarray:
    """Balanced bow joint positions (…, 29) for forward pelvis pitches (…) at pelvis ``height``, interpolated."""
    table = bow_table(height)
    pitch = np.clip(np.asarray(pelvis_pitch, dtype=np.float64), BOW_PELVIS_GRID[0], BOW_PELVIS_GRID[-1])
    return np.stack([np.interp(pitch, BOW_PELVIS_GRID, table[:, j]) for j in range(G1_JOINTS.count)], axis=-1)
