"""Whole-body retargeting of operator palm poses to ULC command fields (placo IK).

The operator (browser or VR) moves two palm targets; ULC takes pelvis height,
torso orientation and 14 arm joint targets.  :class:`Retargeter` bridges the
two with a floating-base whole-body IK on the project's own URDF
(:func:`ulc_teleop.robots.g1.urdf.build_urdf`), solved a few QP iterations per
control tick with placo:

* both palms: frame tasks (position + orientation, configurable weights);
* both soles: strong frame tasks at their poses when engaged, so the feet stay
  planted and the legs bend to lower the pelvis;
* balance: the centre of mass is kept inside the feet's support polygon (with
  a margin) and weakly pulled over the midpoint of the soles;
* torso: kept near upright with a low weight (roll and yaw a little more
  firmly than pitch), so a low or far target pitches the torso (hips + waist)
  and lowers the pelvis instead of leaving the hand short;
* posture: a weak pull toward the default standing pose, pelvis height
  included (hip roll/yaw and ankle roll held more firmly, so reaching bends
  the legs rather than splaying or twisting them);
* joint limits and joint velocity limits (placo constraints, the velocity
  limits holding over a whole tick);
* the command ranges: pelvis height in [0.31, 0.76] m (the command's 0.75 m
  top is the 0.76 m default stance clipped) and torso yaw, roll and pitch
  inside their ranges are one-sided bounds of the IK itself (strong tasks
  switched on at a range edge only), so the IK does not lean on a posture ULC
  cannot be asked for; :meth:`Retargeter.limit_to` narrows them, and the arm
  joints' limits, to a controller's operational range;
* step damping that grows with the remaining palm error (Levenberg-Marquardt
  style), which keeps the solver from oscillating against joint velocity limits
  when a target is out of reach.

Palm feedback closes the loop through the robot.  The IK solves open-loop on
its own model, but the policy realises its posture only approximately (it
stands a few centimetres below a tall height command and twists the torso a
little less than asked), so the real palms would settle several centimetres
from where the IK puts them.  Given the robot's measured joints and pelvis
orientation (:meth:`Retargeter.measured_palms`, placed relative to the feet so
it needs no base position), :meth:`Retargeter.solve` estimates each palm's
offset between the IK's palm and the real one with a first-order filter
(:attr:`Retargeter.FEEDBACK_TIME_CONSTANT`) and aims the IK at the operator's
target plus that offset, so the real palm converges on the target.  The
estimate is bounded (:attr:`Retargeter.MAX_PALM_CORRECTION`); it is an
observer, not an integrator of the target error, so an unreachable target does
not wind it up.

The IK state is what ULC is asked to realise: from it the retargeter reads the
pelvis height above the ground, the torso yaw/roll/pitch in the ULC convention
(:func:`ulc_teleop.controller.frames.torso_yaw_roll_pitch`) and the arm joint
angles, all clamped to :data:`ulc_teleop.controller.commands.LOWER` / ``UPPER``.

Operator targets are never used raw: each tick the target handed to the IK
moves toward the operator's by at most :attr:`Retargeter.MAX_PALM_SPEED` m/s and
:attr:`Retargeter.MAX_PALM_ANGULAR_SPEED` rad/s (times ``dt``), after being
clipped into a generous workspace box; a non-finite target holds the previous
one.  A jump in the input (tracking glitch, re-grab) thus becomes a bounded
motion.  Everything is deterministic: the same engage and the same target
sequence give the same outputs.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from ulc_teleop.controller import commands
from ulc_teleop.controller.frames import quat_to_matrix
from ulc_teleop.robots.g1.description import DEFAULT_PELVIS_HEIGHT, FOOT_CONTACT_POINTS, SITES
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS
from ulc_teleop.robots.g1.urdf import build_urdf

ROBOT_FRAME_DOC = """Palm targets and poses are 4x4 homogeneous matrices in the robot-centred frame.

The robot frame has its origin on the ground under the pelvis, x along the
pelvis heading (forward), y to the robot's left and z up; the ground is z = 0.
It is set when the retargeter is engaged and the feet are planted in it: when
the IK later shifts the hips back to balance a forward reach, the frame does
not follow, so a still operator target stays still relative to the feet.  The
palm frames are the URDF's ``left_palm`` / ``right_palm`` (8 cm beyond the
wrist yaw link, with that link's axes: x along the hand).
"""

SIDES = ("left", "right")
PALM_FRAMES = {"left": "left_palm", "right": "right_palm"}
SOLE_FRAMES = {"left": "left_ankle_sole_ref", "right": "right_ankle_sole_ref"}

_BODY_JOINTS = np.array([i for i in range(G1_JOINTS.count) if i not in set(ARM_JOINTS.tolist())], dtype=np.int64)
_LATERAL_LEG_JOINTS = G1_JOINTS.select(lambda n: any(k in n for k in ("hip_roll", "hip_yaw", "ankle_roll")))
_HEIGHT_RANGE = (float(commands.LOWER[commands.HEIGHT]), float(commands.UPPER[commands.HEIGHT]))
_TORSO_LO, _TORSO_HI = np.array(commands.LOWER[commands.TORSO]), np.array(commands.UPPER[commands.TORSO])
_ARM_LO, _ARM_HI = np.array(commands.LOWER[commands.ARMS]), np.array(commands.UPPER[commands.ARMS])


@dataclass
class RetargetResult:
    """ULC command fields for one tick, plus how well the IK reached the targets."""

    arms: np.ndarray  # (14,) arm joint targets, DDS order (== commands.ARM_FIELDS order)
    torso: np.ndarray  # (3,) torso yaw, roll, pitch (ULC convention, frames.torso_yaw_roll_pitch)
    height: float  # pelvis height above the ground
    position_error: np.ndarray  # (2,) m, left/right IK palm distance to its target (operator's + correction) after solving
    rotation_error: np.ndarray  # (2,) rad
    solve_seconds: float
    correction: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))  # m, per palm: the feedback offset in use
    qp_failures: int = 0  # this tick's QP steps placo could not solve (the IK state held through them)

    def apply_to(self, command: np.ndarray) -> np.ndarray:
        """Copy of a 21-vector ULC command with height, torso and arms replaced, clamped to commands.LOWER/UPPER.

        The other fields (vx, vy, wz) are copied unchanged.
        """
        out = np.array(command, dtype=np.float64, copy=True)
        if out.shape != (commands.DIM,):
            raise commands.InvalidCommand(f"ULC command must have {commands.DIM} values; got shape {out.shape}")
        out[commands.HEIGHT] = np.clip(self.height, *_HEIGHT_RANGE)
        out[commands.TORSO] = np.clip(self.torso, _TORSO_LO, _TORSO_HI)
        out[commands.ARMS] = np.clip(self.arms, _ARM_LO, _ARM_HI)
        return out


# ----------------------------------------------------------------------------- rotation helpers
# Scalar twins of frames.rot_x/rot_y/rot_z/yaw_of/zxy_angles, kept for the IK's per-iteration hot path:
# 1.6 µs a matrix against frames' batched 22 µs (measured), several per QP step.


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _heading(r_pelvis: np.ndarray) -> float:
    """Yaw of the pelvis (same as frames.yaw_of on its quaternion)."""
    return math.atan2(r_pelvis[1, 0], r_pelvis[0, 0])


def torso_angles(r_pelvis: np.ndarray, r_torso: np.ndarray) -> np.ndarray:
    """frames.torso_yaw_roll_pitch on rotation matrices: ZXY (yaw, roll, pitch) of the torso in the pelvis heading frame."""
    rel = _rot_z(-_heading(r_pelvis)) @ r_torso
    roll = math.asin(min(1.0, max(-1.0, rel[2, 1])))
    yaw = math.atan2(-rel[0, 1], rel[1, 1])
    pitch = math.atan2(-rel[2, 0], rel[2, 2])
    return np.array([yaw, roll, pitch])


def _rotation_angle(r: np.ndarray) -> float:
    """Angle of a rotation matrix, in [0, pi]."""
    return math.acos(min(1.0, max(-1.0, (r[0, 0] + r[1, 1] + r[2, 2] - 1.0) * 0.5)))


def _log_so3(r: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of a rotation matrix."""
    angle = _rotation_angle(r)
    if angle < 1e-9:
        return np.zeros(3)
    if angle > math.pi - 1e-6:
        b = (r + np.eye(3)) * 0.5
        k = int(np.argmax(np.diag(b)))
        axis = b[:, k] / math.sqrt(max(b[k, k], 1e-12))
        return axis / np.linalg.norm(axis) * angle
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return w * (angle / (2.0 * math.sin(angle)))


def _exp_so3(w: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def _orthonormalize(r: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (operator input may be slightly off SO(3))."""
    u, _, vt = np.linalg.svd(r)
    if np.linalg.det(u @ vt) < 0.0:
        u[:, -1] = -u[:, -1]
    return u @ vt


def step_pose(current: np.ndarray, target: np.ndarray, max_translation: float, max_rotation: float) -> np.ndarray:
    """``current`` moved toward ``target`` by at most ``max_translation`` (m) and ``max_rotation`` (rad)."""
    out = np.eye(4)
    delta = target[:3, 3] - current[:3, 3]
    distance = float(np.linalg.norm(delta))
    if distance > max_translation:
        delta = delta * (max_translation / distance)
    out[:3, 3] = current[:3, 3] + delta
    w = _log_so3(current[:3, :3].T @ target[:3, :3])
    angle = float(np.linalg.norm(w))
    if angle > max_rotation:
        w = w * (max_rotation / angle)
    out[:3, :3] = _orthonormalize(current[:3, :3] @ _exp_so3(w))
    return out


def _feet_frame(robot) -> np.ndarray:
    """4x4 ground frame of a placo robot's feet: under the soles' midpoint, at the lower sole, along their mean heading.

    A lifted foot moves the midpoint; the lower sole is the one on the ground.
    """
    soles = [np.array(robot.get_T_world_frame(SOLE_FRAMES[s])) for s in SIDES]
    forward = soles[0][:3, 0] + soles[1][:3, 0]
    frame = np.eye(4)
    frame[:3, :3] = _rot_z(math.atan2(forward[1], forward[0]))
    frame[:2, 3] = 0.5 * (soles[0][:2, 3] + soles[1][:2, 3])
    frame[2, 3] = min(soles[0][2, 3], soles[1][2, 3])
    return frame


def _clockwise_hull(points: np.ndarray) -> list[np.ndarray]:
    """Convex hull of 2D points, clockwise (the order placo's CoM polygon constraint expects)."""
    pts = sorted({(float(x), float(y)) for x, y in np.round(points, 12)})

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    upper: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    counter_clockwise = lower[:-1] + upper[:-1]
    return [np.array(p) for p in reversed(counter_clockwise)]


# ----------------------------------------------------------------------------- one-sided bounds


class _Bound:
    """A one-sided limit of the IK handled as an active set.

    A strong task holds the quantity at the range edge.  It is switched on when
    a QP step would leave the range (that step is then redone with it) and
    switched off once the rest of the problem pulls back inside: with the
    bound on, a solution that ends strictly inside means the other tasks want
    to go there.
    """

    def __init__(self, name: str, task, lo: float, hi: float, weight: float):
        self.name, self.task, self.lo, self.hi, self.weight = name, task, lo, hi, weight
        self.edge: float | None = None
        self.task.configure(name, "soft", 0.0)

    def outside(self, value: float) -> bool:
        return value < self.lo or value > self.hi

    def activate(self, value: float) -> None:
        self.edge = self.lo if value < self.lo else self.hi
        self.task.configure(self.name, "soft", self.weight)

    def release_if_inside(self, value: float) -> None:
        if (self.edge == self.lo and value > self.lo) or (self.edge == self.hi and value < self.hi):
            self.deactivate()

    def deactivate(self) -> None:
        if self.edge is not None:
            self.task.configure(self.name, "soft", 0.0)
        self.edge = None


# ----------------------------------------------------------------------------- the retargeter


class Retargeter:
    """Floating-base whole-body IK from two palm targets to ULC height, torso and arm fields.

    Poses are in the robot frame, see :data:`ROBOT_FRAME_DOC`.  Call
    :meth:`engage` when the operator takes control (operator targets start at
    the returned palm poses), then :meth:`solve` once per control tick.
    """

    # Operator target rate limit, per second (applied per tick with ``dt``).
    MAX_PALM_SPEED = 1.0  # m/s
    MAX_PALM_ANGULAR_SPEED = 2.0  # rad/s
    # Operator targets are clipped into this box (robot frame, m) before rate limiting,
    # so a far-away target cannot drag the IK target out of reach for seconds.
    WORKSPACE_LOWER = (-0.8, -1.0, -0.10)
    WORKSPACE_UPPER = (1.2, 1.0, 1.80)

    # Task weights (placo soft tasks; the palms use position_weight / orientation_weight).
    SOLE_WEIGHT = 100.0
    SUPPORT_WEIGHT = 1e3  # CoM inside the support polygon (soft inequality)
    SUPPORT_MARGIN = 0.03  # m inside the feet's contact hull
    COM_WEIGHT = 0.01  # CoM xy over the midpoint of the soles (weak: the polygon keeps balance)
    TORSO_ROLL_YAW_WEIGHT = 0.03
    TORSO_WEIGHT = 1e-3
    HEIGHT_WEIGHT = 0.01
    POSTURE_WEIGHT = 1e-4  # legs and waist
    ARM_POSTURE_WEIGHT = 1e-4
    LATERAL_POSTURE_WEIGHT = 0.1  # hip roll/yaw, ankle roll
    DAMPING_WEIGHT = 1e-3  # step regularization ...
    DAMPING_PER_ERROR = 1.0  # ... plus this times the weighted squared palm error
    BOUND_WEIGHT = 1e3
    # Palm feedback (see the module docstring): how fast the estimated IK-to-real palm offset
    # follows the measurement, and its largest size.  The time constant is several times the
    # policy's arm response (about 0.1 s), so the lag of a moving arm barely enters the estimate.
    FEEDBACK_TIME_CONSTANT = 0.5  # s
    MAX_PALM_CORRECTION = 0.20  # m
    HEIGHT_MARGIN = 0.01  # the IK keeps the pelvis this far above the command's minimum

    def __init__(self, position_weight=1.0, orientation_weight=0.1, iterations_per_tick=3, dt=0.02):
        import placo  # imported here so the rest of the package does not need it

        if int(iterations_per_tick) < 1:
            raise ValueError("iterations_per_tick must be >= 1")
        if not dt > 0.0:
            raise ValueError("dt must be positive")
        self.position_weight = float(position_weight)
        self.orientation_weight = float(orientation_weight)
        self.iterations_per_tick = int(iterations_per_tick)
        self.dt = float(dt)
        self._workspace = (np.array(self.WORKSPACE_LOWER, dtype=float), np.array(self.WORKSPACE_UPPER, dtype=float))

        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="g1_retarget_")
        try:
            with os.fdopen(fd, "w") as handle:
                handle.write(build_urdf())
            self.robot = placo.RobotWrapper(path, placo.Flags.ignore_collisions)
            self._probe = placo.RobotWrapper(path, placo.Flags.ignore_collisions)  # forward kinematics of measured states
        finally:
            os.unlink(path)
        robot = self.robot
        self._joint_q = np.array([robot.get_joint_offset(n) for n in G1_JOINTS.names], dtype=np.int64)
        self._arm_q = self._joint_q[ARM_JOINTS]
        self._lower, self._upper = np.array(G1_JOINTS.lower), np.array(G1_JOINTS.upper)
        # Foot contact points are given in the ankle roll link; the sole frame is that link, offset.
        self._contacts_in_sole = np.array(FOOT_CONTACT_POINTS) - np.array(SITES[SOLE_FRAMES["left"]].pos)

        solver = placo.KinematicsSolver(robot)
        solver.mask_fbase(False)
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(True)
        solver.dt = self.dt / self.iterations_per_tick  # velocity limits then hold over a whole tick
        self.solver = solver

        eye = np.eye(4)
        self._sole_tasks, self._palm_tasks = {}, {}
        for side in SIDES:
            task = solver.add_frame_task(SOLE_FRAMES[side], eye)
            task.configure(f"{side}_sole", "soft", self.SOLE_WEIGHT, self.SOLE_WEIGHT)
            self._sole_tasks[side] = task
        for side in SIDES:
            task = solver.add_frame_task(PALM_FRAMES[side], eye)
            task.configure(f"{side}_palm", "soft", self.position_weight, self.orientation_weight)
            self._palm_tasks[side] = task
        self._com_task = solver.add_com_task(np.zeros(3))
        self._com_task.configure("com", "soft", self.COM_WEIGHT)
        self._com_task.mask.set_axises("xy")
        self._polygon = solver.add_com_polygon_constraint([np.zeros(2)] * 3, self.SUPPORT_MARGIN)
        self._polygon.configure("support_polygon", "soft", self.SUPPORT_WEIGHT)
        # Torso near upright: roll and yaw (about world x and z) more firmly than pitch.
        self._torso_roll_yaw = solver.add_orientation_task("torso_link", np.eye(3))
        self._torso_roll_yaw.configure("torso_roll_yaw", "soft", self.TORSO_ROLL_YAW_WEIGHT)
        self._torso_roll_yaw.mask.set_axises("xz")
        self._torso_upright = solver.add_orientation_task("torso_link", np.eye(3))
        self._torso_upright.configure("torso_upright", "soft", self.TORSO_WEIGHT)
        default = {n: float(v) for n, v in zip(G1_JOINTS.names, G1_JOINTS.default)}
        self._posture = solver.add_joints_task()
        self._posture.set_joints({G1_JOINTS.names[i]: default[G1_JOINTS.names[i]] for i in _BODY_JOINTS})
        self._posture.configure("posture", "soft", self.POSTURE_WEIGHT)
        self._arm_posture = solver.add_joints_task()
        self._arm_posture.set_joints({G1_JOINTS.names[i]: default[G1_JOINTS.names[i]] for i in ARM_JOINTS})
        self._arm_posture.configure("arm_posture", "soft", self.ARM_POSTURE_WEIGHT)
        self._lateral = solver.add_joints_task()
        self._lateral.set_joints({G1_JOINTS.names[i]: default[G1_JOINTS.names[i]] for i in _LATERAL_LEG_JOINTS})
        self._lateral.configure("leg_lateral_posture", "soft", self.LATERAL_POSTURE_WEIGHT)
        # Pelvis height pulled weakly toward the default stance (the joints posture tasks do not
        # cover the floating base); it keeps the legs from squatting further than the hands need.
        self._height_task = solver.add_position_task("pelvis", np.array([0.0, 0.0, commands.DEFAULT_HEIGHT]))
        self._height_task.mask.set_axises("z")
        self._height_task.configure("pelvis_height", "soft", self.HEIGHT_WEIGHT)
        self._damping = solver.add_regularization_task(self.DAMPING_WEIGHT)

        # Command-range bounds: pelvis height (z-only pelvis position task) and the three
        # torso angles (torso orientation tasks masked to the one rotation axis each angle moves).
        height_task = solver.add_position_task("pelvis", np.zeros(3))
        height_task.mask.set_axises("z")
        self._height_bound = _Bound("height_bound", height_task, 0.0, 0.0, self.BOUND_WEIGHT)
        self._torso_bounds = []
        for name, axis, frame in (("yaw", "z", "task"), ("roll", "x", "custom"), ("pitch", "y", "local")):
            task = solver.add_orientation_task("torso_link", np.eye(3))
            task.mask.set_axises(axis, frame)
            self._torso_bounds.append(_Bound(f"torso_{name}_bound", task, 0.0, 0.0, self.BOUND_WEIGHT))
        self._set_bounds(commands.LOWER, commands.UPPER)

        self._targets: dict[str, np.ndarray] = {}  # rate-limited operator targets
        self._aimed: dict[str, np.ndarray] = {}  # what the palm tasks track: the targets plus the feedback correction
        self._correction = np.zeros((2, 3))
        self._feet_anchor = np.eye(4)
        self.qp_failures = 0  # QP steps placo could not solve (state held) since built; each tick's in its result
        self.engage()

    def limit_to(self, lower: np.ndarray, upper: np.ndarray) -> None:
        """Keep the IK inside a controller's operational command range (21-vectors, ``commands`` layout).

        The arm fields become the arm joints' limits, the torso and height
        fields the IK's one-sided bounds.  The IK then only asks for postures
        the controller realises, which the palm feedback relies on: a palm
        offset that comes from a clipped command cannot be corrected, and
        chasing it would move the other arm.  Call it before :meth:`engage`,
        which clips the starting arm joints into the narrowed limits.
        """
        lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        if lower.shape != (commands.DIM,) or upper.shape != (commands.DIM,) or np.any(lower > upper):
            raise ValueError(f"command range must be two {commands.DIM}-vectors with lower <= upper")
        lower, upper = np.maximum(lower, commands.LOWER), np.minimum(upper, commands.UPPER)
        for joint, lo, hi in zip(ARM_JOINTS, lower[commands.ARMS], upper[commands.ARMS]):
            self.robot.set_joint_limits(G1_JOINTS.names[joint], float(lo), float(hi))
            self._lower[joint], self._upper[joint] = lo, hi
        self._set_bounds(lower, upper)

    def _set_bounds(self, lower: np.ndarray, upper: np.ndarray) -> None:
        """Height and torso bounds from a command range (the command's 0.75 m top is the 0.76 m stance clipped)."""
        self._height_bound.lo = float(lower[commands.HEIGHT]) + self.HEIGHT_MARGIN
        self._height_bound.hi = max(float(upper[commands.HEIGHT]), DEFAULT_PELVIS_HEIGHT)
        for bound, lo, hi in zip(self._torso_bounds, lower[commands.TORSO], upper[commands.TORSO]):
            bound.lo, bound.hi = float(lo), float(hi)

    # ------------------------------------------------------------------ state

    def engage(
        self, q_joints: np.ndarray | None = None, height: float | None = None, torso=(0, 0, 0)
    ) -> tuple[np.ndarray, np.ndarray]:
        """Reset the IK state to the robot's current posture and return its (left, right) palm poses.

        ``q_joints`` is the DDS joint vector (the default pose when None); the
        palm poses are 4x4 matrices in the robot frame: operator targets start
        at the robot's hands.

        The pelvis is placed at ``(0, 0, height)`` with zero heading, oriented
        so the torso has the ULC ``torso`` (yaw, roll, pitch) given the waist
        joints in ``q_joints`` (pass the command the robot is tracking, so
        the first solve continues from it).  With ``height=None`` the pelvis
        is placed so the soles are on the ground (z = 0).  The soles are then
        planted where this puts them.
        """
        if q_joints is None:
            joints = np.array(G1_JOINTS.default)
        else:
            joints = np.asarray(q_joints, dtype=np.float64).reshape(-1)
            if joints.shape != (G1_JOINTS.count,):
                raise ValueError(f"q_joints must have {G1_JOINTS.count} values in DDS order; got shape {joints.shape}")
            if not np.all(np.isfinite(joints)):
                raise ValueError("q_joints has non-finite values")
        joints = np.clip(joints, self._lower, self._upper)  # inside the IK's limits (limit_to may narrow the arms')
        torso = np.asarray(torso, dtype=np.float64).reshape(-1)
        if torso.shape != (3,) or not np.all(np.isfinite(torso)):
            raise ValueError("torso must be three finite angles (yaw, roll, pitch)")
        if height is not None and not math.isfinite(float(height)):
            raise ValueError("height must be finite")

        robot = self.robot
        q = np.array(robot.neutral_state().q, dtype=np.float64)
        q[self._joint_q] = joints
        robot.state.q = q
        robot.state.qd = np.zeros_like(np.asarray(robot.state.qd))
        robot.set_T_world_fbase(np.eye(4))
        robot.update_kinematics()

        # Pelvis orientation from the torso command and the waist joints, heading along x.
        yaw, roll, pitch = (float(a) for a in torso)
        r_torso = _rot_z(yaw) @ _rot_x(roll) @ _rot_y(pitch)
        r_pelvis = r_torso @ robot.get_T_world_frame("torso_link")[:3, :3].T
        r_pelvis = _rot_z(-_heading(r_pelvis)) @ r_pelvis
        t_pelvis = np.eye(4)
        t_pelvis[:3, :3] = r_pelvis
        robot.set_T_world_fbase(t_pelvis)
        robot.update_kinematics()
        if height is None:
            t_pelvis[2, 3] = -float(np.mean([robot.get_T_world_frame(SOLE_FRAMES[s])[2, 3] for s in SIDES]))
        else:
            t_pelvis[2, 3] = float(height)
        robot.set_T_world_fbase(t_pelvis)
        robot.update_kinematics()

        soles = {s: np.array(robot.get_T_world_frame(SOLE_FRAMES[s])) for s in SIDES}
        for side in SIDES:
            self._sole_tasks[side].T_world_frame = soles[side]
        middle = 0.5 * (soles["left"][:3, 3] + soles["right"][:3, 3])
        self._com_task.target_world = np.array([middle[0], middle[1], 0.0])
        self._set_support_polygon(soles)
        for bound in (self._height_bound, *self._torso_bounds):
            bound.deactivate()
        self._damping.configure("damping", "soft", self.DAMPING_WEIGHT)
        self._feet_anchor = _feet_frame(robot)
        self._correction = np.zeros((2, 3))

        palms = self.palm_poses()
        self._targets = {side: pose.copy() for side, pose in zip(SIDES, palms)}
        self._aimed = {side: pose.copy() for side, pose in self._targets.items()}
        for side in SIDES:
            self._palm_tasks[side].T_world_frame = self._aimed[side]
        return palms

    def _set_support_polygon(self, soles: dict[str, np.ndarray]) -> None:
        import placo

        points = [(soles[s][:3, :3] @ c + soles[s][:3, 3])[:2] for s in SIDES for c in self._contacts_in_sole]
        polygon = placo.vector_Vector2d()
        for vertex in _clockwise_hull(np.array(points)):
            polygon.append(vertex)
        # Updated in place: re-adding a constraint would change the QP's assembly order
        # (and its last bits), and the retargeter must be deterministic.
        self._polygon.polygon = polygon

    def palm_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """The IK state's (left, right) palm poses, 4x4, robot frame."""
        return tuple(np.array(self.robot.get_T_world_frame(PALM_FRAMES[s])) for s in SIDES)

    def measured_palms(self, q_joints: np.ndarray, pelvis_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The real robot's (left, right) palm poses in the robot frame, from its joints and pelvis orientation.

        ``q_joints`` is the measured DDS joint vector and ``pelvis_quat`` the pelvis
        IMU's w, x, y, z quaternion (its yaw does not matter).  The palms are placed
        relative to the feet, as the robot frame is (:data:`ROBOT_FRAME_DOC`): the
        midpoint of the soles and their mean heading now sit where the IK's soles
        were planted at engage.  No base position is needed, so this works on the
        real robot as well as in simulation.
        """
        joints = np.asarray(q_joints, dtype=np.float64).reshape(-1)
        quat = np.asarray(pelvis_quat, dtype=np.float64).reshape(-1)
        if joints.shape != (G1_JOINTS.count,) or quat.shape != (4,):
            raise ValueError(f"need {G1_JOINTS.count} joint angles and a 4-value quaternion; got {joints.shape}, {quat.shape}")
        if not (np.all(np.isfinite(joints)) and np.all(np.isfinite(quat))) or np.linalg.norm(quat) < 1e-6:
            raise ValueError("measured state has non-finite values or a zero quaternion")
        probe = self._probe
        q = np.array(probe.neutral_state().q, dtype=np.float64)
        q[self._joint_q] = np.clip(joints, G1_JOINTS.lower, G1_JOINTS.upper)  # the joints' own limits, not the IK's
        probe.state.q = q
        pelvis = np.eye(4)
        pelvis[:3, :3] = quat_to_matrix(quat / np.linalg.norm(quat))
        probe.set_T_world_fbase(pelvis)
        probe.update_kinematics()
        to_robot = self._feet_anchor @ np.linalg.inv(_feet_frame(probe))
        return tuple(to_robot @ np.array(probe.get_T_world_frame(PALM_FRAMES[s])) for s in SIDES)

    @property
    def targets(self) -> tuple[np.ndarray, np.ndarray]:
        """The rate-limited (left, right) palm targets the IK is tracking now."""
        return tuple(self._targets[s].copy() for s in SIDES)

    def joint_positions(self) -> np.ndarray:
        """The IK state's 29 joint angles, DDS order."""
        return np.array(self.robot.state.q)[self._joint_q]

    def pelvis_pose(self) -> np.ndarray:
        """The IK state's pelvis pose, 4x4, robot frame."""
        return np.array(self.robot.get_T_world_frame("pelvis"))

    # ------------------------------------------------------------------ solving

    def solve(self, left: np.ndarray, right: np.ndarray, measured: tuple[np.ndarray, np.ndarray] | None = None,
              walking: bool = False) -> RetargetResult:
        """One tick: move the IK state toward the two palm target poses (4x4, robot frame); returns ULC command fields.

        ``measured`` is the real robot's (left, right) palm poses this tick
        (:meth:`measured_palms`); with it the palm feedback updates its offsets,
        without it (no fresh robot state) they are held.  They are held too
        while the robot is commanded to ``walk``: the measured palms are placed
        relative to the feet, which then step under the robot frame, and taking
        the steps for palm offsets swung the arms (push_box: the left shoulder's
        command moved over 0.7 rad while the robot walked with its hands held up).
        """
        start = time.perf_counter()
        goals = {side: self._sanitize(side, pose) for side, pose in zip(SIDES, (left, right))}
        if measured is not None and not walking:
            self._update_correction(measured)
        max_translation = self.MAX_PALM_SPEED * self.dt
        max_rotation = self.MAX_PALM_ANGULAR_SPEED * self.dt
        for i, side in enumerate(SIDES):
            self._targets[side] = step_pose(self._targets[side], goals[side], max_translation, max_rotation)
            self._aimed[side] = self._targets[side].copy()
            self._aimed[side][:3, 3] += self._correction[i]
            self._palm_tasks[side].T_world_frame = self._aimed[side]
        failures = self.qp_failures
        for _ in range(self.iterations_per_tick):
            self._iterate()
        self.robot.update_kinematics()
        result = self._result(goals)
        result.solve_seconds = time.perf_counter() - start
        result.qp_failures = self.qp_failures - failures
        return result

    def _update_correction(self, measured: tuple[np.ndarray, np.ndarray]) -> None:
        """Filter each palm's IK-minus-real offset toward its new measurement (bounded; non-finite input ignored)."""
        blend = 1.0 - math.exp(-self.dt / self.FEEDBACK_TIME_CONSTANT)
        for i, side in enumerate(SIDES):
            real = np.asarray(measured[i], dtype=np.float64)
            if real.shape != (4, 4) or not np.all(np.isfinite(real)):
                continue
            ik_palm = self.robot.get_T_world_frame(PALM_FRAMES[side])[:3, 3]
            offset = self._correction[i] + blend * ((ik_palm - real[:3, 3]) - self._correction[i])
            size = float(np.linalg.norm(offset))
            if size > self.MAX_PALM_CORRECTION:
                offset *= self.MAX_PALM_CORRECTION / size
            self._correction[i] = offset

    def _sanitize(self, side: str, pose) -> np.ndarray:
        """A usable goal: non-finite input holds the current target; rotation projected onto SO(3), position boxed."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4):
            raise ValueError(f"{side} palm target must be a 4x4 homogeneous matrix; got shape {pose.shape}")
        if not np.all(np.isfinite(pose)):
            return self._targets[side].copy()
        goal = np.eye(4)
        goal[:3, :3] = _orthonormalize(pose[:3, :3])
        goal[:3, 3] = np.clip(pose[:3, 3], *self._workspace)
        return goal

    def _measures(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        robot = self.robot
        t_pelvis = robot.get_T_world_frame("pelvis")
        r_torso = robot.get_T_world_frame("torso_link")[:3, :3]
        return float(t_pelvis[2, 3]), torso_angles(t_pelvis[:3, :3], r_torso), t_pelvis[:3, :3], r_torso

    def _aim_torso_bound(self, i: int, angles: np.ndarray, r_pelvis: np.ndarray) -> None:
        """Point torso bound ``i`` at its edge, the other two angles as they are now."""
        bound = self._torso_bounds[i]
        clamped = angles.copy()
        clamped[i] = bound.edge
        heading = _rot_z(_heading(r_pelvis))
        yaw_frame = heading @ _rot_z(clamped[0])
        bound.task.R_world_frame = yaw_frame @ _rot_x(clamped[1]) @ _rot_y(clamped[2])
        if i == 1:  # roll turns about the yawed x axis
            bound.task.mask.R_custom_world = yaw_frame.T

    def _iterate(self) -> None:
        """One QP step (solve + integrate), with error-scaled damping and the command-range bounds."""
        robot = self.robot
        robot.update_kinematics()
        error = 0.0
        for side in SIDES:
            palm = robot.get_T_world_frame(PALM_FRAMES[side])
            target = self._aimed[side]
            error += self.position_weight * float(np.sum((palm[:3, 3] - target[:3, 3]) ** 2))
            error += self.orientation_weight * _rotation_angle(palm[:3, :3].T @ target[:3, :3]) ** 2
        self._damping.configure("damping", "soft", self.DAMPING_WEIGHT + self.DAMPING_PER_ERROR * error)

        _, angles0, r_pelvis0, _ = self._measures()
        if self._height_bound.edge is not None:
            self._height_bound.task.target_world = np.array([0.0, 0.0, self._height_bound.edge])
        for i, bound in enumerate(self._torso_bounds):
            if bound.edge is not None:
                self._aim_torso_bound(i, angles0, r_pelvis0)

        q0 = np.array(robot.state.q)
        if not self._step(q0):
            return
        z, angles, _, _ = self._measures()

        newly = False
        if self._height_bound.edge is None and self._height_bound.outside(z):
            self._height_bound.activate(z)
            self._height_bound.task.target_world = np.array([0.0, 0.0, self._height_bound.edge])
            newly = True
        for i, bound in enumerate(self._torso_bounds):
            if bound.edge is None and bound.outside(angles[i]):
                bound.activate(angles[i])
                self._aim_torso_bound(i, angles0, r_pelvis0)
                newly = True
        if newly:  # redo the step with the new bounds on
            robot.state.q = q0
            robot.update_kinematics()
            if not self._step(q0):
                return
            z, angles, _, _ = self._measures()
        if self._height_bound.edge is not None:
            self._height_bound.release_if_inside(z)
        for i, bound in enumerate(self._torso_bounds):
            if bound.edge is not None:
                bound.release_if_inside(angles[i])

    def _step(self, q0: np.ndarray) -> bool:
        """solve + integrate; a QP the solver cannot solve leaves the state at ``q0`` (counted, never raised)."""
        try:
            self.solver.solve(True)
        except RuntimeError:
            self.qp_failures += 1
            self.robot.state.q = q0
            self.robot.update_kinematics()
            return False
        self.robot.update_kinematics()
        return True

    def _result(self, goals: dict[str, np.ndarray]) -> RetargetResult:
        robot = self.robot
        height, torso, _, _ = self._measures()
        arms = np.array(robot.state.q)[self._arm_q]
        position_error = np.zeros(2)
        rotation_error = np.zeros(2)
        for i, side in enumerate(SIDES):
            palm = robot.get_T_world_frame(PALM_FRAMES[side])
            position_error[i] = np.linalg.norm(palm[:3, 3] - goals[side][:3, 3] - self._correction[i])
            rotation_error[i] = _rotation_angle(palm[:3, :3].T @ goals[side][:3, :3])
        return RetargetResult(
            arms=np.clip(arms, _ARM_LO, _ARM_HI),
            torso=np.clip(torso, _TORSO_LO, _TORSO_HI),
            height=float(np.clip(height, *_HEIGHT_RANGE)),
            position_error=position_error,
            rotation_error=rotation_error,
            solve_seconds=0.0,
            correction=self._correction.copy(),
        )


__all__ = ["ROBOT_FRAME_DOC", "RetargetResult", "Retargeter", "step_pose", "torso_angles"]
