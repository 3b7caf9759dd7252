"""The real-robot path over Unitree DDS: CRC, message layout, and the backend driving the MuJoCo G1
through real cyclonedds participants on loopback (the stand-in `ulc-teleop dds-sim` runs)."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time

import mujoco
import numpy as np
import pytest
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.baseline import BaselineController
from ulc_teleop.controller.loop import ControlLoop
from ulc_teleop.controller.safety import Mode, SafetyLayer
from ulc_teleop.robots.base import ImuState
from ulc_teleop.robots.g1.joints import G1_JOINTS, WAIST_JOINTS
from ulc_teleop.robots.mujoco_backend import MujocoG1
from ulc_teleop.robots.unitree import idl
from ulc_teleop.robots.unitree.backend import (
    DdsConfig,
    RobotStateTimeout,
    StandUpAborted,
    UnitreeG1,
    move_to_default,
    open_domain,
    torso_imu_from_waist,
)
from ulc_teleop.robots.unitree.crc import LOW_CMD_WORDS, POLYNOMIAL, crc32_words, low_cmd_crc, low_cmd_words
from ulc_teleop.robots.unitree.sim_bridge import SimBridge

# A fresh DDS domain per test, apart from another process's (test runs side by side meet on lo).
_domains = itertools.count(20 + (os.getpid() % 20) * 10)


def dds_config() -> DdsConfig:
    return DdsConfig(domain_id=next(_domains), state_timeout=0.5)  # 0.5 s: a loaded test machine stalls threads


def firmware_crc(words) -> int:
    """The checksum as the firmware defines it: per word, 32 steps of shift-then-XOR, MSB first."""
    crc = 0xFFFFFFFF
    for word in words:
        for bit in range(31, -1, -1):
            top = crc & 0x80000000
            crc = (crc << 1) & 0xFFFFFFFF
            if top:
                crc ^= POLYNOMIAL
            if (word >> bit) & 1:
                crc ^= POLYNOMIAL
    return crc


def test_crc_matches_the_firmwares_definition_over_the_c_layout():
    rng = np.random.default_rng(0)
    message = idl.LowCmd_(mode_machine=5)
    for motor in message.motor_cmd[:29]:
        motor.mode, motor.q, motor.kp, motor.kd = 1, float(rng.normal()), 60.0, 1.5
    words = low_cmd_words(message)
    assert LOW_CMD_WORDS == len(words) == (4 + 35 * 28 + 16) // 4  # the C struct without its crc word
    assert low_cmd_crc(message) == firmware_crc(words)
    assert crc32_words([0]) == firmware_crc([0]) and crc32_words([0xDEADBEEF, 7]) == firmware_crc([0xDEADBEEF, 7])
    before = low_cmd_crc(message)
    message.motor_cmd[28].kd = 1.25
    assert low_cmd_crc(message) != before


def test_torso_imu_from_the_waist_joints_matches_the_models_torso_imu():
    robot = MujocoG1()
    robot.connect()
    try:
        data, waist = robot.data, list(WAIST_JOINTS)
        qpos = robot._index.qpos
        data.qpos[3:7] = [0.96, 0.1, -0.2, 0.15]
        data.qpos[3:7] /= np.linalg.norm(data.qpos[3:7])
        data.qpos[qpos[waist]] = [0.6, -0.3, 0.4]
        data.qvel[3:6] = [0.2, -0.4, 0.7]
        data.qvel[robot._index.qvel[waist]] = [1.1, -0.8, 0.5]
        mujoco.mj_forward(robot.model, data)
        state = robot.read_state()
        derived = torso_imu_from_waist(state.pelvis_imu, state.q, state.dq)
    finally:
        robot.disconnect()
    assert abs(abs(np.dot(derived.quaternion, state.torso_imu.quaternion)) - 1.0) < 1e-9
    np.testing.assert_allclose(derived.gyroscope, state.torso_imu.gyroscope, atol=1e-9)


def wait_for(condition, seconds: float = 5.0) -> None:
    deadline = time.monotonic() + seconds
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)


@pytest.fixture
def dds_robot():
    """The MuJoCo G1 behind Unitree DDS and the backend connected to it, on a domain of their own."""
    config = dds_config()
    sim = MujocoG1(realtime=True)
    sim.connect()
    bridge = SimBridge(sim, config).start()
    robot = UnitreeG1(config)
    robot.connect()
    yield sim, bridge, robot
    robot.disconnect()
    bridge.close()
    sim.disconnect()


def test_the_control_loop_stands_the_g1_over_dds_and_disconnect_leaves_it_damping(dds_robot):
    sim, bridge, robot = dds_robot
    state = robot.read_state()
    assert np.allclose(state.q, G1_JOINTS.default, atol=0.05) and isinstance(state.pelvis_imu, ImuState)  # sagging from it
    loop = ControlLoop(robot, BaselineController())
    start = time.perf_counter()
    for _ in range(100):
        loop.submit(C.default_command())
        result = loop.tick()
    assert 1.9 < time.perf_counter() - start < 5.0  # paced by the robot's clock: 50 Hz at most
    assert sim.sim.base_position()[2] > 0.7 and result.mode.value == "run"
    assert bridge.rejected == 0 and bridge.applied >= 90
    np.testing.assert_allclose(bridge.last_command.q, result.targets, atol=1e-5)  # float32 on the wire
    robot.disconnect()
    wait_for(lambda: np.all(bridge.last_command.kp == 0.0))
    assert np.all(bridge.last_command.kp == 0.0) and np.all(bridge.last_command.kd > 0.0)


def test_a_command_with_a_wrong_crc_is_dropped(dds_robot):
    _, bridge, robot = dds_robot
    participant = open_domain(robot.config)
    writer = DataWriter(participant, Topic(participant, idl.LOW_CMD_TOPIC, idl.LowCmd_))
    message = idl.LowCmd_()
    for motor in message.motor_cmd[:29]:
        motor.mode, motor.kp = 1, 500.0
    message.crc = low_cmd_crc(message) ^ 1
    writer.write(message)
    wait_for(lambda: bridge.rejected > 0)
    assert bridge.rejected == 1 and bridge.applied == 0 and bridge.last_command is None


def test_a_robot_that_stops_reporting_raises_instead_of_being_commanded_blind(dds_robot):
    _, bridge, robot = dds_robot
    robot.step(0.02)
    bridge.close()
    with pytest.raises(RobotStateTimeout, match="no rt/lowstate for"):
        for _ in range(10):
            robot.step(0.02)


def test_move_to_default_brings_the_joints_to_the_default_pose():
    config = dds_config()
    sim = MujocoG1(realtime=True)
    sim.connect()
    sim.model.opt.gravity[:] = 0.0  # weightless: the gantry a real robot hangs in while it gets into its pose
    bent = G1_JOINTS.default.copy()
    bent[[3, 9]] += 0.4  # knees; the stand-in holds its start pose until the first command
    bent[[15, 22]] -= 0.8  # shoulder pitch
    sim.data.qpos[sim._index.qpos] = bent
    robot = UnitreeG1(config)
    with SimBridge(sim, config):
        robot.connect()
        robot.step(0.5)
        assert np.abs(robot.read_state().q - G1_JOINTS.default).max() > 0.3
        move_to_default(robot, 1.0)
        # The shoulders trail the ramp by 0.1-0.2 rad at its end and settle within a few tenths of a
        # second; how far they have got after a fixed wait depends on how loaded the machine is.
        wait_for(lambda: np.abs(robot.read_state().q - G1_JOINTS.default).max() < 0.03, seconds=2.0)
        assert np.abs(robot.read_state().q - G1_JOINTS.default).max() < 0.03
        robot.disconnect()
    sim.disconnect()


def test_l2_and_b_stops_the_stand_up_half_way_with_the_motors_damping(dds_robot):
    _, bridge, robot = dds_robot
    bridge.remote_buttons = idl.BUTTON_L2 | idl.BUTTON_B
    wait_for(robot.estop_pressed)
    with pytest.raises(StandUpAborted, match="e-stop held on the robot"):
        move_to_default(robot, 2.0)
    wait_for(lambda: bridge.last_command is not None)
    assert bridge.applied == 1 and np.all(bridge.last_command.kp == 0.0)  # its one command: damping


def test_an_estop_from_the_bus_stops_the_stand_up_half_way_with_the_motors_damping(dds_robot):
    _, bridge, robot = dds_robot
    asked = iter([False] * 10 + [True] * 1000)  # the console's e-stop arrives 0.2 s into the ramp
    with pytest.raises(StandUpAborted, match=r"after 0\.20 s: operator e-stop"):
        move_to_default(robot, 2.0, estop_requested=lambda: next(asked))
    wait_for(lambda: bridge.last_command is not None and np.all(bridge.last_command.kp == 0.0))
    applied = bridge.applied
    time.sleep(0.1)
    # Ten ramp steps, then damping, then nothing. The bridge applies the newest command each physics
    # step, so a stalled bridge thread on a loaded machine may see two ramp steps as one.
    assert np.all(bridge.last_command.kp == 0.0) and bridge.applied == applied <= 11


@pytest.mark.parametrize("seconds", [0.0, -1.0, 0.5, float("nan"), float("inf")])
def test_a_stand_up_too_fast_or_not_finite_is_refused_before_anything_moves(dds_robot, seconds):
    _, bridge, robot = dds_robot
    applied = bridge.applied
    with pytest.raises(ValueError, match="at least 1.0 s"):
        move_to_default(robot, seconds)
    assert bridge.applied == applied


def test_the_robot_node_runs_the_dds_robot_without_simulator_ground_truth(dds_robot):
    from ulc_teleop.app.robot_node import NodeConfig, RobotNode
    from ulc_teleop.transport import messages as M
    from ulc_teleop.transport.bus import Bus

    sim, _, robot = dds_robot
    with Bus() as bus:
        states = bus.latest("state")
        node = RobotNode(bus, robot, BaselineController(), NodeConfig(camera_fps=15.0))
        assert node.config.camera_fps == 0.0  # no simulator to render the head cameras
        start = time.perf_counter()
        node.run(seconds=0.5)  # realtime by default: on a real backend its step paces, nothing else
        assert time.perf_counter() - start < 2.0
        events = []
        safety = bus.subscribe("safety", events.append)
        node.loop.submit(C.default_command())  # a fresh operator stream: out of the watchdog's HOLD
        assert node.tick().mode.value == "run"
        bus.publish("request", M.ControlRequest(action="reset", stamp=time.time()))  # standing: nothing to re-arm
        wait_for(lambda: bool(node._requests))
        assert node.tick().mode.value == "run"
        bus.publish("request", M.ControlRequest(action="estop", stamp=time.time()))
        wait_for(lambda: bool(node._requests))
        node.run(seconds=0.1)
        assert node.loop.safety.mode.value == "damp"
        bus.publish("request", M.ControlRequest(action="reset", stamp=time.time()))  # on a real robot: re-arm only
        wait_for(lambda: bool(node._requests))
        node.tick()
        assert node.loop.safety.mode.value != "damp" and node.loop.safety.config.rearm_ramp_seconds > 0
        # one re-arm, the one out of DAMP: none ramped the stiffness under the standing robot
        def estop_and_rearms() -> list[str]:
            return [e.kind for e in events if e.kind in ("estop", "rearm")]

        wait_for(lambda: estop_and_rearms() == ["estop", "rearm"])
        assert estop_and_rearms() == ["estop", "rearm"]
        safety.undeclare()
        node.close()
        state = states.wait(2.0)
    assert state is not None and state.base_pos is None and state.object_poses is None and state.joint_targets is not None
    assert abs(state.root_height - sim.sim.base_position()[2]) < 0.03  # the kinematic estimate, not the sim's truth
    from ulc_teleop.recording.features import state_vector

    assert np.all(np.isfinite(state_vector(state)))  # what a recorder stores from the real robot


def test_real_headless_publishes_the_head_camera_and_sigterm_leaves_the_robot_damping(write_video):
    from ulc_teleop.transport.bus import Bus, free_local_endpoint

    config = dds_config()
    sim = MujocoG1(realtime=True)
    sim.connect()
    sim.model.opt.gravity[:] = 0.0  # in its gantry: it stays up while the node holds it
    camera = write_video("head.avi", frames=300, fps=30.0, slices=((0, 0, 255), (255, 0, 0)))  # BGR: red | blue
    endpoint = free_local_endpoint()
    with SimBridge(sim, config) as bridge, Bus(listen=[endpoint]) as bus:
        frames = bus.latest("camera/right")
        process = subprocess.Popen([sys.executable, "-m", "ulc_teleop.cli", "real", "--interface", "lo", "--domain",
                                    str(config.domain_id), "--headless", "--controller", "baseline", "--stand-seconds", "1.0",
                                    "--camera", camera, "--connect", endpoint],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            wait_for(lambda: bridge.applied > 60, seconds=60.0)  # past the stand ramp, the node commanding
            assert bridge.applied > 60 and np.all(bridge.last_command.kp > 0.0)
            frame = frames.wait(10.0)
            assert frame is not None and frame.image[150:, 200:].mean(axis=(0, 1))[2] > 200  # the right eye: blue
            process.send_signal(signal.SIGTERM)
            output, _ = process.communicate(timeout=30)
        finally:
            process.kill()
        wait_for(lambda: np.all(bridge.last_command.kp == 0.0))
        assert np.all(bridge.last_command.kp == 0.0), output
    sim.disconnect()


def test_l2_and_b_on_the_robots_remote_is_an_e_stop(dds_robot):
    _, bridge, robot = dds_robot
    events = []
    loop = ControlLoop(robot, BaselineController(), SafetyLayer(on_event=events.append))
    for _ in range(10):
        loop.submit(C.default_command())
        assert loop.tick().mode is Mode.RUN
    bridge.remote_buttons = idl.BUTTON_L2  # L2 alone: nothing
    wait_for(robot.estop_pressed, seconds=0.2)
    assert not robot.estop_pressed() and loop.tick().mode is Mode.RUN
    bridge.remote_buttons = idl.BUTTON_L2 | idl.BUTTON_B
    wait_for(robot.estop_pressed)
    loop.submit(C.default_command())
    assert loop.tick().mode is Mode.DAMP and events[-1].kind == "robot_estop"
    wait_for(lambda: np.all(bridge.last_command.kp == 0.0))
    assert np.all(bridge.last_command.kp == 0.0)


def test_the_dds_stand_in_publishes_on_whole_physics_steps_only():
    sim = MujocoG1(realtime=True)
    sim.connect()
    with pytest.raises(ValueError, match="whole number of physics steps"):
        SimBridge(sim, dds_config(), state_period=0.002)  # the 500 Hz of the robot's board: not a 5 ms step
    assert SimBridge(sim, dds_config()).state_period == sim.dt
    sim.disconnect()
