"""Whole-body retargeting of operator palm poses to ULC command fields (placo IK).

The operator (browser or VR) moves two palm targets; ULC takes pelvis height,
torso orientation and 14 arm joint targets.  :class:`Retargeter` bridges the
two with a floating-base whole-body IK on the project's own URDF
(:func:`ulc_teleop.robots.g1.urdf.build_urdf`), solved a few QP iterations per
control tick with placo:

* both palms: frame tasks (position + orientation, configurable weights);
* both soles: strong frame tasks at their poses when engaged, so the feet stay
  planted and the legs bend to lower the pelvis;
* centre of mass: xy over the midpoint of the soles;
* torso: kept near upright with a low weight, roll and yaw held more firmly
  than pitch, so a low or far target pitches the torso (hips + waist) and
  lowers the pelvis instead of leaving the hand short;
* posture: a weak pull toward the default standing pose;
* joint limits and joint velocity limits (placo constraints), plus a soft
  bound that keeps the pelvis inside the command's height range.

The IK state is what ULC is asked to realise; from it the retargeter reads the
pelvis height above the ground, the torso yaw/roll/pitch in the ULC convention
(:func:`ulc_teleop.controller.frames.torso_yaw_roll_pitch`) and the arm joint
angles, all clamped to :data:`ulc_teleop.controller.commands.LOWER` / ``UPPER``.

Operator targets are never used raw: each tick the target handed to the IK
moves toward the operator's at most :attr:`Retargeter.MAX_PALM_SPEED` m/s and
:attr:`Retargeter.MAX_PALM_ANGULAR_SPEED` rad/s, and it is kept inside a
generous workspace box, so a jump in the input (tracking glitch, re-grab)
becomes a bounded motion.  Everything is deterministic: the same engage and the
same target sequence give the same outputs.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass

import numpy as np

from ulc_teleop.controller import commands
from ulc_teleop.controller.frames import torso_yaw_roll_pitch, yaw_of
from ulc_teleop.robots.g1.description import FOOT_CONTACT_POINTS, SITES
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS
from ulc_teleop.robots.g1.urdf import build_urdf

ROBOT_FRAME_DOC = """Palm targets and poses are 4x4 homogeneous matrices in the robot-centred frame.

The robot frame has its origin on the ground under the pelvis, x along the
pelvis heading (forward), y to the robot's left and z up; the ground is z = 0.
It is fixed when the retargeter is engaged (the feet are planted in it): when
the IK later shifts the hips back to balance a forward reach, the frame does
not follow, so a still operator target stays still relative to the feet.  The
palm frames are the URDF's ``left_palm`` / ``right_palm`` (8 cm beyond the
wrist yaw link, axes of that link: x along the hand).
"""

SIDES = ("left", "right")
_LATERAL_LEG_JOINTS = G1_JOINTS.select(lambda n: any(k in n for k in ("hip_roll", "hip_yaw", "ankle_roll")))
PALM_FRAMES = {"left": "left_palm", "right": "right_palm"}
SOLE_FRAMES = {"left": "left_ankle_sole_ref", "right": "right_ankle_sole_ref"}

_HEIGHT_LO, _HEIGHT_HI = float(commands.LOWER[commands.HEIGHT]), float(commands.UPPER[commands.HEIGHT])
_TORSO_LO, _TORSO_HI = np.array(commands.LOWER[commands.TORSO]), np.array(commands.UPPER[commands.TORSO])
_ARM_LO, _ARM_HI = np.array(commands.LOWER[commands.ARMS]), np.array(commands.UPPER[commands.ARMS])


@dataclass
class RetargetResult:
    """ULC command fields for one tick, plus how well the IK reached the targets."""

    arms: np.ndarray  # (14,) arm joint targets, DDS order (== commands.ARM_FIELDS order)
    torso: np.ndarray  # (3,) torso yaw, roll, pitch (ULC convention, frames.torso_yaw_roll_pitch)
    height: float  # pelvis height above the ground
    position_error: np.ndarray  # (2,) m, left/right palm distance to target after solving
    rotation_error: np.ndarray  # (2,) rad
    solve_seconds: float

    def apply_to(self, command: np.ndarray) -> np.ndarray:
        """Copy of a 21-vector ULC command with height, torso and arms replaced, clamped to commands.LOWER/UPPER.

        The velocity fields (vx, vy, wz) are copied unchanged.
        """
        out = np.array(command, dtype=np.float64, copy=True)
        if out.shape != (commands.DIM,):
            raise commands.InvalidCommand(f"ULC command must have {commands.DIM} values; got shape {out.shape}")
        out[commands.HEIGHT] = np.clip(self.height, _HEIGHT_LO, _HEIGHT_HI)
        out[commands.TORSO] = np.clip(self.torso, _TORSO_LO, _TORSO_HI)
        out[commands.ARMS] = np.clip(self.arms, _ARM_LO, _ARM_HI)
        return out


# ----------------------------------------------------------------------------- pose helpers


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrix to a (w, x, y, z) quaternion (Shepperd's method)."""
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def _rotation_angle(r: np.ndarray) -> float:
    """Angle of a rotation matrix, in [0, pi]."""
    return float(np.arccos(np.clip((np.trace(r) - 1.0) * 0.5, -1.0, 1.0)))


def _log_so3(r: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of a rotation matrix."""
    angle = _rotation_angle(r)
    if angle < 1e-9:
        return np.zeros(3)
    if angle > np.pi - 1e-6:
        # Near pi: axis from the symmetric part (sign is irrelevant at exactly pi).
        b = (r + np.eye(3)) * 0.5
        axis = np.sqrt(np.clip(np.diag(b), 0.0, None))
        k = int(np.argmax(axis))
        axis = b[:, k] / np.sqrt(max(b[k, k], 1e-12))
        return axis / np.linalg.norm(axis) * angle
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return w * (angle / (2.0 * np.sin(angle)))


def _exp_so3(w: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * (kx @ kx)


def _orthonormalize(r: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (operator input may be slightly off SO(3))."""
    u, _, vt = np.linalg.svd(r)
    m = u @ vt
    if np.linalg.det(m) < 0.0:
        u[:, -1] = -u[:, -1]
        m = u @ vt
    return m


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Clockwise convex hull of 2D points (monotone chain); placo's CoM polygon wants clockwise."""
    pts = sorted(map(tuple, np.round(points, 12)))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])[::-1]


def _as_pose(pose, name: str) -> np.ndarray:
    array = np.asarray(pose, dtype=np.float64)
    if array.shape != (4, 4):
        raise ValueError(f"{name} palm target must be a 4x4 homogeneous matrix; got shape {array.shape}")
    return array


def step_pose(current: np.ndarray, target: np.ndarray, max_translation: float, max_rotation: float) -> np.ndarray:
    """Move ``current`` toward ``target`` by at most ``max_translation`` (m) and ``max_rotation`` (rad)."""
    out = np.eye(4)
    delta = target[:3, 3] - current[:3, 3]
    distance = float(np.linalg.norm(delta))
    if distance > max_translation:
        delta *= max_translation / distance
    out[:3, 3] = current[:3, 3] + delta
    w = _log_so3(current[:3, :3].T @ target[:3, :3])
    angle = float(np.linalg.norm(w))
    if angle > max_rotation:
        w *= max_rotation / angle
    out[:3, :3] = _orthonormalize(current[:3, :3] @ _exp_so3(w))
    return out


# ----------------------------------------------------------------------------- the retargeter


class Retargeter:
    """Floating-base whole-body IK from two palm targets to ULC height, torso and arm fields.

    Poses are in the robot frame, see :data:`ROBOT_FRAME_DOC`.  Call
    :meth:`engage` when the operator takes control (targets start at the robot's
    hands), then :meth:`solve` once per control tick.
    """

    # Operator target rate limit (per second; applied per tick at ``dt``).
    MAX_PALM_SPEED = 1.0  # m/s
    MAX_PALM_ANGULAR_SPEED = 2.0  # rad/s
    # Operator targets are clipped into this box (robot frame, m) before rate limiting,
    # so a far-away target cannot drag the IK target out of reach for seconds.
    WORKSPACE_LOWER = np.array([-0.8, -1.0, -0.10])
    WORKSPACE_UPPER = np.array([1.2, 1.0, 1.80])

    # Task weights (placo soft tasks).
    SOLE_WEIGHT = 100.0
    COM_WEIGHT = 0.1
    SUPPORT_WEIGHT = 1e3
    SUPPORT_PRIORITY = "soft"
    SUPPORT_MARGIN = 0.03
    TORSO_ROLL_YAW_WEIGHT = 0.05
    TORSO_WEIGHT = 0.005
    POSTURE_WEIGHT = 1e-3
    LATERAL_POSTURE_WEIGHT = 0.1
    DAMPING_WEIGHT = 1e-3
    HEIGHT_BOUND_WEIGHT = 100.0
    # The IK keeps the pelvis this far inside the command's height range.
    HEIGHT_MARGIN = 0.01

    def __init__(self, position_weight=1.0, orientation_weight=0.1, iterations_per_tick=3, dt=0.02):
        import placo  # imported here so the rest of the package does not need it

        if iterations_per_tick < 1:
            raise ValueError("iterations_per_tick must be >= 1")
        if dt <= 0.0:
            raise ValueError("dt must be positive")
        self.position_weight = float(position_weight)
        self.orientation_weight = float(orientation_weight)
        self.iterations_per_tick = int(iterations_per_tick)
        self.dt = float(dt)

        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="g1_retarget_")
        try:
            with os.fdopen(fd, "w") as handle:
                handle.write(build_urdf())
            self.robot = placo.RobotWrapper(path, placo.Flags.ignore_collisions)
        finally:
            os.unlink(path)

        robot = self.robot
        self._joint_q = np.array([robot.get_joint_offset(n) for n in G1_JOINTS.names], dtype=np.int64)
        self._arm_q = self._joint_q[ARM_JOINTS]
        self._lower = np.array(G1_JOINTS.lower)
        self._upper = np.array(G1_JOINTS.upper)

        solver = placo.KinematicsSolver(robot)
        solver.mask_fbase(False)
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(True)
        # Velocity limits hold over a whole tick: each of the iterations gets its share of dt.
        solver.dt = self.dt / self.iterations_per_tick
        self.solver = solver

        eye = np.eye(4)
        self._sole_tasks = {}
        for side in SIDES:
            task = solver.add_frame_task(SOLE_FRAMES[side], eye)
            task.configure(f"{side}_sole", "soft", self.SOLE_WEIGHT, self.SOLE_WEIGHT)
            self._sole_tasks[side] = task
        self._palm_tasks = {}
        for side in SIDES:
            task = solver.add_frame_task(PALM_FRAMES[side], eye)
            task.configure(f"{side}_palm", "soft", self.position_weight, self.orientation_weight)
            self._palm_tasks[side] = task
        self._com_task = solver.add_com_task(np.zeros(3))
        self._com_task.configure("com", "soft", self.COM_WEIGHT)
        self._com_task.mask.set_axises("xy")
        # Torso near upright: roll and yaw (world x, z) more firmly than pitch.
        self._torso_roll_yaw = solver.add_orientation_task("torso_link", np.eye(3))
        self._torso_roll_yaw.configure("torso_roll_yaw", "soft", self.TORSO_ROLL_YAW_WEIGHT)
        self._torso_roll_yaw.mask.set_axises("xz")
        self._torso_task = solver.add_orientation_task("torso_link", np.eye(3))
        self._torso_task.configure("torso", "soft", self.TORSO_WEIGHT)
        self._posture = solver.add_joints_task()
        self._posture.set_joints({n: float(v) for n, v in zip(G1_JOINTS.names, G1_JOINTS.default)})
        self._posture.configure("posture", "soft", self.POSTURE_WEIGHT)
        # Hip roll/yaw and ankle roll held near default more firmly: a symmetric reach
        # should bend the legs, not splay or twist them.
        self._lateral = solver.add_joints_task()
        self._lateral.set_joints({G1_JOINTS.names[i]: float(G1_JOINTS.default[i]) for i in _LATERAL_LEG_JOINTS})
        self._lateral.configure("leg_lateral_posture", "soft", self.LATERAL_POSTURE_WEIGHT)
        # Damping on each step (Levenberg-Marquardt style): without it the QP steps
        # oscillate from tick to tick at the workspace boundary (joints at their limits).
        self._damping = solver.add_regularization_task(self.DAMPING_WEIGHT)
        # Pelvis height bound: a z-only position task, switched on only while outside the range.
        self._height_task = solver.add_position_task("pelvis", np.zeros(3))
        self._height_task.mask.set_axises("z")
        self._height_bound: float | None = None
        self._set_height_bound(None)

        self._polygon = None
        sole_in_ankle = np.eye(4)
        sole_in_ankle[:3, 3] = SITES[SOLE_FRAMES["left"]].pos
        self._sole_in_ankle_inv = np.linalg.inv(sole_in_ankle)
        self._targets: dict[str, np.ndarray] = {}
        self.engage()

    # ------------------------------------------------------------------ state

    def engage(self, q_joints: np.ndarray | None = None, height: float | None = None, torso=(0, 0, 0)) -> tuple[np.ndarray, np.ndarray]:
        """Reset the IK state to the robot's current posture (DDS joint vector; default pose when None) and return the current (left, right) palm poses as 4x4 matrices in the robot frame: operator targets start at the robot's hands.

        The pelvis is placed at ``(0, 0, height)`` with zero heading and the
        orientation that gives the torso the ULC ``torso`` (yaw, roll, pitch)
        for the waist joints in ``q_joints``; with ``height=None`` it is placed
        so the soles are on the ground (z = 0).  The soles are then planted at
        the poses this gives them.
        """
        if q_joints is None:
            joints = np.array(G1_JOINTS.default)
        else:
            joints = np.asarray(q_joints, dtype=np.float64).reshape(-1)
            if joints.shape != (G1_JOINTS.count,):
                raise ValueError(f"q_joints must have {G1_JOINTS.count} values in DDS order; got shape {joints.shape}")
            if not np.all(np.isfinite(joints)):
                raise ValueError("q_joints has non-finite values")
            joints = np.clip(joints, self._lower, self._upper)
        torso = np.asarray(torso, dtype=np.float64).reshape(-1)
        if torso.shape != (3,) or not np.all(np.isfinite(torso)):
            raise ValueError("torso must be three finite angles (yaw, roll, pitch)")
        if height is not None and not np.isfinite(height):
            raise ValueError("height must be finite")

        robot = self.robot
        q = np.array(robot.neutral_state().q, dtype=np.float64)
        q[self._joint_q] = joints
        robot.state.q = q
        robot.state.qd = np.zeros_like(robot.state.qd)
        robot.set_T_world_fbase(np.eye(4))
        robot.update_kinematics()

        # Pelvis orientation from the torso command and the waist joints, heading along x.
        yaw, roll, pitch = torso
        r_world_torso = _rot_z(yaw) @ _rot_x(roll) @ _rot_y(pitch)
        r_pelvis_torso = robot.get_T_world_frame("torso_link")[:3, :3]
        r_pelvis = r_world_torso @ r_pelvis_torso.T
        r_pelvis = _rot_z(-float(yaw_of(_matrix_to_quat(r_pelvis)))) @ r_pelvis
        t_pelvis = np.eye(4)
        t_pelvis[:3, :3] = r_pelvis
        robot.set_T_world_fbase(t_pelvis)
        robot.update_kinematics()
        if height is None:
            sole_z = np.mean([robot.get_T_world_frame(SOLE_FRAMES[s])[2, 3] for s in SIDES])
            t_pelvis[2, 3] = -sole_z
        else:
            t_pelvis[2, 3] = float(height)
        robot.set_T_world_fbase(t_pelvis)
        robot.update_kinematics()

        soles = {s: robot.get_T_world_frame(SOLE_FRAMES[s]) for s in SIDES}
        for side in SIDES:
            self._sole_tasks[side].T_world_frame = soles[side]
        middle = 0.5 * (soles["left"][:3, 3] + soles["right"][:3, 3])
        self._com_task.target_world = np.array([middle[0], middle[1], 0.0])
        if self.SUPPORT_WEIGHT > 0.0:
            self._set_support_polygon(soles)
        self._set_height_bound(None)

        palms = self.palm_poses()
        self._targets = {side: pose.copy() for side, pose in zip(SIDES, palms)}
        for side in SIDES:
            self._palm_tasks[side].T_world_frame = self._targets[side]
        return palms

    def _set_support_polygon(self, soles: dict[str, np.ndarray]) -> None:
        """CoM constraint: inside the convex hull of both feet's contact points (with a margin)."""
        points = []
        for side in SIDES:
            # Contact points are given in the ankle roll link; the sole frame is that link offset.
            t_ankle = soles[side] @ self._sole_in_ankle_inv
            for point in FOOT_CONTACT_POINTS:
                points.append((t_ankle @ np.array([*point, 1.0]))[:2])
        hull = _convex_hull(np.array(points))
        if self._polygon is not None:
            self.solver.remove_constraint(self._polygon)
        self._polygon = self.solver.add_com_polygon_constraint([np.array(p) for p in hull], self.SUPPORT_MARGIN)
        self._polygon.configure("support_polygon", self.SUPPORT_PRIORITY, self.SUPPORT_WEIGHT)

    def palm_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """The IK state's (left, right) palm poses, 4x4, robot frame."""
        return tuple(np.array(self.robot.get_T_world_frame(PALM_FRAMES[s])) for s in SIDES)

    @property
    def targets(self) -> tuple[np.ndarray, np.ndarray]:
        """The rate-limited (left, right) palm targets the IK is tracking now."""
        return tuple(self._targets[s].copy() for s in SIDES)

    def joint_positions(self) -> np.ndarray:
        """The IK state's 29 joint angles, DDS order."""
        return np.array(self.robot.state.q)[self._joint_q]

    # ------------------------------------------------------------------ solving

    def solve(self, left: np.ndarray, right: np.ndarray) -> RetargetResult:
        """One tick: move the IK state toward the two palm target poses (4x4, robot frame); returns ULC command fields."""
        start = time.perf_counter()
        goals = {}
        for side, pose in zip(SIDES, (left, right)):
            goals[side] = self._sanitize(side, _as_pose(pose, side))
        max_translation = self.MAX_PALM_SPEED * self.dt
        max_rotation = self.MAX_PALM_ANGULAR_SPEED * self.dt
        for side in SIDES:
            self._targets[side] = step_pose(self._targets[side], goals[side], max_translation, max_rotation)
            self._palm_tasks[side].T_world_frame = self._targets[side]

        robot, solver = self.robot, self.solver
        for _ in range(self.iterations_per_tick):
            self._iterate()
        robot.update_kinematics()

        result = self._result(goals)
        result.solve_seconds = time.perf_counter() - start
        return result

    def _sanitize(self, side: str, pose: np.ndarray) -> np.ndarray:
        """A usable goal pose: non-finite input holds the current target, the rest is projected and boxed."""
        if not np.all(np.isfinite(pose)):
            return self._targets[side].copy()
        goal = np.eye(4)
        goal[:3, :3] = _orthonormalize(pose[:3, :3])
        goal[:3, 3] = np.clip(pose[:3, 3], self.WORKSPACE_LOWER, self.WORKSPACE_UPPER)
        return goal

    def _iterate(self) -> None:
        """One QP step, with the pelvis-height bound handled as a one-sided (active-set) constraint.

        The bound is a strong z-only pelvis position task at the range's edge.
        It is switched on when a step would leave the range (that step is then
        redone with it), and switched off once the other tasks pull back inside:
        with the bound on, a solution that ends strictly inside the range means
        the remaining tasks want to go there.
        """
        robot, solver = self.robot, self.solver
        lo, hi = _HEIGHT_LO + self.HEIGHT_MARGIN, _HEIGHT_HI
        robot.update_kinematics()
        q0 = np.array(robot.state.q)
        solver.solve(True)
        z = float(robot.state.q[2])
        if self._height_bound is None:
            if lo <= z <= hi:
                return
            robot.state.q = q0
            robot.update_kinematics()
            self._set_height_bound(lo if z < lo else hi)
            solver.solve(True)
        elif (self._height_bound == lo and z > lo) or (self._height_bound == hi and z < hi):
            self._set_height_bound(None)

    def _set_height_bound(self, bound: float | None) -> None:
        if bound is None:
            self._height_task.configure("height_bound", "soft", 0.0)
        else:
            self._height_task.target_world = np.array([0.0, 0.0, bound])
            self._height_task.configure("height_bound", "soft", self.HEIGHT_BOUND_WEIGHT)
        self._height_bound = bound

    def _result(self, goals: dict[str, np.ndarray]) -> RetargetResult:
        robot = self.robot
        t_pelvis = robot.get_T_world_frame("pelvis")
        t_torso = robot.get_T_world_frame("torso_link")
        torso = torso_yaw_roll_pitch(_matrix_to_quat(t_pelvis[:3, :3]), _matrix_to_quat(t_torso[:3, :3]))
        arms = np.array(robot.state.q)[self._arm_q]
        position_error = np.zeros(2)
        rotation_error = np.zeros(2)
        for i, side in enumerate(SIDES):
            palm = robot.get_T_world_frame(PALM_FRAMES[side])
            position_error[i] = np.linalg.norm(palm[:3, 3] - goals[side][:3, 3])
            rotation_error[i] = _rotation_angle(palm[:3, :3].T @ goals[side][:3, :3])
        return RetargetResult(
            arms=np.clip(arms, _ARM_LO, _ARM_HI),
            torso=np.clip(torso, _TORSO_LO, _TORSO_HI),
            height=float(np.clip(t_pelvis[2, 3], _HEIGHT_LO, _HEIGHT_HI)),
            position_error=position_error,
            rotation_error=rotation_error,
            solve_seconds=0.0,
        )


__all__ = ["ROBOT_FRAME_DOC", "RetargetResult", "Retargeter", "step_pose"]
