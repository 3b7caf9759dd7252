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

A bow past the waist's reach, twisted or not, is solved in 3D (``bow_posture``:
waist twisted and bent to its limit, the pelvis tilted about the twisted
torso's pitch axis, the legs free to differ so a rolled pelvis keeps both soles
flat); the training env's bow starts put the robot there
(``EventsCfg.bow_start_fraction``).
"""

from __future__ import annotations

from functools import cache

import mujoco
import numpy as np
from scipy.optimize import least_squares

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.frames import yaw_of
from ulc_teleop.controller.training.physics import FEET, build_training_model
from ulc_teleop.robots.g1.joints import G1_JOINTS, LEG_JOINTS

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


def pelvis_quat(tilt: np.ndarray | float, yaw: np.ndarray | float = 0.0, twist: np.ndarray | float = 0.0) -> np.ndarray:
    """The pelvis quaternion (…, 4: w, x, y, z) turned by ``yaw`` and then tilted by ``tilt`` about the axis a
    torso twisted by ``twist`` (its waist yaw) pitches about: with no twist, pitched forward; twisted 90°,
    rolled towards the side the torso faces."""
    tilt, yaw, twist = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (tilt, yaw, twist)))
    cy, sy, ct, st = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(tilt / 2), np.sin(tilt / 2)
    x, y = -np.sin(twist) * st, np.cos(twist) * st  # the tilt's rotation axis is Rz(twist)·ŷ
    return np.stack([cy * ct, cy * x - sy * y, cy * y + sy * x, sy * ct], axis=-1)


def place(model: mujoco.MjModel, data: mujoco.MjData, q: np.ndarray, tilt: float, twist: float = 0.0) -> None:
    """Put ``data`` in a posture: the pelvis at the origin tilted by ``tilt`` (``pelvis_quat``; no twist: pitched
    forward), the joints at ``q`` (DDS order); its kinematics and centres of mass computed."""
    data.qpos[:] = model.key("default").qpos
    data.qpos[0:3] = 0.0
    data.qpos[3:7] = pelvis_quat(tilt, twist=twist)
    data.qpos[[model.joint(n).qposadr[0] for n in G1_JOINTS.names]] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)


def _kinematics() -> tuple[mujoco.MjModel, mujoco.MjData, list[int], int, list[int]]:
    """The training model, a scratch MjData for it, and the ids the balance residuals read: both feet,
    the pelvis (its subtree's centre of mass is the robot's) and both sole sites."""
    model = build_training_model()
    return (model, mujoco.MjData(model), [model.body(f).id for f in FEET], model.body("pelvis").id,
            [model.site(s).id for s in ("left_ankle_sole_ref", "right_ankle_sole_ref")])


@cache
def _balance():
    """A residual that is zero where a posture stands balanced: ``residual(q, pelvis_pitch, height)`` =
    (sole height error, centre of mass ahead of the soles' middle, ankle pitch beyond its limits less the
    margin), on the training model's kinematics."""
    model, data, feet, pelvis, soles = _kinematics()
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


def posture(height: np.ndarray) -> np.ndarray:
    """Balanced squat joint positions (…, 29) for pelvis heights (…), interpolated on the grid."""
    table = posture_table()
    height = np.clip(np.asarray(height, dtype=np.float64), HEIGHT_GRID[0], HEIGHT_GRID[-1])
    return np.stack([np.interp(height, HEIGHT_GRID, table[:, j]) for j in range(G1_JOINTS.count)], axis=-1)


BOW_TILT_GRID = np.linspace(0.0, 0.9, 10)  # the pelvis tilts of the bow table (rad); a start stays inside the fall tilt
_WAIST_YAW = G1_JOINTS.index["waist_yaw_joint"]
# The waist twists of the bow table: the torso yaw command's range, inside the waist yaw joint's.
BOW_TWIST_GRID = np.linspace(max(C.LOWER[C.index("torso_yaw")], G1_JOINTS.lower[_WAIST_YAW]),
                             min(C.UPPER[C.index("torso_yaw")], G1_JOINTS.upper[_WAIST_YAW]), 27)
BOW_WAIST_PITCH = WAIST_REACH - _ANKLE_MARGIN  # the waist's share of a bow past its reach
BOW_BALANCE_TOLERANCE = 0.02  # m (and sin of an angle): the worst residual a balanced bow may keep
_LEGS = np.array(LEG_JOINTS)
_LEG_LOWER, _LEG_UPPER = G1_JOINTS.lower[_LEGS] + _ANKLE_MARGIN, G1_JOINTS.upper[_LEGS] - _ANKLE_MARGIN


@cache
def _bow_balance(height: float):
    """A residual that is zero where a bow stands balanced: ``residual(legs, q, tilt, twist)`` (the 12 leg
    joints in ``q``'s place, the pelvis tilted per ``pelvis_quat``) = (soles ``height`` below the pelvis and
    level with each other, flat and facing forward, as far apart as standing, the centre of mass over
    their middle), on the training model's kinematics."""
    model, data, feet, pelvis, soles = _kinematics()
    place(model, data, G1_JOINTS.default, 0.0)
    stance = data.site_xpos[soles[0], 1] - data.site_xpos[soles[1], 1]

    def residual(legs: np.ndarray, q: np.ndarray, tilt: float, twist: float) -> np.ndarray:
        q = q.copy()
        q[_LEGS] = legs
        place(model, data, q, tilt, twist)
        sole = data.site_xpos[soles]
        axes = [data.xmat[f].reshape(3, 3) for f in feet]
        middle = data.xpos[feet, :2].mean(axis=0) + [0.035, 0.0]  # middle of the soles, ahead of the ankles
        return np.array([sole[:, 2].mean() + height, sole[0, 2] - sole[1, 2],
                         *(a[i, 2] for a in axes for i in (0, 1)), *(a[1, 0] for a in axes),
                         sole[0, 0] - sole[1, 0], sole[0, 1] - sole[1, 1] - stance,
                         *(data.subtree_com[pelvis, :2] - middle)])

    return residual


@cache
def bow_table(height: float = float(C.DEFAULT[C.HEIGHT])) -> tuple[np.ndarray, np.ndarray]:
    """Balanced bows at pelvis ``height`` on the (``BOW_TWIST_GRID``, ``BOW_TILT_GRID``) grid: joint positions
    (twists, tilts, 29) with the waist twisted by the twist and bent forward to ``BOW_WAIST_PITCH``, the
    pelvis tilted about the twisted torso's pitch axis, the legs (hips pushed back, one knee bent more when
    the pelvis rolls) keeping the soles flat and the centre of mass over them; and each solution's worst
    residual (twists, tilts), over ``BOW_BALANCE_TOLERANCE`` where the legs' ranges run out."""
    balance = _bow_balance(height)

    def residual(legs: np.ndarray, q: np.ndarray, tilt: float, twist: float) -> np.ndarray:
        return np.concatenate([balance(legs, q, tilt, twist), 0.03 * (legs - G1_JOINTS.default[_LEGS])])  # nearest the default

    joints = np.zeros((len(BOW_TWIST_GRID), len(BOW_TILT_GRID), G1_JOINTS.count))
    worst = np.zeros(joints.shape[:2])
    for i, twist in enumerate(BOW_TWIST_GRID):
        q = G1_JOINTS.default.copy()
        q[_WAIST_YAW], q[_WAIST_PITCH] = twist, BOW_WAIST_PITCH
        guess = G1_JOINTS.default[_LEGS]
        for j, tilt in enumerate(BOW_TILT_GRID):  # from upright on, each solution seeding the next
            guess = least_squares(residual, np.clip(guess, _LEG_LOWER, _LEG_UPPER), bounds=(_LEG_LOWER, _LEG_UPPER),
                                  args=(q, tilt, twist)).x
            joints[i, j] = q
            joints[i, j, _LEGS] = guess
            worst[i, j] = np.abs(balance(guess, q, tilt, twist)).max()
    return joints, worst


def bow_posture(tilt: np.ndarray, twist: np.ndarray | float = 0.0, height: float = float(C.DEFAULT[C.HEIGHT])) -> np.ndarray:
    """Balanced bow joint positions (…, 29) for pelvis tilts and torso twists (…) at pelvis ``height``,
    interpolated on ``bow_table``'s grid (the waist yaw is the twist itself)."""
    table = bow_table(height)[0]
    tilt, twist = np.broadcast_arrays(np.asarray(tilt, dtype=np.float64), np.asarray(twist, dtype=np.float64))
    (i, a), (j, b) = _cell(BOW_TWIST_GRID, twist), _cell(BOW_TILT_GRID, tilt)
    a, b = a[..., None], b[..., None]
    return ((1 - a) * (1 - b) * table[i, j] + a * (1 - b) * table[i + 1, j]
            + (1 - a) * b * table[i, j + 1] + a * b * table[i + 1, j + 1])


def bow_torso_yaw(tilt: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """The torso yaw (pelvis heading frame) of a bow with the waist twisted by ``twist`` and the pelvis tilted
    by ``tilt`` about that twist's pitch axis: the twist less the heading the tilt turns the pelvis to (its
    roll is zero and its pitch the waist's plus the tilt, exactly)."""
    return np.asarray(twist) - yaw_of(pelvis_quat(tilt, twist=twist))


def bow_waist_twist(tilt: np.ndarray, torso_yaw: np.ndarray, steps: int = 4) -> np.ndarray:
    """The waist twist whose bow, the pelvis tilted by ``tilt``, has the torso at ``torso_yaw``:
    ``bow_torso_yaw``'s inverse, by Newton steps (the tilted pelvis's heading moves less than
    the twist does, so each step converges quadratically; 1e-9 rad after four at a 1.1 rad tilt)."""
    torso_yaw = np.asarray(torso_yaw, dtype=np.float64)
    twist = torso_yaw.copy()
    for _ in range(steps):
        slope = (bow_torso_yaw(tilt, twist + 1e-6) - bow_torso_yaw(tilt, twist - 1e-6)) / 2e-6
        twist = twist - (bow_torso_yaw(tilt, twist) - torso_yaw) / slope
    return twist


def commanded_bow(torso_yaw: np.ndarray, torso_pitch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bow a torso command asks of the hips: (pelvis tilt, waist twist), rad.  The tilt is the bend
    past the waist's share (``BOW_WAIST_PITCH``, its limit less the margin the bow postures keep), zero
    for a bend the waist makes alone; the twist is the one whose bow puts the torso at the commanded
    yaw (``bow_waist_twist``)."""
    bend = np.maximum(np.asarray(torso_pitch, dtype=np.float64) - BOW_WAIST_PITCH, 0.0)
    return bend, bow_waist_twist(bend, torso_yaw)


def bow_leg_allowance(bow: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The leg joints (…, 12, ``LEG_JOINTS`` order) of the balanced bow a torso command asks for
    (``commanded_bow``'s (tilt, twist); ``bow_posture``), the default pose's where the waist bends alone.  A bow turned
    aside rolls the pelvis on both hip rolls (0.43–0.47 rad at a 0.4 rad tilt twisted 1.6 rad), turns
    the hip yaws and rolls the ankles: the joints the paper's deviation terms hold at their default.
    The bows are those at the standing height, whatever height is commanded: a squat moves the
    sagittal joints, which those terms do not charge, and barely these."""
    tilt, twist = bow
    bowed = bow_posture(tilt, twist)[..., _LEGS]
    return np.where((tilt > 0.0)[..., None], bowed, G1_JOINTS.default[_LEGS])


def pelvis_tilt_allowance(height: np.ndarray, bow: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, ...]:
    """The pelvis tilt a command (its ``height`` and ``commanded_bow``'s (tilt, twist)) needs, as ranges from upright: (pitch low, pitch high, roll low, roll high), rad,
    measured as the base-orientation term does (forward pitch atan2(g_x, −g_z), roll atan2(g_y, −g_z) of the
    projected gravity g).

    The squat needs its forward pitch (``pelvis_pitch``).  A torso bend past the waist's share
    (``BOW_WAIST_PITCH``, its limit less the margin the bow postures keep) is the hips' to make, about
    the axis the twisted torso pitches about: the tilt of the bow that puts the torso exactly at the
    command (``commanded_bow``, ``pelvis_quat``).  Untwisted that is forward pelvis pitch, twisted
    90° it is roll, turned back past 90° the pelvis pitches backwards.  Allowed, not asked for: an
    upright pelvis is inside every range.
    """
    bend, twist = bow
    pitch_need = np.arctan2(np.cos(twist) * np.sin(bend), np.cos(bend))
    roll_need = np.arctan2(np.sin(twist) * np.sin(bend), np.cos(bend))
    return (np.minimum(pitch_need, 0.0), np.maximum(pelvis_pitch(height), pitch_need),
            np.minimum(roll_need, 0.0), np.maximum(roll_need, 0.0))


def bow_tilt_limit(twist: np.ndarray, height: float = float(C.DEFAULT[C.HEIGHT])) -> np.ndarray:
    """The deepest pelvis tilt (rad) a bow twisted by ``twist`` (…) holds balanced: the last tilt of the
    grid up to which every solution is within ``BOW_BALANCE_TOLERANCE``, interpolated over the twist."""
    balanced = np.cumprod(bow_table(height)[1] <= BOW_BALANCE_TOLERANCE, axis=1)
    deepest = BOW_TILT_GRID[np.maximum(balanced.sum(axis=1) - 1, 0)]
    return np.interp(twist, BOW_TWIST_GRID, deepest)


def _cell(grid: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The grid cell holding each ``x`` (clipped into the grid) and the fraction of the way across it."""
    x = np.clip(x, grid[0], grid[-1])
    i = np.clip(np.searchsorted(grid, x, side="right") - 1, 0, len(grid) - 2)
    return i, (x - grid[i]) / (grid[i + 1] - grid[i])
