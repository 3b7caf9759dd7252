"""Safety layer and control loop against the real MuJoCo G1."""

from __future__ import annotations

import numpy as np
import pytest

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.baseline import BaselineController
from ulc_teleop.controller.loop import ControlLoop
from ulc_teleop.controller.safety import Mode, SafetyLayer
from ulc_teleop.robots.g1.joints import G1_JOINTS
from ulc_teleop.robots.mujoco_backend import MujocoG1


@pytest.fixture
def loop():
    robot = MujocoG1()
    robot.connect()
    events = []
    loop = ControlLoop(robot, BaselineController(), SafetyLayer(on_event=events.append))
    loop.events = events
    yield loop
    robot.disconnect()


def run(loop, seconds, command=None):
    for _ in range(int(round(seconds / 0.02))):
        if command is not None:
            loop.submit(command)
        result = loop.tick()
    return result


def test_clamp_targets_respects_joint_and_torque_limits():
    safety = SafetyLayer()
    q = G1_JOINTS.default.copy()
    clamped = safety.clamp_targets(np.full(29, 100.0), q)
    assert np.all(np.abs(G1_JOINTS.kp * (clamped - q)) <= G1_JOINTS.effort + 1e-9)
    # no joint is pulled towards its upper stop harder than a target as far past it as q stands inside
    upper = G1_JOINTS.upper - safety.config.limit_margin
    assert np.all(clamped - upper <= upper - q + 1e-12)


def test_clamp_targets_pulls_far_joints_fully_and_pushes_none_into_a_stop():
    """A joint far from its limit gets its full pull towards it; one at the limit, none into it."""
    safety = SafetyLayer()
    waist_pitch = G1_JOINTS.index["waist_pitch_joint"]
    lower = G1_JOINTS.lower[waist_pitch] + safety.config.limit_margin
    q = G1_JOINTS.default.copy()
    q[waist_pitch] = 0.43  # bent forward under raised arms
    targets = G1_JOINTS.default.copy()
    targets[waist_pitch] = -1.25  # the policy pulling it back, past the joint's −0.52 rad limit
    pull = G1_JOINTS.kp[waist_pitch] * (safety.clamp_targets(targets, q)[waist_pitch] - q[waist_pitch])
    assert pull == pytest.approx(G1_JOINTS.kp[waist_pitch] * (-1.25 - 0.43))  # 48 N·m, not 27 as at the limit
    q[waist_pitch] = lower
    assert safety.clamp_targets(targets, q)[waist_pitch] == pytest.approx(lower)
    q[waist_pitch] = lower - 0.01  # pressed past it: pushed back out
    assert safety.clamp_targets(targets, q)[waist_pitch] == pytest.approx(lower)


def test_baseline_stands_for_10_seconds(loop):
    result = run(loop, 10.0, C.default_command())
    assert result.mode is Mode.RUN
    assert loop.robot.sim.base_position()[2] > 0.65
    assert np.linalg.norm(loop.robot.sim.base_position()[:2]) < 0.3


def test_baseline_walks_forward(loop):
    command = C.default_command()
    command[C.index("vx")] = 0.4
    run(loop, 1.0, C.default_command())
    start = loop.robot.sim.base_position()
    run(loop, 4.0, command)
    travelled = loop.robot.sim.base_position() - start
    assert travelled[0] > 0.6  # ≥ 0.15 m/s average over 4 s
    assert loop.robot.sim.base_position()[2] > 0.65


def test_watchdog_holds_on_stale_stream_then_damps(loop):
    walk = C.default_command()
    walk[C.index("vx")] = 0.3
    assert np.array_equal(run(loop, 0.5, walk).command, walk)
    result = run(loop, 0.4)  # no commands for 0.4 s > 0.25 s
    assert result.mode is Mode.HOLD
    assert [e.kind for e in loop.events] == ["watchdog"]
    assert result.command[C.index("vx")] == 0.0  # what the controller was given: stand, not the stale walk
    result = run(loop, loop.safety.config.hold_seconds - 0.5)
    assert result.mode is Mode.HOLD
    assert loop.robot.sim.base_position()[2] > 0.65  # holding means standing, not falling
    result = run(loop, 0.7)
    assert result.mode is Mode.DAMP
    assert loop.events[-1].kind == "hold_timeout"
    result = loop.tick()
    np.testing.assert_array_equal(result.targets, result.state.q)  # damping has no target: the joints where they are
    assert np.array_equal(result.command, walk)  # the last accepted command, for when it is re-armed


def test_fresh_commands_recover_from_hold(loop):
    run(loop, 0.5, C.default_command())
    assert run(loop, 0.4).mode is Mode.HOLD
    assert run(loop, 0.1, C.default_command()).mode is Mode.RUN


def test_nan_command_is_rejected_and_last_valid_kept(loop):
    good = C.default_command()
    good[C.index("vx")] = 0.2
    loop.submit(good)
    bad = good.copy()
    bad[0] = np.nan
    used = loop.submit(bad)
    np.testing.assert_array_equal(used, good)
    assert loop.events[-1].kind == "nan_command"
    assert np.all(np.isfinite(loop.tick().targets))


def test_estop_damps_and_stays_until_rearmed(loop):
    run(loop, 0.2, C.default_command())
    loop.safety.estop(loop.state)
    assert run(loop, 0.2, C.default_command()).mode is Mode.DAMP
    loop.rearm()
    assert run(loop, 0.04, C.default_command()).mode is Mode.RUN


class _Failing(BaselineController):
    """The baseline, until ``fail`` is set: then it raises, or returns NaN targets."""

    fail: str | None = None

    def compute(self, state, command):
        if self.fail == "raise":
            raise RuntimeError("policy runtime lost")
        targets = super().compute(state, command)
        return np.full_like(targets, np.nan) if self.fail == "nan" else targets


def damping_sent(loop) -> bool:
    return bool(np.all(loop.robot.model.actuator_biasprm[:, 1] == 0.0))


def test_non_finite_state_damps_and_the_ulc_policy_recovers_after_rearm():
    from ulc_teleop.controller.ulc_policy import UlcController

    robot = MujocoG1()
    robot.connect()
    events = []
    loop = ControlLoop(robot, UlcController.load_default(), SafetyLayer(on_event=events.append))
    try:
        run(loop, 0.2, C.default_command())
        loop.state.dq[3] = np.nan  # one glitched joint-velocity sample
        result = run(loop, 0.02, C.default_command())
        assert result.mode is Mode.DAMP and damping_sent(loop)
        assert events[-1].kind == "non_finite_state" and "dq" in events[-1].detail
        assert run(loop, 0.2, C.default_command()).mode is Mode.DAMP  # stays until re-armed
        loop.rearm()
        result = run(loop, 0.2, C.default_command())
        assert result.mode is Mode.RUN and np.all(np.isfinite(result.targets)) and not damping_sent(loop)
    finally:
        robot.disconnect()


@pytest.mark.parametrize("failure, event", [("nan", "non_finite_targets"), ("raise", "controller_error")])
def test_a_failing_controller_damps_and_the_loop_keeps_commanding(failure, event):
    robot = MujocoG1()
    robot.connect()
    events = []
    controller = _Failing()
    loop = ControlLoop(robot, controller, SafetyLayer(on_event=events.append))
    try:
        run(loop, 0.2, C.default_command())
        controller.fail = failure
        assert run(loop, 0.2, C.default_command()).mode is Mode.DAMP and damping_sent(loop)
        assert [e.kind for e in events] == [event]
        controller.fail = None
        loop.rearm()
        assert run(loop, 0.1, C.default_command()).mode is Mode.RUN and not damping_sent(loop)
    finally:
        robot.disconnect()


def test_rearm_can_raise_the_stiffness_from_zero():
    from dataclasses import replace

    from ulc_teleop.controller.safety import SafetyConfig

    robot = MujocoG1()
    robot.connect()
    try:
        safety = SafetyLayer(SafetyConfig(rearm_ramp_seconds=1.0))
        state = robot.read_state()
        safety.estop(state)
        safety.rearm(state)
        stiffness = [float(np.max(safety.command(replace(state, time=state.time + dt), G1_JOINTS.default).kp / G1_JOINTS.kp))
                     for dt in (0.0, 0.5, 1.0, 1.5)]
        assert stiffness == pytest.approx([0.0, 0.5, 1.0, 1.0])
        safety.estop(state)
        safety.rearm(replace(state, time=state.time + 2.0))
        assert np.max(safety.command(replace(state, time=state.time + 2.0), G1_JOINTS.default).kp) == 0.0  # each re-arm ramps again
        stiff = safety.command(replace(state, time=state.time + 3.0), G1_JOINTS.default).kp
        assert not safety.rearm(replace(state, time=state.time + 3.0))  # running: a re-arm changes nothing
        np.testing.assert_array_equal(safety.command(replace(state, time=state.time + 3.0), G1_JOINTS.default).kp, stiff)
        safety.trip("watchdog", Mode.HOLD, state)
        assert safety.rearm(replace(state, time=state.time + 3.0)) and safety.mode is Mode.RUN
        np.testing.assert_array_equal(safety.command(replace(state, time=state.time + 3.0), G1_JOINTS.default).kp,
                                      stiff)  # leaving HOLD: the motors were stiff, no ramp
    finally:
        robot.disconnect()


@pytest.mark.parametrize("reading, field", [("pelvis_quat_zero", "pelvis_imu.quaternion"), ("knee_far_past_its_stop", "q of")])
def test_a_reading_no_robot_gives_damps(loop, reading, field):
    run(loop, 0.2, C.default_command())
    if reading == "pelvis_quat_zero":  # an IMU that is not up yet: zeros, which normalise to NaN gravity
        loop.state.pelvis_imu.quaternion[:] = 0.0
    else:
        loop.state.q[G1_JOINTS.names.index("left_knee_joint")] = G1_JOINTS.upper[G1_JOINTS.names.index("left_knee_joint")] + 1.0
    result = run(loop, 0.02, C.default_command())
    assert result.mode is Mode.DAMP and damping_sent(loop)
    assert loop.events[-1].kind == "implausible_state" and field in loop.events[-1].detail


def test_a_bad_reading_damps_on_the_tick_it_arrives(loop):
    run(loop, 0.2, C.default_command())
    step = loop.robot.step

    def glitched(dt):
        state = step(dt)
        state.dq[5] = np.inf
        return state

    loop.robot.step = glitched
    result = loop.tick()
    assert loop.safety.mode is Mode.DAMP and loop.events[-1].kind == "non_finite_state"  # before any caller acts on it
    assert result.mode is Mode.RUN  # the command of that tick went out before the reading came back


class _CountingResets(BaselineController):
    resets = 0

    def reset(self, state=None):
        self.resets += 1
        super().reset(state)


def test_a_rearm_out_of_damping_starts_the_controller_afresh_and_a_running_loop_ignores_it():
    robot = MujocoG1()
    robot.connect()
    controller = _CountingResets()
    loop = ControlLoop(robot, controller)
    try:
        run(loop, 0.1, C.default_command())
        assert not loop.rearm() and controller.resets == 1  # running: nothing to leave
        loop.safety.estop(loop.state)
        run(loop, 0.1, C.default_command())
        assert loop.rearm() and controller.resets == 2
        assert run(loop, 0.1, C.default_command()).mode is Mode.RUN
    finally:
        robot.disconnect()


def test_a_limited_loop_ramps_a_command_jump_at_the_command_rates():
    from ulc_teleop.controller.processing import RateLimiter

    robot = MujocoG1()
    robot.connect()
    loop = ControlLoop(robot, BaselineController(), limiter=RateLimiter())
    try:
        jump = C.default_command()
        jump[C.index("vx")], jump[C.index("torso_yaw")] = 0.5, 1.2
        loop.submit(jump)
        given = loop.tick().command
        steps = C.MAX_RATE * 0.02
        assert given[C.index("vx")] == pytest.approx(steps[C.index("vx")])
        assert given[C.index("torso_yaw")] == pytest.approx(steps[C.index("torso_yaw")])
        result = run(loop, 1.0, jump)
        np.testing.assert_allclose(result.command, jump)  # there within 1 s (0.5 m/s at 1 m/s², 1.2 rad at 1.5 rad/s)
    finally:
        robot.disconnect()


def test_a_restart_after_a_simulator_reset_forgets_the_command_and_the_watchdog_counts_again(loop):
    walk = C.default_command()
    walk[C.index("vx")] = 0.5
    run(loop, 2.0, walk)
    loop.robot.reset(loop.robot.pose)  # the keyframe takes the clock back to 0
    loop.restart()
    np.testing.assert_array_equal(loop.command, C.default_command())
    result = run(loop, 0.5)  # no commands since the reset
    assert result.mode is Mode.HOLD and result.command[C.index("vx")] == 0.0
