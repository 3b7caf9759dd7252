"""The robot node's camera thread: frames come from pose snapshots without blocking the control loop."""

from __future__ import annotations

import threading

import numpy as np

from ulc_teleop.app.robot_node import NodeConfig, RobotNode
from ulc_teleop.controller.baseline import BaselineController
from ulc_teleop.robots.mujoco_backend import MujocoG1
from ulc_teleop.transport.bus import Bus


def test_camera_thread_publishes_stereo_frames_of_the_snapshotted_pose():
    robot = MujocoG1()
    robot.connect()
    frames: dict[str, list] = {"camera/left": [], "camera/right": []}
    arrived = threading.Event()
    with Bus() as bus:
        for topic in frames:
            bus.subscribe(topic, lambda f, t=topic: (frames[t].append(f), len(frames["camera/right"]) >= 3 and arrived.set()))
        node = RobotNode(bus, robot, BaselineController(), NodeConfig(camera_fps=25.0, render_thread=True))
        try:
            node.run(seconds=2.0, realtime=True)  # a frame due every other tick
            assert arrived.wait(20.0), "no frames from the camera thread"
        finally:
            node.close()
            robot.disconnect()
    left, right = frames["camera/left"], frames["camera/right"]
    assert len(left) + node._camera_worker.skipped >= 49  # every due frame rendered or skipped
    pairs = {f.index: f for f in left}
    for frame in right:
        assert frame.index in pairs and pairs[frame.index].time == frame.time  # both eyes of one snapshot
        assert abs(frame.time * 50 - round(frame.time * 50)) < 1e-6  # stamped with the tick it was taken at
    image = left[-1].image
    assert image.shape == (240, 320, 3) and float(image.std()) > 1.0  # a rendering, not a blank frame
    assert np.all(np.diff([f.time for f in left]) > 0)


def test_closing_the_node_leaves_the_motors_damping():
    robot = MujocoG1()
    robot.connect()
    with Bus() as bus:
        node = RobotNode(bus, robot, BaselineController(), NodeConfig(camera_fps=0.0))
        node.run(seconds=0.1, realtime=False)
        assert np.all(robot.model.actuator_biasprm[:, 1] < 0.0)  # stiff while running
        node.close()
    assert np.all(robot.model.actuator_biasprm[:, 1] == 0.0) and np.all(robot.model.actuator_biasprm[:, 2] < 0.0)
    robot.disconnect()


def test_a_reset_pose_keeps_the_sim_in_real_time_and_its_cameras_and_status_flowing():
    import time

    from ulc_teleop.transport import messages as M

    robot = MujocoG1()
    robot.connect()
    with Bus() as bus:
        frames, statuses = bus.latest("camera/left"), bus.latest("controller")
        node = RobotNode(bus, robot, BaselineController(), NodeConfig(camera_fps=10.0, camera_size=(64, 48)))
        node.run(seconds=2.0, realtime=False)  # two seconds on the sim clock, then the keyframe takes it back to 0
        bus.publish("request", M.ControlRequest(action="reset", stamp=time.time()))
        deadline = time.monotonic() + 5.0
        while not node._requests and time.monotonic() < deadline:
            time.sleep(0.01)
        seen_frames, seen_status = frames.count, statuses.count
        start = time.perf_counter()
        node.run(seconds=1.0, realtime=True)
        wall = time.perf_counter() - start
        node.close()
    robot.disconnect()
    assert node.loop.state.time < 1.1  # the reset happened: the clock started again
    assert wall > 0.9  # paced: not racing through the two seconds the clock went back
    assert frames.count - seen_frames >= 8 and statuses.count > seen_status  # nothing waits for the old clock


def test_a_glitched_reading_damps_the_node_without_ending_it():
    import time

    from ulc_teleop.controller.safety import Mode

    robot = MujocoG1()
    robot.connect()
    with Bus() as bus:
        states, safety = bus.latest("state"), bus.latest("safety")
        node = RobotNode(bus, robot, BaselineController(), NodeConfig(camera_fps=0.0))
        node.run(seconds=0.2, realtime=False)
        assert states.wait(5.0, after=9) is not None  # the run's 10 states delivered (the bus is asynchronous)
        published = states.count
        step = robot.step

        def glitched(dt):
            state = step(dt)
            state.q[3] = np.nan
            return state

        robot.step = glitched
        node.tick()  # a state message cannot carry a NaN: before, this raised and the node died
        robot.step = step
        assert safety.wait(5.0) is not None and safety.message.kind == "non_finite_state"
        time.sleep(0.3)  # time for a state, had one been published, to arrive
        assert node.loop.safety.mode is Mode.DAMP and states.count == published
        node.run(seconds=0.1, realtime=False)  # damping, and still publishing
        assert node.loop.safety.mode is Mode.DAMP and states.count > published
        node.close()
    robot.disconnect()


def test_after_a_reset_pose_a_stopped_stream_holds_the_robot():
    import time

    from ulc_teleop.controller import commands as C
    from ulc_teleop.controller.safety import Mode
    from ulc_teleop.transport import messages as M

    robot = MujocoG1()
    robot.connect()
    with Bus() as bus:
        node = RobotNode(bus, robot, BaselineController(), NodeConfig(camera_fps=0.0))
        walk = C.default_command()
        walk[C.index("vx")] = 0.4
        for seq in range(100):  # 2 s of a walking stream on the sim clock
            bus.publish("cmd", M.Command(values=walk, seq=seq, operator_stamp=time.time(), stamp=time.time()))
            assert node.wait_for_command(seq + 1, 5.0)  # each one reaches the node before its tick
            node.tick()
        bus.publish("request", M.ControlRequest(action="reset", stamp=time.time()))
        deadline = time.monotonic() + 5.0
        while not node._requests and time.monotonic() < deadline:
            time.sleep(0.01)
        result = None
        for _ in range(25):  # 0.5 s with no commands after the keyframe took the clock back to 0
            result = node.tick()
        node.close()
    robot.disconnect()
    assert result.mode is Mode.HOLD and result.command[C.index("vx")] == 0.0


def test_the_node_follows_one_command_source_and_says_when_another_is_ignored_or_taken_over():
    """Two consoles on one bus do not take turns at the motors; the second takes over once the first is silent."""
    import time

    from ulc_teleop.controller import commands as C
    from ulc_teleop.transport import messages as M

    robot = MujocoG1()
    robot.connect()
    events = []
    with Bus() as bus:
        safety = bus.subscribe("safety", events.append)
        node = RobotNode(bus, robot, BaselineController(), NodeConfig(camera_fps=0.0))
        vx = C.index("vx")
        first, second = M.new_source("console"), M.new_source("console")
        assert first != second

        def send(source: str, speed: float, seq: int) -> None:
            values = C.default_command()
            values[vx] = speed
            bus.publish("cmd", M.Command(values=values, seq=seq, stamp=time.time(), operator_stamp=time.time(), source=source))

        send(first, 0.1, 0)
        assert node.wait_for_command(1, 5.0)
        for seq in range(1, 40):  # both stream, interleaved
            send(second, 0.4, seq)
            send(first, 0.1, seq)
            assert node.wait_for_command(seq + 1, 5.0)
            result = node.tick()
            assert result.command[vx] <= 0.1 + 1e-9  # never the second stream's 0.4
        assert node._commands.followed == first
        time.sleep(node.config.safety.watchdog_seconds + 0.1)  # the first console closes
        taken = node._commands.count
        send(second, 0.4, 40)
        assert node.wait_for_command(taken + 1, 5.0) and node._commands.followed == second
        node.tick()
        deadline = time.monotonic() + 5.0
        while len(events) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        node.close()
        safety.undeclare()
    robot.disconnect()
    reports = [e.detail for e in events if e.kind == "command_source"]
    assert reports == [f"commands from {second} ignored: following {first}", f"now following {second} ({first} went silent)"]


def test_an_estop_sent_before_the_node_ticks_is_seen_by_estop_requested():
    """What the real robot's stand-up polls: the node is built, on the bus, not ticking yet."""
    import time

    from ulc_teleop.transport import messages as M

    robot = MujocoG1()
    robot.connect()
    with Bus() as bus:
        node = RobotNode(bus, robot, BaselineController(), NodeConfig(camera_fps=0.0))
        assert not node.estop_requested()
        bus.publish("request", M.ControlRequest(action="rearm", stamp=time.time()))
        bus.publish("request", M.ControlRequest(action="estop", stamp=time.time()))
        deadline = time.monotonic() + 5.0
        while not node.estop_requested() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert node.estop_requested()
        node.close()
    robot.disconnect()
