"""The real robot's head camera: OpenCV sources (video files and image sequences standing in
for the camera's stream, read by the same capture code) split, converted, paced and published."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from ulc_teleop.app.camera_node import STATE_STALE_SECONDS, CameraNode
from ulc_teleop.app.robot_node import NodeConfig, RobotNode
from ulc_teleop.controller.baseline import BaselineController
from ulc_teleop.robots.head_camera import CameraSpec, HeadCamera
from ulc_teleop.robots.mujoco_backend import MujocoG1
from ulc_teleop.transport.bus import Bus, free_local_endpoint

RED, BLUE, GREEN = (0, 0, 255), (255, 0, 0), (0, 255, 0)  # OpenCV's BGR


def collect(camera: HeadCamera, size: tuple[int, int]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    pairs = []
    camera.start(lambda left, right, read_at: pairs.append((left, right, read_at)), size)
    deadline = time.monotonic() + 10.0
    while camera.running and time.monotonic() < deadline:
        time.sleep(0.01)
    camera.close()
    return pairs


def test_a_side_by_side_stream_is_split_into_rgb_eyes_and_played_at_its_frame_rate(write_video):
    source = write_video("stereo.avi", frames=12, fps=20.0, slices=(RED, BLUE))
    camera = HeadCamera(CameraSpec(source)).open()
    pairs = collect(camera, size=(64, 48))
    assert len(pairs) == 11 and camera.frames_read == 12  # the first, read by open(), only proved the source
    left, right, _ = pairs[5]
    assert left.shape == right.shape == (48, 64, 3) and left.dtype == np.uint8
    assert left[40:, 40:].mean(axis=(0, 1))[0] > 200 and left[40:, 40:].mean(axis=(0, 1))[2] < 50  # red, in RGB
    assert right[40:, 40:].mean(axis=(0, 1))[2] > 200 and right[40:, 40:].mean(axis=(0, 1))[0] < 50  # blue
    brightness = [pair[0][:4, :4].mean() for pair in pairs]
    assert np.all(np.diff(brightness) > 0)  # every frame once, in order
    read_at = np.array([pair[2] for pair in pairs])
    assert 0.8 * 10 / 20.0 < read_at[-1] - read_at[0] < 10 / 20.0 + 1.0  # a file plays back in real time, as a camera would
    assert isinstance(camera.error, ConnectionError) and "stopped delivering frames after 12" in str(camera.error)


def test_two_cameras_give_one_eye_each(write_video):
    left_source = write_video("left.avi", frames=5, fps=30.0, slices=(GREEN,))
    right_source = write_video("right.avi", frames=5, fps=30.0, slices=(RED,))
    pairs = collect(HeadCamera(CameraSpec(left_source, right_source=right_source)).open(), size=(80, 30))
    assert len(pairs) == 4
    left, right, _ = pairs[2]
    assert left.shape == (30, 80, 3) and left[20:, 20:].mean(axis=(0, 1))[1] > 200  # green
    assert right[20:, 20:].mean(axis=(0, 1))[0] > 200  # red


def test_a_camera_that_cannot_be_opened_says_which(tmp_path):
    with pytest.raises(ConnectionError, match="cannot open .*no_such_camera"):
        HeadCamera(CameraSpec(str(tmp_path / "no_such_camera.avi"))).open()
    with pytest.raises(RuntimeError, match="open"):
        HeadCamera(CameraSpec("unused")).start(lambda *pair: None, (64, 48))


def test_a_side_by_side_frame_of_odd_width_is_refused(tmp_path):
    for index in range(2):
        cv2.imwrite(str(tmp_path / f"frame_{index:03d}.png"), np.full((20, 33, 3), 128, np.uint8))
    with pytest.raises(ValueError, match="even width, got 33"):
        HeadCamera(CameraSpec(str(tmp_path / "frame_%03d.png"))).open()


def test_the_camera_node_publishes_at_its_rate_stamped_in_the_robots_time_while_the_robot_runs(write_video):
    camera = HeadCamera(CameraSpec(write_video("stereo.avi", frames=120, fps=30.0, slices=(RED, BLUE)))).open()
    robot = MujocoG1()
    robot.connect()
    frames = {"camera/left": [], "camera/right": []}
    lock = threading.Lock()
    with Bus() as bus:
        for topic in frames:
            bus.subscribe(topic, lambda f, t=topic: (lock.acquire(), frames[t].append(f), lock.release()))
        robot_node = RobotNode(bus, robot, BaselineController(), NodeConfig(camera_fps=0.0))
        camera_node = CameraNode(bus, camera, fps=10.0, jpeg_quality=None).start()
        try:
            time.sleep(0.3)  # no robot state yet: nothing to stamp frames with
            assert camera_node.published == 0 and camera_node.unstamped > 0
            ran_from = time.monotonic()
            robot_node.run(seconds=1.0, realtime=True)
            time.sleep(STATE_STALE_SECONDS + 0.1)  # the robot stopped: its last state goes stale, and frames stop
            fresh_for = time.monotonic() - ran_from - 0.1  # wall time with a fresh state (a loaded machine: > 1.5 s)
            published = camera_node.published
            time.sleep(0.4)
            assert camera_node.published == published and camera.running
        finally:
            robot_node.close()
            camera_node.close()
            robot.disconnect()
        time.sleep(0.2)
    assert not camera.running
    left, right = frames["camera/left"], frames["camera/right"]
    assert abs(len(left) - 10 * fresh_for) <= 3  # 10 a second of a 30 fps camera, while the robot's state was fresh
    assert [f.index for f in left] == [f.index for f in right] == list(range(len(left)))
    assert all(a.time == b.time for a, b in zip(left, right, strict=True))  # both eyes of one read
    times = np.array([f.time for f in left])
    # robot time, about 0.1 s apart (give or take a tick: each is mapped through the last state's arrival)
    assert -0.05 < times[0] < 0.2 and times[-1] < 1.0 + STATE_STALE_SECONDS + 0.05 and np.all(np.diff(times) > 0.05)
    assert left[3].image.shape == (240, 320, 3)  # the node's frame size
    assert left[3].image[200:, 200:].mean(axis=(0, 1))[0] > 200 and right[3].image[200:, 200:].mean(axis=(0, 1))[2] > 200


def test_head_camera_command_publishes_from_another_process_beside_a_running_robot(write_video):
    source = write_video("stereo.avi", frames=240, fps=30.0, slices=(RED, BLUE))
    endpoint = free_local_endpoint()
    robot = MujocoG1()
    robot.connect()
    with Bus(listen=[endpoint]) as bus:
        frames = bus.latest("camera/left")
        robot_node = RobotNode(bus, robot, BaselineController(), NodeConfig(camera_fps=0.0))
        process = subprocess.Popen([sys.executable, "-m", "ulc_teleop.cli", "head-camera", "--camera", source,
                                    "--connect", endpoint, "--fps", "5", "--size", "96x64", "--seconds", "6"],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            start = time.monotonic()
            while frames.message is None and time.monotonic() - start < 30.0 and process.poll() is None:
                robot_node.run(seconds=0.2, realtime=True)
            robot_node.run(seconds=0.5, realtime=True)
            frame = frames.message
            output, _ = process.communicate(timeout=30)
        finally:
            process.kill()
            robot_node.close()
            robot.disconnect()
    assert frame is not None, output
    assert frame.image.shape == (64, 96, 3) and frame.image[40:, 60:].mean(axis=(0, 1))[0] > 200  # the left eye: red
    assert 0.0 < frame.time < robot_node.loop.state.time  # stamped in the robot's time
    assert process.returncode == 0 and "stereo frames published" in output, output


def test_head_camera_command_says_what_is_wrong(tmp_path):
    result = subprocess.run([sys.executable, "-m", "ulc_teleop.cli", "head-camera", "--camera", str(tmp_path / "video7")],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 1 and "cannot open" in result.stderr
