"""The ULC runtime: observation layout and history order, action processing, metadata checks."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import CONTROL_DT, CONTROL_HZ
from ulc_teleop.controller.frames import waist_angles_for_torso
from ulc_teleop.controller.integral_action import TORSO_INTEGRAL_LIMIT
from ulc_teleop.controller.ulc_policy import (
    ACTION_SCALE,
    ARM_EXCURSION_LIMIT,
    ARM_SIDES,
    COMMAND_LEAD_S,
    FRAME_DIM,
    HISTORY,
    OBS_DIM,
    OBSERVATION,
    CommandLead,
    IncompatiblePolicy,
    UlcController,
    action_scales,
    action_scales_of,
    check_metadata,
    joint_targets,
    lean_for_squat,
    limit_arm_excursion,
    metadata_for_export,
    observation_frame,
    residual_joints_of,
)
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS, LEG_JOINTS, WAIST_JOINTS
from ulc_teleop.robots.mujoco_backend import MujocoG1


def test_frame_layout_offsets_and_scales():
    q = G1_JOINTS.default + 0.1
    dq = np.full(29, 2.0)
    frame = observation_frame(q, dq, np.array([1.0, 2.0, 3.0]), np.array([0, 0, -1.0]), np.full(29, 0.5),
                              C.DEFAULT + 0.2, np.array([0.1, 0.2, 0.3, 0.4]))
    assert frame.shape == (FRAME_DIM,) and FRAME_DIM == 118 and OBS_DIM == 6 * 118
    np.testing.assert_allclose(frame[0:29], 0.1)
    np.testing.assert_allclose(frame[29:58], 0.1)  # 2.0 * 0.05
    np.testing.assert_allclose(frame[58:61], [0.25, 0.5, 0.75])
    np.testing.assert_allclose(frame[61:64], [0, 0, -1])
    np.testing.assert_allclose(frame[64:93], 0.5)
    np.testing.assert_allclose(frame[93:114], 0.2)
    np.testing.assert_allclose(frame[114:118], [0.1, 0.2, 0.3, 0.4])
    assert [t.name for t in OBSERVATION] == ["joint_pos", "joint_vel", "base_ang_vel", "gravity", "last_action", "command", "gait_phase"]


def test_arms_are_residual_on_the_commanded_arm_joints():
    command = C.default_command()
    command[C.ARMS] = 0.3
    action = np.ones(29)
    targets = joint_targets(action, command)
    np.testing.assert_allclose(targets[ARM_JOINTS], 0.3 + ACTION_SCALE)
    np.testing.assert_allclose(targets[LEG_JOINTS], G1_JOINTS.default[LEG_JOINTS] + ACTION_SCALE)


def test_waist_is_residual_on_the_torso_command_clipped_to_its_limits():
    command = C.default_command()
    command[C.TORSO] = [0.4, -0.2, 1.2]  # yaw, roll, pitch; the pitch is beyond the waist's 0.52 rad
    targets = joint_targets(np.zeros(29), command)
    np.testing.assert_allclose(targets[WAIST_JOINTS], [0.4, -0.2, G1_JOINTS.upper[WAIST_JOINTS][2]])
    np.testing.assert_allclose(targets[LEG_JOINTS], G1_JOINTS.default[LEG_JOINTS])


def _pitched_quat(pitch: float) -> np.ndarray:
    return np.array([np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0])


def test_with_the_pelvis_tilt_compensated_the_waist_undoes_the_pelvis_pitch():
    command = C.default_command()
    command[C.TORSO] = [0.0, 0.0, 0.2]
    action = np.full(29, 0.4)
    plain = joint_targets(action, command)
    np.testing.assert_allclose(joint_targets(action, command, pelvis_quat=np.array([1.0, 0, 0, 0])), plain, atol=1e-12)
    squatting = joint_targets(action, command, pelvis_quat=_pitched_quat(0.3))  # the pelvis pitched 0.3 rad forward
    np.testing.assert_allclose(squatting[list(WAIST_JOINTS)], plain[list(WAIST_JOINTS)] + [0.0, 0.0, -0.3], atol=1e-12)
    others = [j for j in range(29) if j not in WAIST_JOINTS]
    np.testing.assert_array_equal(squatting[others], plain[others])
    deep = joint_targets(np.zeros(29), command, pelvis_quat=_pitched_quat(1.0))  # past what the waist can undo
    assert deep[WAIST_JOINTS[2]] == G1_JOINTS.lower[WAIST_JOINTS[2]]
    with pytest.raises(ValueError, match="residual waist"):
        joint_targets(action, command, residual_joints=ARM_JOINTS, pelvis_quat=_pitched_quat(0.3))


def test_a_policy_trained_with_residual_arms_only_runs_as_trained():
    command = C.default_command()
    command[C.TORSO] = 0.3
    arms_only = joint_targets(np.zeros(29), command, residual_joints=ARM_JOINTS)
    np.testing.assert_allclose(arms_only[WAIST_JOINTS], G1_JOINTS.default[WAIST_JOINTS])
    meta = metadata_for_export()
    meta["residual_joints"] = [G1_JOINTS.names[i] for i in ARM_JOINTS]
    check_metadata(meta)
    assert residual_joints_of(meta) == tuple(ARM_JOINTS)
    meta["residual_joints"] = ["left_knee_joint", *meta["residual_joints"]]
    with pytest.raises(IncompatiblePolicy, match="residual_joints"):
        check_metadata(meta)


def test_each_arm_is_limited_to_the_size_of_a_typical_training_goal():
    low, high = C.DEFAULT - 0.2, C.DEFAULT + 0.4
    corner = C.default_command()
    left, right = ARM_SIDES
    corner[left] = high[left]  # every left-arm joint at the top of its range: size sqrt(7)
    corner[right.start] = high[right.start]  # one right-arm joint at its end: size 1, within the limit
    limited = limit_arm_excursion(corner, low, high)
    np.testing.assert_allclose(limited[left] - C.DEFAULT[left], 0.4 * ARM_EXCURSION_LIMIT / np.sqrt(7))
    np.testing.assert_allclose(limited[right], corner[right])
    np.testing.assert_allclose(limited[: C.ARMS.start], corner[: C.ARMS.start])
    pinned = limit_arm_excursion(C.default_command(), C.DEFAULT, C.DEFAULT)  # alpha3 = 0: zero-width ranges
    np.testing.assert_allclose(pinned, C.DEFAULT)


def test_metadata_mismatch_is_refused():
    meta = metadata_for_export()
    check_metadata(meta)
    meta["history"] = 3
    with pytest.raises(IncompatiblePolicy, match="history"):
        check_metadata(meta)
    kd = metadata_for_export()["kd"]
    for change, match in ((dict(kp=[1.0] * 29), "stiffness"), (dict(kd=kd[:-1]), "damping"), (dict(control_hz=100.0), "100.0 Hz"),
                          (dict(command_upper=[2.0] * C.DIM), "command space")):
        with pytest.raises(IncompatiblePolicy, match=match):
            check_metadata(metadata_for_export() | change)


def test_a_per_joint_action_scale_differs_from_the_paper_on_the_waist_only():
    scales = action_scales((0.0, 0.1, 0.25))
    np.testing.assert_array_equal(scales[list(WAIST_JOINTS)], [0.0, 0.1, 0.25])
    assert np.all(np.delete(scales, WAIST_JOINTS) == ACTION_SCALE)
    action = np.ones(29)
    np.testing.assert_allclose(joint_targets(action, C.default_command(), scale=scales) - joint_targets(0 * action, C.default_command()),
                               scales)
    with pytest.raises(ValueError, match="waist action scales"):
        action_scales((0.1, -0.1, 0.1))


def test_a_policy_carries_its_action_scales_and_older_ones_run_at_the_paper_scale():
    scales = action_scales((0.05, 0.25, 0.25))
    meta = metadata_for_export(action_scale=scales)
    check_metadata(meta)
    np.testing.assert_array_equal(action_scales_of(meta), scales)
    np.testing.assert_array_equal(action_scales_of(metadata_for_export()), np.full(29, ACTION_SCALE))  # a number: every joint
    leg_scaled = scales.copy()
    leg_scaled[LEG_JOINTS[0]] = 0.1
    for wrong in (leg_scaled.tolist(), [0.25] * 12, 0.3, "0.25"):
        with pytest.raises(IncompatiblePolicy, match="action_scale"):
            check_metadata(metadata_for_export() | {"action_scale": wrong})


def test_a_ramped_command_is_led_by_its_rate_times_the_lead():
    lead = CommandLead({"vx": 0.3})
    vx = C.index("vx")
    ramp = [C.default_command() for _ in range(3)]
    for k, command in enumerate(ramp):
        command[vx], command[C.index("height")] = 0.01 * k, 0.70 - 0.001 * k  # 0.5 m/s², the height moving too
    assert np.array_equal(lead(ramp[0]), ramp[0])  # nothing to difference on the first tick
    led = lead(ramp[1])
    assert led[vx] == pytest.approx(0.01 + 0.3 * 0.01 / CONTROL_DT)  # where the ramp will be 0.3 s on
    np.testing.assert_array_equal(np.delete(led, vx), np.delete(ramp[1], vx))  # only the led field moves
    lead.reset()
    assert np.array_equal(lead(ramp[2]), ramp[2])  # a reset forgets the last tick


def test_a_jump_leads_by_no_more_than_a_rate_limited_stream_asks_and_only_for_a_tick():
    lead = CommandLead({"vx": 0.3, "vy": 0.3})
    vx, vy = C.index("vx"), C.index("vy")
    walking, held = C.default_command(), C.default_command()
    walking[vx] = 0.5
    lead(walking)
    braked = lead(held)  # a stale stream dropped to the hold in one tick
    assert braked[vx] == pytest.approx(-0.3 * C.MAX_RATE[vx]) and braked[vy] == 0.0
    assert np.array_equal(lead(held), held)


def test_a_non_finite_command_leads_nothing_on_it_or_after_it():
    lead = CommandLead(COMMAND_LEAD_S)
    lead(C.default_command())
    bad = C.default_command()
    bad[C.index("vx")] = np.nan
    assert np.isnan(lead(bad)[C.index("vx")])  # passed on as it came, for the safety layer to refuse
    assert np.array_equal(lead(C.default_command()), C.default_command())


@pytest.mark.parametrize("seconds", [-0.1, np.nan, np.inf])
def test_a_negative_or_non_finite_lead_is_refused(seconds):
    with pytest.raises(ValueError, match="command lead"):
        CommandLead({"vx": seconds})


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from ulc_teleop.controller.training.trainer import Trainer

    directory = tmp_path_factory.mktemp("policy")
    trainer = Trainer(directory / "run", num_envs=2, nthread=1)
    return trainer.export(directory, "fresh")


@pytest.fixture
def robot():
    robot = MujocoG1()
    robot.connect()
    yield robot
    robot.disconnect()


def test_history_is_oldest_first_and_starts_full(exported, robot):
    controller = UlcController(exported)
    state = robot.read_state()
    controller.reset(state)
    first = controller.observation(state, C.default_command()).reshape(HISTORY, FRAME_DIM)
    assert np.allclose(first, first[-1])  # filled with the first frame
    state = robot.step(0.1)
    second = controller.observation(state, C.default_command()).reshape(HISTORY, FRAME_DIM)
    np.testing.assert_allclose(second[:-1], first[1:])
    assert not np.allclose(second[-1], first[-1])


def test_the_observation_carries_this_ticks_command_and_the_gait_phase_stepped_on_it(exported, robot):
    """One tick ahead of the training env's observation, on purpose (``UlcController.observation``)."""
    from ulc_teleop.controller.gait import GaitClock
    from ulc_teleop.controller.ulc_policy import OBSERVATION

    offsets = np.cumsum([0] + [term.size for term in OBSERVATION])
    where = {term.name: slice(offsets[i], offsets[i + 1]) for i, term in enumerate(OBSERVATION)}
    controller = UlcController(exported)
    state = robot.read_state()
    controller.reset(state)
    walk = C.default_command()
    walk[C.index("vx")] = 0.4
    commands = (C.default_command(), walk, walk, walk)
    frames = [controller.observation(state, command).reshape(HISTORY, FRAME_DIM)[-1] for command in commands]
    clock = GaitClock(1)
    for command, frame in zip(commands, frames, strict=True):
        clock.step(command[None, C.VELOCITY])
        np.testing.assert_allclose(frame[where["command"]], command - C.DEFAULT)
        np.testing.assert_allclose(frame[where["gait_phase"]], clock.features()[0])
    assert not np.allclose(frames[3][where["gait_phase"]], frames[2][where["gait_phase"]])  # the clock runs: the test sees it


def test_the_default_policy_is_the_one_exported_last_whatever_its_name(exported, tmp_path):
    import shutil

    from ulc_teleop.controller.ulc_policy import newest_policy

    meta = json.loads(exported.with_suffix(".json").read_text())
    assert meta["exported_at"].endswith("+00:00")  # stamped at export, UTC
    for name, when in (("ulc_g1_v8_20261218", "2026-12-18T08:13:28+00:00"), ("ulc_g1_20270105_101500", "2027-01-05T10:15:00+00:00"),
                       ("ulc_g1_v9_20261230", "2026-12-30T12:00:00+00:00")):
        shutil.copy(exported, tmp_path / f"{name}.onnx")
        (tmp_path / f"{name}.json").write_text(json.dumps(meta | {"exported_at": when}))
    assert newest_policy(tmp_path).name == "ulc_g1_20270105_101500.onnx"  # by name it would be v9


def test_controller_runs_exported_policy_with_its_metadata(exported, robot):
    meta = json.loads(exported.with_suffix(".json").read_text())
    assert meta["history"] == HISTORY and meta["joint_names"] == list(G1_JOINTS.names)
    controller = UlcController(exported)
    controller.reset(robot.read_state())
    targets = controller.compute(robot.read_state(), C.default_command())
    assert targets.shape == (29,) and np.all(np.isfinite(targets))


def test_the_newest_shipped_policy_loads_by_default_and_is_small():
    from ulc_teleop.controller.ulc_policy import POLICY_DIR, newest_policy

    if not list(POLICY_DIR.glob("*.onnx")):
        pytest.skip("no policy shipped")
    path = newest_policy()
    assert path.stat().st_size < 10 * 1024**2
    controller = UlcController.load_default()
    meta = controller.metadata
    for key in ("alpha2", "alpha3", "steps_trained", "wall_time_seconds", "git_commit", "command_ranges_reached"):
        assert key in meta
    assert meta["steps_trained"] > 0


def test_trained_ranges_limit_the_operating_range_to_what_the_curriculum_reached(exported):
    from ulc_teleop.evaluation.harness import operational_range

    whole = UlcController(exported)
    assert whole.command_range == {}
    limited = UlcController(exported, trained_ranges=True)
    low, high = operational_range(limited)
    height = C.index("height")
    # a fresh policy has α2 = α3 = 0: height, torso and arms pinned at the default, velocity open
    assert low[height] == high[height] == C.DEFAULT[height]
    assert low[C.index("vx")] == C.LOWER[C.index("vx")] and high[C.index("vx")] == C.UPPER[C.index("vx")]
    np.testing.assert_allclose(low[C.ARMS], C.DEFAULT[C.ARMS])


def test_commands_are_clamped_into_the_trained_ranges(exported, robot):
    controller = UlcController(exported)
    state = robot.read_state()
    controller.reset(state)
    squat = C.default_command()
    squat[C.index("height")] = 0.35  # α2 = 0: the policy only knows standing height
    deep = controller.compute(state, squat)
    controller.reset(state)
    standing = controller.compute(state, C.default_command())
    np.testing.assert_allclose(deep, standing)  # the policy saw the standing command
    assert controller.trained_low[C.index("height")] == controller.trained_high[C.index("height")] == C.DEFAULT[C.index("height")]


def _commands_given_to_the_policy(path, state, commands) -> list[np.ndarray]:
    """Each tick's command as ``compute`` hands it to ``shape_command`` (to be clamped and given the policy)."""
    controller = UlcController(path)
    controller.reset(state)
    given, shape = [], controller.shape_command
    controller.shape_command = lambda command: shape(given.append(command.copy()) or command)
    for command in commands:
        controller.compute(state, command)
    return given


def test_the_policy_sees_its_command_led_only_if_its_metadata_says_so(exported, tmp_path, robot):
    meta = json.loads(exported.with_suffix(".json").read_text())
    assert meta["command_lead_s"] == COMMAND_LEAD_S  # written at export
    older = tmp_path / "older.onnx"
    older.write_bytes(exported.read_bytes())
    older.with_suffix(".json").write_text(json.dumps({k: v for k, v in meta.items() if k != "command_lead_s"}))
    vx = C.index("vx")
    ramp = [C.default_command() for _ in range(2)]
    ramp[1][vx] = 0.004  # a 0.2 m/s² ramp
    state = robot.read_state()
    seen = {name: _commands_given_to_the_policy(path, state, ramp)[-1][vx] for name, path in (("led", exported), ("older", older))}
    assert seen["older"] == pytest.approx(0.004)
    assert UlcController(older).policy_version != UlcController(exported).policy_version  # named by their metadata too
    assert UlcController(exported).policy_version == UlcController(exported).policy_version
    assert seen["led"] == pytest.approx(0.004 + COMMAND_LEAD_S["vx"] * 0.004 / CONTROL_DT)


def _targets_with_and_without(exported, tmp_path, gain_key: str, state, command, ticks: int = 3):
    """Joint targets after ``ticks`` steps of the exported policy and of a copy whose metadata lacks
    ``gain_key`` (a policy trained without that integrator), and the integrator's step per tick."""
    meta = json.loads(exported.with_suffix(".json").read_text())
    gain = meta.pop(gain_key)
    assert gain > 0  # the task config's, written at export
    without = tmp_path / "without.onnx"
    without.write_bytes(exported.read_bytes())
    without.with_suffix(".json").write_text(json.dumps(meta))
    targets = {}
    for name, path in (("with", exported), ("without", without)):
        controller = UlcController(path)
        controller.reset(state)
        targets[name] = [controller.compute(state, command) for _ in range(ticks)][-1]
    legs = list(LEG_JOINTS)
    np.testing.assert_allclose(targets["with"][legs], targets["without"][legs])  # the integrators touch no leg
    return targets["with"], targets["without"], gain / CONTROL_HZ


def test_the_runtime_scales_the_waist_actions_as_the_policy_was_trained(exported, tmp_path, robot):
    meta = json.loads(exported.with_suffix(".json").read_text())
    paths = {name: tmp_path / f"{name}.onnx" for name in ("paper", "scaled")}
    for name, scale in (("paper", ACTION_SCALE), ("scaled", action_scales((0.0, 0.1, 0.25)).tolist())):
        paths[name].write_bytes(exported.read_bytes())
        paths[name].with_suffix(".json").write_text(json.dumps(meta | {"action_scale": scale}))
    # A mirror-averaged policy (the default export) gives a left-right symmetric state zero waist yaw
    # and roll actions: one hip rolled out makes them count.
    state = robot.read_state()
    lopsided = state.q.copy()
    lopsided[G1_JOINTS.index["left_hip_roll_joint"]] += 0.2
    state = dataclasses.replace(state, q=lopsided)
    targets, residuals = {}, {}
    for name, path in paths.items():
        controller = UlcController(path)
        controller.reset(state)
        targets[name] = controller.compute(state, C.default_command())
        residuals[name] = controller.last_residual
    waist = list(WAIST_JOINTS)
    np.testing.assert_allclose(residuals["scaled"][waist], np.array([0.0, 0.1, 0.25]) / ACTION_SCALE * residuals["paper"][waist], atol=1e-12)
    assert np.abs(residuals["paper"][waist]).min() > 1e-6  # the fresh policy's waist actions are not zero
    np.testing.assert_allclose(targets["paper"][waist] - targets["scaled"][waist], residuals["paper"][waist] - residuals["scaled"][waist],
                               atol=1e-9)
    others = np.delete(np.arange(29), waist)
    np.testing.assert_allclose(targets["paper"][others], targets["scaled"][others])


def test_the_runtime_integrates_the_arm_error_only_for_policies_trained_with_it(exported, tmp_path, robot):
    elbow = G1_JOINTS.index["left_elbow_joint"]
    state = robot.read_state()
    sagged = state.q.copy()
    sagged[elbow] -= 0.2  # the arm 0.2 rad below its commanded (default) angle
    state = dataclasses.replace(state, q=sagged)
    command = C.default_command()
    with_, without, step = _targets_with_and_without(exported, tmp_path, "arm_integral_gain", state, command)
    np.testing.assert_allclose(with_[elbow] - without[elbow], 3 * step * (command[C.index("left_elbow_joint")] - state.q[elbow]),
                               rtol=1e-9)


def _bowed(state, pitch: float):
    """``state`` with the pelvis level and the torso pitched ``pitch`` rad forward."""
    bowed = dataclasses.replace(state.torso_imu, quaternion=np.array([np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0]))
    return dataclasses.replace(state, pelvis_imu=dataclasses.replace(state.pelvis_imu, quaternion=np.array([1.0, 0, 0, 0])),
                               torso_imu=bowed)


def test_the_runtime_integrates_the_torso_error_into_the_waist_only_for_policies_trained_with_it(exported, tmp_path, robot):
    pitch = 0.1  # the torso pitched 0.1 rad forward of its commanded (upright) pose, the pelvis level
    state = _bowed(robot.read_state(), pitch)
    with_, without, step = _targets_with_and_without(exported, tmp_path, "torso_integral_gain", state, C.default_command())
    waist = list(WAIST_JOINTS)
    np.testing.assert_allclose(with_[waist] - without[waist], 3 * step * np.array([0.0, 0.0, -pitch]), atol=1e-9)


def test_the_runtime_compensates_the_pelvis_tilt_only_for_policies_trained_with_it(exported, tmp_path, robot):
    meta = json.loads(exported.with_suffix(".json").read_text())
    assert meta.pop("compensate_pelvis_tilt") is True  # the cpu task's, written at export
    older = tmp_path / "older.onnx"
    older.write_bytes(exported.read_bytes())
    older.with_suffix(".json").write_text(json.dumps(meta))
    state = robot.read_state()
    tilted = dataclasses.replace(state.pelvis_imu, quaternion=_pitched_quat(0.3))
    state = dataclasses.replace(state, pelvis_imu=tilted, torso_imu=dataclasses.replace(state.torso_imu, quaternion=_pitched_quat(0.3)))
    targets = {}
    for name, path in (("compensated", exported), ("older", older)):
        controller = UlcController(path)
        controller.reset(state)
        targets[name] = controller.compute(state, C.default_command())
    waist = list(WAIST_JOINTS)
    np.testing.assert_allclose(targets["compensated"][waist] - targets["older"][waist], [0.0, 0.0, -0.3], atol=1e-9)
    others = [j for j in range(29) if j not in WAIST_JOINTS]
    np.testing.assert_array_equal(targets["compensated"][others], targets["older"][others])


SQUAT = {"height": [0.3, 0.5, 0.75], "pelvis_pitch": [0.77, 0.47, 0.0], "pelvis_pitch_max": 1.0, "waist_pitch_low": -0.47}


def _squat_commands(height, yaw, pitch, roll=0.0):
    commands = np.tile(C.default_command(), (len(pitch), 1))
    commands[:, C.HEIGHT] = height
    commands[:, C.index("torso_yaw")], commands[:, C.index("torso_roll")] = yaw, roll
    commands[:, C.index("torso_pitch")] = pitch
    return commands


def test_lean_for_squat_raises_only_a_torso_pitch_below_what_the_squat_allows():
    commands = _squat_commands([0.3, 0.4, 0.75], 0.0, [0.0, 0.5, -0.3])
    leaned = lean_for_squat(commands, SQUAT)
    np.testing.assert_allclose(leaned[:, C.index("torso_pitch")], [0.77 - 0.47, 0.5, -0.3])
    np.testing.assert_array_equal(np.delete(leaned, C.index("torso_pitch"), axis=1), np.delete(commands, C.index("torso_pitch"), axis=1))


def test_a_policy_that_squats_more_upright_has_its_floor_lowered_by_its_offset_down_to_upright():
    commands = _squat_commands([0.3, 0.4, 0.6], 0.0, [-0.3, -0.3, -0.5])
    leaned = lean_for_squat(commands, SQUAT | {"pelvis_pitch_offset": -0.3})
    # 0.77 and 0.62 rad of squat pitch less 0.3; at 0.6 m (0.28 rad) the pelvis is upright, not pitched back.
    np.testing.assert_allclose(leaned[:, C.index("torso_pitch")], [0.0, 0.32 - 0.47, -0.47], atol=1e-12)


@pytest.mark.parametrize("yaw, roll", [(0.5, 0.0), (1.0, 0.3), (-1.2, -0.2)])
def test_lean_for_squat_puts_a_twisted_torso_where_the_waist_pitches_back_to_its_limit(yaw, roll):
    """Twisted less than 90°, a floored command needs exactly the waist's back limit over the squat's pelvis."""
    leaned = lean_for_squat(_squat_commands(0.3, yaw, [-0.52], roll), SQUAT)
    assert leaned[0, C.index("torso_pitch")] > -0.52
    pelvis = np.array([np.cos(0.77 / 2), 0.0, np.sin(0.77 / 2), 0.0])  # pitched forward 0.77 rad
    waist = waist_angles_for_torso(pelvis, leaned[0, C.TORSO])
    np.testing.assert_allclose(waist[2], -0.47, atol=1e-9)


def test_lean_for_squat_leaves_a_torso_turned_back_to_lean_back():
    """Turned past 90°, the squat's forward pelvis pitches the torso backwards in its own frame: no floor."""
    commands = _squat_commands(0.3, [2.0, -2.6], [-0.52, -0.52])
    np.testing.assert_array_equal(lean_for_squat(commands, SQUAT), commands)
    np.testing.assert_allclose(lean_for_squat(_squat_commands(0.3, 1.5708, [-0.52]), SQUAT)[0, C.index("torso_pitch")], -0.47, atol=1e-3)


def test_the_runtime_runs_an_upright_deep_squat_as_the_lean_its_policy_carries(exported, tmp_path, robot):
    meta = json.loads(exported.with_suffix(".json").read_text())
    squat = meta["squat_torso_reach"]  # written at export
    state = robot.read_state()
    upright = C.default_command()
    upright[C.HEIGHT] = 0.35
    leaning = upright.copy()
    leaning[C.index("torso_pitch")] = float(np.interp(0.35, squat["height"], squat["pelvis_pitch"])) + squat["waist_pitch_low"]
    assert leaning[C.index("torso_pitch")] > 0.25
    targets = []
    for command in (upright, leaning):
        controller = UlcController(exported)
        controller.reset(state)
        targets.append(controller.compute(state, command))
    np.testing.assert_allclose(targets[0], targets[1], atol=1e-9)


def test_the_torso_integrator_saturates_at_the_policys_limit(exported, tmp_path, robot):
    """A policy's ``torso_integral_limit`` bounds the waist offsets; one exported without it runs at the old 0.3 rad."""
    state = _bowed(robot.read_state(), 0.1)  # ahead of the upright command: the integrator runs to its limit
    meta = json.loads(exported.with_suffix(".json").read_text())
    command = C.default_command()
    offsets = {}
    for name, extra in (("wide", {"torso_integral_limit": 0.6, "torso_integral_gain": 50.0}), ("old", {"torso_integral_gain": 50.0})):
        path = tmp_path / f"{name}.onnx"
        path.write_bytes(exported.read_bytes())
        path.with_suffix(".json").write_text(json.dumps({k: v for k, v in meta.items() if k != "torso_integral_limit"} | extra))
        controller = UlcController(path)
        controller.reset(state)
        for _ in range(50):
            controller.compute(state, command)
        offsets[name] = controller.torso_integrator.offset[0]
    assert offsets["wide"][2] == pytest.approx(-0.6) and offsets["old"][2] == pytest.approx(-TORSO_INTEGRAL_LIMIT)
