"""The operator's hands path: measured palms fed back into the IK only when enabled and only from fresh states."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("placo")

from ulc_teleop.controller import commands as C  # noqa: E402
from ulc_teleop.retarget import Retargeter  # noqa: E402
from ulc_teleop.transport.bus import Bus  # noqa: E402
from ulc_teleop.transport.messages import RobotState  # noqa: E402
from ulc_teleop.ui.operator import STATE_FRESH_S, Operator  # noqa: E402


def _wait(condition, timeout=5.0) -> bool:
    end = time.monotonic() + timeout
    while not condition() and time.monotonic() < end:
        time.sleep(0.01)
    return condition()


@pytest.mark.parametrize("feedback", [True, False])
def test_hands_use_measured_palms_when_fresh_and_enabled(feedback):
    bus = Bus()
    shoulder = C.index("left_shoulder_pitch_joint")
    operator = Operator(bus, retargeter_factory=Retargeter, palm_feedback=feedback,
                        command_range={"left_shoulder_pitch_joint": (-1.0, 0.5)})
    try:
        operator.load_retargeter()
        robot_limits = operator.retargeter.robot.get_joint_limits("left_shoulder_pitch_joint")
        # with feedback the IK itself stays inside the command range; without, its command is clipped afterwards
        assert (tuple(robot_limits) == pytest.approx((-1.0, 0.5))) is feedback
        bus.publish("state", RobotState.at_rest(time.time()))
        assert _wait(lambda: operator.state is not None)
        left, right = operator.engage_hands()
        moved = left.copy()
        moved[:3, 3] += (0.05, 0.0, 0.0)  # the operator moves the left target; the "robot" does not follow
        operator.set_hand_target("left", moved)
        for _ in range(25):
            bus.publish("state", RobotState.at_rest(time.time()))  # fresh, still the standing robot
            time.sleep(0.005)
            operator.tick()
        correction = operator.retarget_result.correction
        assert operator.hand_error[0] == pytest.approx(0.05, abs=0.005)  # the real palm is where it started
        assert operator.hand_error[1] < 0.005
        if feedback:  # the IK aims past the target by what the robot lags
            assert correction[0, 0] > 0.01
        else:
            np.testing.assert_array_equal(correction, np.zeros((2, 3)))
        time.sleep(2 * STATE_FRESH_S)  # the state stream stops: the correction is held
        operator.tick()
        np.testing.assert_array_equal(operator.retarget_result.correction, correction)
        assert np.all(operator.last_command[shoulder] <= 0.5)
    finally:
        operator.stop()
        bus.close()


def test_hands_hold_the_palm_feedback_while_the_operator_walks():
    bus = Bus()
    operator = Operator(bus, retargeter_factory=Retargeter, palm_feedback=True)
    try:
        operator.load_retargeter()
        bus.publish("state", RobotState.at_rest(time.time()))
        assert _wait(lambda: operator.state is not None)
        left, _ = operator.engage_hands()
        moved = left.copy()
        moved[:3, 3] += (0.05, 0.0, 0.0)
        operator.set_hand_target("left", moved)
        for _ in range(25):
            operator.hold("forward")  # walking: the measured palms step with the feet
            bus.publish("state", RobotState.at_rest(time.time()))
            time.sleep(0.005)
            operator.tick()
        assert operator.last_command[C.index("vx")] > 0.0
        np.testing.assert_array_equal(operator.retarget_result.correction, np.zeros((2, 3)))
    finally:
        operator.stop()
        bus.close()


def _command_counter(bus: Bus) -> tuple[list, object]:
    received = []
    return received, bus.subscribe("cmd", received.append)


def test_bad_operator_input_is_refused_at_the_call_and_the_stream_goes_on():
    bus = Bus()
    received, subscription = _command_counter(bus)
    operator = Operator(bus, retargeter_factory=None).start()
    try:
        with pytest.raises(ValueError, match="finite"):
            operator.set_posture(height=float("nan"))
        with pytest.raises(ValueError, match="finite"):
            operator.set_posture(torso=(0.0, float("inf"), 0.0))
        with pytest.raises(ValueError, match="4x4"):
            operator.set_hand_target("left", np.eye(3))
        with pytest.raises(ValueError, match="4x4"):
            operator.set_hand_target("left", np.full((4, 4), np.nan))
        assert operator.manual.height == C.DEFAULT[C.HEIGHT]
        before = len(received)
        assert _wait(lambda: len(received) > before + 5)
        assert operator.tick_error is None and np.all(np.isfinite(received[-1].values))
    finally:
        operator.stop()
        subscription.undeclare()
        bus.close()


def test_a_failing_tick_sends_nothing_says_why_and_the_stream_resumes(monkeypatch):
    bus = Bus()
    received, subscription = _command_counter(bus)
    operator = Operator(bus, retargeter_factory=None)
    working_step = operator.limiter.step
    broken = {"on": True}

    def step(target):
        if broken["on"]:
            raise RuntimeError("limiter broke")
        return working_step(target)

    monkeypatch.setattr(operator.limiter, "step", step)
    operator.start()
    try:
        assert _wait(lambda: operator.tick_error == "RuntimeError: limiter broke")
        stalled = len(received)
        time.sleep(0.2)
        assert len(received) == stalled and operator._thread.is_alive()  # nothing sent, the loop still running
        broken["on"] = False
        assert _wait(lambda: len(received) > stalled + 5)
        assert operator.tick_error is None
    finally:
        operator.stop()
        subscription.undeclare()
        bus.close()
