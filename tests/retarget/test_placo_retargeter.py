"""Whole-body palm retargeting (placo IK) to ULC height, torso and arm fields."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("placo")

from ulc_teleop.controller import commands  # noqa: E402
from ulc_teleop.controller.frames import torso_yaw_roll_pitch  # noqa: E402
from ulc_teleop.retarget import ROBOT_FRAME_DOC, Retargeter, RetargetResult, step_pose, torso_angles  # noqa: E402
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS  # noqa: E402
from ulc_teleop.robots.g1.urdf import build_urdf  # noqa: E402

DT = 0.02


@pytest.fixture(scope="module")
def retargeter() -> Retargeter:
    return Retargeter()


def _random_rotation(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0.0, max_angle)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * k @ k


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0)))


def _within_command_ranges(result: RetargetResult) -> None:
    lo, hi = commands.LOWER, commands.UPPER
    assert lo[commands.HEIGHT] <= result.height <= hi[commands.HEIGHT]
    assert np.all(result.torso >= lo[commands.TORSO]) and np.all(result.torso <= hi[commands.TORSO])
    assert np.all(result.arms >= lo[commands.ARMS]) and np.all(result.arms <= hi[commands.ARMS])
    command = result.apply_to(commands.default_command())
    assert np.all(command >= lo) and np.all(command <= hi)
    assert np.all(np.isfinite(command))


def test_robot_frame_is_documented():
    assert "ground under the pelvis" in ROBOT_FRAME_DOC and "heading" in ROBOT_FRAME_DOC


def test_engage_returns_forward_kinematics_of_the_default_pose(retargeter, tmp_path):
    import pinocchio as pin

    path = tmp_path / "g1.urdf"
    path.write_text(build_urdf())
    model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    data = model.createData()
    q = pin.neutral(model)
    for name, value in zip(G1_JOINTS.names, G1_JOINTS.default):
        q[model.joints[model.getJointId(name)].idx_q] = value

    def fk(frame: str) -> np.ndarray:
        pin.framesForwardKinematics(model, data, q)
        return data.oMf[model.getFrameId(frame)].homogeneous

    # Default pose, upright torso: pelvis level, soles on the ground (z = 0).
    q[2] = -0.5 * (fk("left_ankle_sole_ref")[2, 3] + fk("right_ankle_sole_ref")[2, 3])
    left, right = retargeter.engage()
    np.testing.assert_allclose(left, fk("left_palm"), atol=1e-9)
    np.testing.assert_allclose(right, fk("right_palm"), atol=1e-9)
    for pose, expected in zip(retargeter.palm_poses(), (left, right)):
        np.testing.assert_allclose(pose, expected, atol=1e-12)
    assert abs(fk("left_ankle_sole_ref")[2, 3]) < 1e-9
    assert left[1, 3] > 0.1 and right[1, 3] < -0.1 and left[0, 3] > 0.0  # robot frame: x forward, y left
    np.testing.assert_allclose(retargeter.pelvis_pose()[:3, 3], [0.0, 0.0, q[2]], atol=1e-12)

    # Holding the hands where they are keeps the command at the default standing posture.
    for _ in range(10):
        result = retargeter.solve(left, right)
    assert result.height == pytest.approx(commands.DEFAULT_HEIGHT, abs=0.01)
    np.testing.assert_allclose(result.torso, 0.0, atol=0.03)
    np.testing.assert_allclose(result.arms, G1_JOINTS.default[ARM_JOINTS], atol=0.05)
    assert result.position_error.max() < 0.005


def test_engage_continues_from_the_given_posture(retargeter):
    # A crouched, bent-forward posture: where the IK puts the robot for low hands.
    left, right = retargeter.engage()
    for pose in (left, right):
        pose[:3, 3] += (0.15, 0.0, -0.35)
    for _ in range(60):
        retargeter.solve(left, right)
    q = retargeter.joint_positions()
    pelvis = retargeter.pelvis_pose()
    height, torso = retargeter._measures()[:2]
    assert height < 0.6 and torso[2] > 0.3

    other = Retargeter()
    palms = other.engage(q, height=height, torso=torso)
    np.testing.assert_allclose(other.pelvis_pose()[:3, :3], pelvis[:3, :3], atol=1e-5)  # up to a tiny heading
    offset = np.r_[pelvis[:2, 3], 0.0]  # the new robot frame is centred under the pelvis
    for pose, before in zip(palms, retargeter.palm_poses()):
        np.testing.assert_allclose(pose[:3, 3] + offset, before[:3, 3], atol=1e-5)
    for side in ("left", "right"):  # the soles are where they were: on the ground
        assert abs(other.robot.get_T_world_frame(f"{side}_ankle_sole_ref")[2, 3]) < 0.005
    result = other.solve(*palms)  # the first tick continues from the posture
    assert result.height == pytest.approx(height, abs=0.01)
    np.testing.assert_allclose(result.torso, torso, atol=0.03)
    np.testing.assert_allclose(result.arms, q[ARM_JOINTS], atol=0.05)

    with pytest.raises(ValueError):
        retargeter.engage(np.zeros(5))
    with pytest.raises(ValueError):
        retargeter.engage(np.full(G1_JOINTS.count, np.nan))


def test_torso_angles_match_the_ulc_convention():
    rng = np.random.default_rng(3)
    for _ in range(20):
        r_pelvis, r_torso = _random_rotation(rng, np.pi), _random_rotation(rng, np.pi)
        quats = [np.roll(Rotation.from_matrix(r).as_quat(), 1) for r in (r_pelvis, r_torso)]  # (w, x, y, z)
        np.testing.assert_allclose(torso_angles(r_pelvis, r_torso), torso_yaw_roll_pitch(*quats), atol=1e-6)


def test_reachable_targets_are_reached(retargeter):
    rng = np.random.default_rng(0)
    home = retargeter.engage()
    for _ in range(30):
        retargeter.engage()
        targets = []
        for pose in home:
            target = pose.copy()
            target[:3, 3] += rng.uniform(-0.15, 0.15, 3)
            target[:3, :3] = _random_rotation(rng, np.deg2rad(20.0)) @ pose[:3, :3]
            targets.append(target)
        for _ in range(60):
            result = retargeter.solve(*targets)
            if result.position_error.max() < 0.005 and result.rotation_error.max() < np.deg2rad(1.0):
                break
        assert result.position_error.max() < 0.01, result.position_error
        assert result.rotation_error.max() < np.deg2rad(3.0), result.rotation_error
        for pose, target in zip(retargeter.palm_poses(), targets):  # reported errors are the real ones
            assert np.linalg.norm(pose[:3, 3] - target[:3, 3]) < 0.01
            assert _angle(pose[:3, :3], target[:3, :3]) < np.deg2rad(3.0)
        _within_command_ranges(result)


def test_floor_target_lowers_the_pelvis_and_pitches_the_torso(retargeter):
    left, right = retargeter.engage()
    targets = []
    for pose, y in ((left, 0.12), (right, -0.12)):
        target = pose.copy()
        target[:3, 3] = (0.35, y, 0.0)  # on the floor, 35 cm in front
        targets.append(target)
    for _ in range(150):
        result = retargeter.solve(*targets)
    assert result.position_error.max() < 0.01, result.position_error
    assert result.rotation_error.max() < np.deg2rad(3.0)
    assert result.height < commands.DEFAULT_HEIGHT - 0.2
    assert result.torso[2] > 0.5
    _within_command_ranges(result)
    # The feet stayed planted.
    for side in ("left", "right"):
        sole = retargeter.robot.get_T_world_frame(f"{side}_ankle_sole_ref")
        np.testing.assert_allclose(sole, retargeter._sole_tasks[side].T_world_frame, atol=5e-3)


def test_outputs_stay_in_command_ranges_for_random_and_extreme_targets(retargeter):
    rng = np.random.default_rng(1)
    retargeter.engage()

    def pose(position, rotation=None):
        out = np.eye(4)
        out[:3, :3] = np.eye(3) if rotation is None else rotation
        out[:3, 3] = position
        return out

    extremes = [
        (pose([1.5, 0.2, 0.9]), pose([1.5, -0.2, 0.9])),  # far in front
        (pose([0.3, 0.2, -0.5]), pose([0.3, -0.2, -0.5])),  # below the floor
        (pose([0.1, 0.2, 2.0]), pose([0.1, -0.2, 2.0])),  # overhead
        (pose([-1.0, 0.3, 0.8]), pose([-1.0, -0.3, 0.8])),  # behind
        (pose([0.3, -0.5, 0.8]), pose([0.3, 0.5, 0.8])),  # crossed
        (pose([1e6, -1e6, 1e6]), pose([-1e6, 1e6, -1e6])),  # absurd
        (pose([np.nan, 0.0, 0.0]), pose([np.inf, 0.0, 0.0])),  # non-finite: held
        (pose([0.3, 0.2, 0.8], rng.normal(size=(3, 3))), pose([0.3, -0.2, 0.8], 3.0 * np.eye(3))),  # not rotations
    ]
    for left, right in extremes:
        for _ in range(25):
            _within_command_ranges(retargeter.solve(left, right))
    for _ in range(100):
        left = pose(rng.uniform([-1.0, -1.0, -0.5], [1.5, 1.0, 2.0]), _random_rotation(rng, np.pi))
        right = pose(rng.uniform([-1.0, -1.0, -0.5], [1.5, 1.0, 2.0]), _random_rotation(rng, np.pi))
        _within_command_ranges(retargeter.solve(left, right))
    with pytest.raises(ValueError):
        retargeter.solve(np.eye(3), np.eye(4))


def _run(retargeter: Retargeter, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    left, right = retargeter.engage()
    rows = []
    for _ in range(40):
        left = left.copy()
        right = right.copy()
        left[:3, 3] += rng.normal(scale=0.05, size=3)
        right[:3, 3] += rng.normal(scale=0.05, size=3)
        result = retargeter.solve(left, right)
        rows.append(np.r_[result.height, result.torso, result.arms, result.position_error, result.rotation_error])
    return np.array(rows)


def test_deterministic(retargeter):
    first = _run(retargeter, seed=7)
    np.testing.assert_array_equal(first, _run(retargeter, seed=7))  # same instance, re-engaged: bit for bit
    # A fresh instance: placo orders its tasks by address, so the QP is summed in another
    # order and the last bits may differ.
    np.testing.assert_allclose(first, _run(Retargeter(), seed=7), rtol=0.0, atol=1e-9)


def test_target_jumps_are_rate_limited(retargeter):
    max_step = Retargeter.MAX_PALM_SPEED * DT
    max_turn = Retargeter.MAX_PALM_ANGULAR_SPEED * DT
    for jump in ((0.3, 0.0, -0.3), (0.0, 0.4, 0.4), (5.0, 5.0, 5.0)):
        left, right = retargeter.engage()
        goal = left.copy()
        goal[:3, 3] += jump
        goal[:3, :3] = _random_rotation(np.random.default_rng(2), np.pi) @ left[:3, :3]
        previous_palm, previous_target = retargeter.palm_poses()[0], retargeter.targets[0]
        for _ in range(50):
            retargeter.solve(goal, right)
            palm, target = retargeter.palm_poses()[0], retargeter.targets[0]
            assert np.linalg.norm(target[:3, 3] - previous_target[:3, 3]) <= max_step + 1e-9
            assert _angle(target[:3, :3], previous_target[:3, :3]) <= max_turn + 1e-6
            assert np.linalg.norm(palm[:3, 3] - previous_palm[:3, 3]) <= 1.1 * max_step + 1e-3
            assert _angle(palm[:3, :3], previous_palm[:3, :3]) <= 1.25 * max_turn
            previous_palm, previous_target = palm, target
        # The still hand is not disturbed by the other one's jump.
        assert np.linalg.norm(retargeter.palm_poses()[1][:3, 3] - right[:3, 3]) < 0.03


def test_step_pose():
    current, target = np.eye(4), np.eye(4)
    target[:3, 3] = (0.3, 0.4, 0.0)
    target[:3, :3] = _random_rotation(np.random.default_rng(4), np.pi)
    moved = step_pose(current, target, 0.1, 0.2)
    np.testing.assert_allclose(moved[:3, 3], (0.06, 0.08, 0.0), atol=1e-12)
    assert _angle(moved[:3, :3], current[:3, :3]) == pytest.approx(0.2, abs=1e-9)
    np.testing.assert_allclose(step_pose(current, target, 1.0, 4.0), target, atol=1e-9)


def test_apply_to_replaces_only_height_torso_and_arms():
    result = RetargetResult(
        arms=np.full(14, 10.0),
        torso=np.array([0.1, -5.0, 5.0]),
        height=0.1,
        position_error=np.zeros(2),
        rotation_error=np.zeros(2),
        solve_seconds=0.0,
    )
    command = commands.default_command()
    command[commands.VELOCITY] = (0.3, -0.2, 0.7)
    out = result.apply_to(command)
    assert out is not command
    np.testing.assert_array_equal(out[commands.VELOCITY], (0.3, -0.2, 0.7))
    np.testing.assert_array_equal(command, np.r_[0.3, -0.2, 0.7, commands.DEFAULT[3:]])  # input untouched
    assert out[commands.HEIGHT] == commands.LOWER[commands.HEIGHT]
    np.testing.assert_allclose(out[commands.TORSO], (0.1, commands.LOWER[5], commands.UPPER[6]))
    np.testing.assert_array_equal(out[commands.ARMS], commands.UPPER[commands.ARMS])
    with pytest.raises(commands.InvalidCommand):
        result.apply_to(np.zeros(7))


def _pelvis_quat(retargeter: Retargeter, yaw: float = 0.0) -> np.ndarray:
    """The IK pelvis orientation as an IMU would report it (w, x, y, z), turned by ``yaw`` about world z."""
    rotation = Rotation.from_euler("z", yaw) * Rotation.from_matrix(retargeter.pelvis_pose()[:3, :3])
    return np.roll(rotation.as_quat(), 1)


def test_measured_palms_of_the_ik_state_are_its_palms_whatever_the_heading(retargeter):
    left, right = retargeter.engage()
    left[:3, 3] += (0.12, 0.05, -0.2)  # a posture with bent legs, a pitched torso and a moved arm
    for _ in range(40):
        retargeter.solve(left, right)
    q = retargeter.joint_positions()
    for yaw in (0.0, 1.3, -2.5):  # the IMU's yaw is arbitrary: the palms are placed relative to the feet
        for measured, ik in zip(retargeter.measured_palms(q, _pelvis_quat(retargeter, yaw)), retargeter.palm_poses()):
            np.testing.assert_allclose(measured, ik, atol=1e-4)  # the soft sole tasks let the soles creep by microns
    with pytest.raises(ValueError):
        retargeter.measured_palms(np.zeros(3), _pelvis_quat(retargeter))
    with pytest.raises(ValueError):
        retargeter.measured_palms(q, np.array([np.nan, 0.0, 0.0, 0.0]))


def _track_with_imperfect_robot(retargeter: Retargeter, feedback: bool, ticks: int = 150) -> tuple[float, RetargetResult]:
    """The IK drives a "robot" that realises its posture off: knees 0.12 rad more bent, waist yaw 70 %, a 2-tick lag.

    Returns the robot's final palm distance to the (left) target, and the last result.
    """
    knees = [G1_JOINTS.index[f"{s}_knee_joint"] for s in ("left", "right")]
    waist_yaw = G1_JOINTS.index["waist_yaw_joint"]
    left, right = retargeter.engage()
    left[:3, 3] += (0.10, 0.0, 0.08)
    pending: list[tuple[np.ndarray, np.ndarray]] = []
    measured = None
    for _ in range(ticks):
        result = retargeter.solve(left, right, measured=measured if feedback else None)
        real = retargeter.joint_positions()
        real[knees] += 0.12
        real[waist_yaw] *= 0.7
        pending.append((real, _pelvis_quat(retargeter)))
        measured = retargeter.measured_palms(*pending.pop(0)) if len(pending) > 2 else None
    return float(np.linalg.norm(retargeter.measured_palms(*pending[-1])[0][:3, 3] - left[:3, 3])), result


def test_palm_feedback_brings_the_real_palm_onto_the_target(retargeter):
    open_loop, _ = _track_with_imperfect_robot(retargeter, feedback=False)
    closed_loop, result = _track_with_imperfect_robot(retargeter, feedback=True)
    assert open_loop > 0.03, f"the imperfect robot should miss without feedback (missed by {open_loop:.3f} m)"
    assert closed_loop < 0.005, f"with feedback the real palm ends {closed_loop:.3f} m from the target"
    assert np.linalg.norm(result.correction[0]) > 0.03  # the IK aims past the target by the robot's offset
    assert result.position_error.max() < 0.01  # ... and reaches what it aims at
    retargeter.engage()
    result = retargeter.solve(*retargeter.targets)
    np.testing.assert_array_equal(result.correction, np.zeros((2, 3)))  # engage starts with no correction


def test_palm_feedback_holds_its_offsets_while_the_robot_walks(retargeter):
    left, right = retargeter.engage()
    off = left.copy()
    off[:3, 3] += (0.0, 0.0, -0.05)  # the real left palm sags 5 cm
    for _ in range(50):  # walking: the feet step under the frame the measurement is placed in
        result = retargeter.solve(left, right, measured=(off, right), walking=True)
    np.testing.assert_array_equal(result.correction, np.zeros((2, 3)))
    for _ in range(50):  # standing again: the sag is learnt
        result = retargeter.solve(left, right, measured=(off, right))
    assert result.correction[0, 2] > 0.03
    held = result.correction.copy()
    result = retargeter.solve(left, right, measured=(left, right), walking=True)
    np.testing.assert_array_equal(result.correction, held)


def test_palm_feedback_is_bounded_and_ignores_bad_measurements(retargeter):
    left, right = retargeter.engage()
    far = left.copy()
    far[:3, 3] += (2.0, 0.0, 0.0)  # a measurement 2 m off (a glitch) only moves the aim by the bound
    bad = np.full((4, 4), np.nan)
    for _ in range(100):
        result = retargeter.solve(left, right, measured=(far, bad))
    assert np.linalg.norm(result.correction[0]) == pytest.approx(Retargeter.MAX_PALM_CORRECTION)
    np.testing.assert_array_equal(result.correction[1], np.zeros(3))
    _within_command_ranges(result)


def test_a_qp_placo_cannot_solve_holds_the_ik_and_is_counted_in_the_tick_result(monkeypatch):
    ik = Retargeter()
    left, right = ik.engage()
    ok = ik.solve(left, right)
    assert ok.qp_failures == 0
    q_before = ik.joint_positions()

    def unsolvable(*args, **kwargs):
        raise RuntimeError("QP infeasible")

    monkeypatch.setattr(ik.solver, "solve", unsolvable)
    moved = left.copy()
    moved[:3, 3] += (0.05, 0.0, 0.0)
    failed = ik.solve(moved, right)
    assert failed.qp_failures >= ik.iterations_per_tick
    np.testing.assert_array_equal(ik.joint_positions(), q_before)  # held, never raised
    monkeypatch.undo()
    assert ik.solve(moved, right).qp_failures == 0
