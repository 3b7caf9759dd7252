"""Recording LeRobot datasets: round trip, append, bus sampling, crash safety (kill -9) and a full disk.

Small on purpose (64x48 images, a few frames per episode): a training job may
share the CPU.
"""

from __future__ import annotations

import contextlib
import errno
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
import typing
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # before huggingface_hub is imported

import numpy as np
import pytest

import ulc_teleop
from ulc_teleop.controller import commands
from ulc_teleop.controller.frames import torso_yaw_roll_pitch
from ulc_teleop.recording import features as F
from ulc_teleop.recording.recorder import (
    DEFAULT_TASK,
    SIDECAR,
    BusRecorder,
    DiskFullError,
    Recorder,
    RecordingError,
    latest_commit,
    read_sidecar,
    recording_in_progress,
    uncommitted,
)
from ulc_teleop.robots.g1.joints import G1_JOINTS
from ulc_teleop.transport.bus import Bus, free_local_endpoint
from ulc_teleop.transport.messages import CameraFrame, Command, ControlRequest, EpisodeControl, RobotState, SafetyMode

REPO = Path(ulc_teleop.__file__).resolve().parents[1]
REPO_ID = "test/ulc_teleop"
SIZE = (64, 48)  # width, height
VCODEC = "libsvtav1"  # the default; explicit so an "auto" pick never needs a GPU
CODEC_TOLERANCE = 8.0  # mean absolute grey-level error of a decoded frame


@pytest.fixture(autouse=True, scope="module")
def _arrow_cache_in_tmp(tmp_path_factory):
    """Loading a dataset caches an Arrow copy of it under ~/.cache/huggingface/datasets; keep test copies in tmp."""
    import datasets.config

    previous = datasets.config.HF_DATASETS_CACHE
    datasets.config.HF_DATASETS_CACHE = tmp_path_factory.mktemp("arrow_cache")
    yield
    datasets.config.HF_DATASETS_CACHE = previous


# ---- synthetic robot data ------------------------------------------------------------------------------


def _unit_quaternion(rng) -> np.ndarray:
    q = np.array([1.0, 0.0, 0.0, 0.0]) + 0.1 * rng.normal(size=4)
    return q / np.linalg.norm(q)


def make_state(tick: int, rng, time_s: float | None = None, stamp: float | None = None, mode: str = "run") -> RobotState:
    height = 0.7 + 0.05 * rng.random()
    return RobotState(
        tick=tick, time=tick * 0.02 if time_s is None else time_s,
        q=rng.normal(size=29), dq=rng.normal(size=29), tau_est=rng.normal(size=29),
        pelvis_quat=_unit_quaternion(rng), pelvis_gyro=rng.normal(size=3), pelvis_accel=[0.0, 0.0, 9.81],
        torso_quat=_unit_quaternion(rng), torso_gyro=rng.normal(size=3), stamp=time.time() if stamp is None else stamp,
        base_pos=[0.1, 0.2, height], base_quat=[1.0, 0.0, 0.0, 0.0], base_lin_vel=[0.0, 0.0, 0.0], root_height=height,
        joint_targets=rng.normal(size=29), command=rng.normal(size=commands.DIM), mode=mode,
    )


def make_image(frame: int, camera: int = 0, size=SIZE) -> np.ndarray:
    """A smooth moving pattern (codec-friendly, different every frame and per camera)."""
    width, height = size
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    channels = [128 + 100 * np.sin(x / 7 + frame / 2 + camera), 128 + 100 * np.cos(y / 5 - frame / 3),
                128 + 90 * np.sin((x + y) / 9 + frame / 4 + 2 * camera)]
    return np.clip(np.stack(channels, -1), 0, 255).astype(np.uint8)


def record_episode(recorder: Recorder, frames: int, rng, task: str, success: bool | None = None, first_tick: int = 0):
    """Record one episode; returns what went in (states, images, latencies)."""
    recorder.start_episode(task)
    states, lefts, rights, latencies = [], [], [], []
    for i in range(frames):
        state = make_state(first_tick + i, rng, time_s=(first_tick + i) / recorder.fps,
                           mode=F.CONTROL_MODES[i // 3 % len(F.CONTROL_MODES)])  # run, then hold, then damp
        left, right = make_image(first_tick + i, 0), make_image(first_tick + i, 1)
        latency = None if i == 0 else 0.001 * i
        recorder.add_frame(state, left, right, latency)
        states.append(state), lefts.append(left), rights.append(right), latencies.append(latency)
    if success is not None:
        recorder.mark(success)
    index = recorder.save_episode()
    return index, states, lefts, rights, latencies


def load(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(REPO_ID, root=root)


def to_hwc_uint8(tensor) -> np.ndarray:
    return np.clip(np.round(tensor.numpy().transpose(1, 2, 0) * 255), 0, 255).astype(np.uint8)


def wait_until(condition, timeout: float, poll: float = 0.02, step=None) -> bool:
    """Poll ``condition``; ``step()`` (e.g. ticking a robot node) runs instead of sleeping when given."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        step() if step is not None else time.sleep(poll)
    return True


# ---- schema ------------------------------------------------------------------------------------------------


def test_features_follow_the_command_layout_and_joint_table():
    features = F.dataset_features((320, 240))
    assert features["action"]["names"] == list(commands.FIELDS) and features["action"]["shape"] == (commands.DIM,)
    assert features["control.joint_targets"]["names"] == list(G1_JOINTS.names)
    assert list(F.CONTROL_MODES) == list(typing.get_args(SafetyMode)) == ["run", "hold", "damp"]
    assert features["control.mode"]["names"] == ["mode"]  # LeRobot's names label dimensions
    from lerobot.configs.types import FeatureType
    from lerobot.utils.constants import ACTION
    from lerobot.utils.feature_utils import dataset_to_policy_features

    outputs = [key for key, feature in dataset_to_policy_features(features).items() if feature.type is FeatureType.ACTION]
    assert outputs == [ACTION]  # a policy trained on these datasets outputs the ULC command alone
    names = features["observation.state"]["names"]
    assert len(names) == F.STATE_DIM == 29 + 29 + 4 + 3 + 1 + 3
    assert names[:29] == [f"{j}.q" for j in G1_JOINTS.names] and names[29:58] == [f"{j}.dq" for j in G1_JOINTS.names]
    assert names[F.ROOT_HEIGHT] == "root_height" and names[F.TORSO] == ["torso_yaw", "torso_roll", "torso_pitch"]
    for camera in ("head_left", "head_right"):
        assert features[f"observation.images.{camera}"] == {"dtype": "video", "shape": (240, 320, 3), "names": ["height", "width", "channels"]}
    assert not any("image" in key for key in features if not key.startswith("observation.images"))  # LeRobot treats those as images

    rng = np.random.default_rng(1)
    state = make_state(3, rng)
    vector = F.state_vector(state)
    assert vector.dtype == np.float32 and vector.shape == (F.STATE_DIM,)
    np.testing.assert_array_equal(vector[F.Q], np.float32(state.q))
    np.testing.assert_array_equal(vector[F.PELVIS_QUAT], np.float32(state.pelvis_quat))
    assert vector[F.ROOT_HEIGHT] == np.float32(state.root_height)
    np.testing.assert_array_equal(vector[F.TORSO], np.float32(torso_yaw_roll_pitch(state.pelvis_quat, state.torso_quat)))
    latency, known = F.latency_values(float("nan"))
    assert latency[0] == 0.0 and known[0] == 0


# ---- round trip and append ------------------------------------------------------------------------------------


def test_round_trip_two_episodes_then_append(tmp_path):
    root = tmp_path / "ds"
    rng = np.random.default_rng(0)
    controller = {"name": "ulc", "policy_version": "test-1"}
    with Recorder(root, REPO_ID, fps=30, image_size=SIZE, vcodec=VCODEC, controller_info=controller) as recorder:
        first = record_episode(recorder, 6, rng, "pick the cube", success=True)
        second = record_episode(recorder, 9, rng, "wave", success=False, first_tick=100)
        assert (first[0], second[0]) == (0, 1) and recorder.num_episodes == 2

    dataset = load(root)
    assert dataset.num_episodes == 2 and dataset.num_frames == 15 and dataset.fps == 30
    assert dataset.meta.robot_type == "unitree_g1_29dof"
    assert read_sidecar(root)["control_modes"] == ["run", "hold", "damp"]  # what control.mode's values mean
    raw = dataset.hf_dataset.with_format(None)  # python floats: float64 columns exactly as stored
    position = 0
    for index, states, lefts, rights, latencies in (first, second):
        for i, state in enumerate(states):
            item = dataset[position]
            assert int(item["episode_index"]) == index and int(item["frame_index"]) == i
            np.testing.assert_array_equal(item["observation.state"].numpy(), F.state_vector(state))
            np.testing.assert_array_equal(item["action"].numpy(), np.float32(state.command))
            np.testing.assert_array_equal(item["control.joint_targets"].numpy(), np.float32(state.joint_targets))
            assert int(item["control.mode"]) == F.CONTROL_MODES.index(state.mode)
            assert raw[position]["timing.robot_time"] == state.time  # float64, exact
            assert float(item["timing.command_latency"]) == np.float32(latencies[i] or 0.0)
            assert int(item["timing.command_latency_known"]) == (latencies[i] is not None)
            for key, images in (("observation.images.head_left", lefts), ("observation.images.head_right", rights)):
                decoded = to_hwc_uint8(item[key])
                error = np.mean(np.abs(decoded.astype(float) - images[i]))
                assert error < CODEC_TOLERANCE, f"{key} frame {position}: mean error {error:.1f}"
            position += 1
    assert dataset[0]["task"] == "pick the cube" and dataset[6]["task"] == "wave"

    sidecar = read_sidecar(root)
    assert sidecar["controller"] == controller
    assert [sidecar["episodes"][k]["success"] for k in ("0", "1")] == [True, False]
    assert sidecar["episodes"]["1"]["frames"] == 9 and sidecar["episodes"]["1"]["controller"] == controller

    # Appending: same root and repo id, settings taken from the dataset.
    with Recorder(root, REPO_ID) as recorder:
        assert (recorder.fps, recorder.image_size, recorder.vcodec) == (30, SIZE, VCODEC)
        third = record_episode(recorder, 4, rng, "pick the cube", first_tick=200)
    assert third[0] == 2
    dataset = load(root)
    assert dataset.num_episodes == 3 and dataset.num_frames == 19
    np.testing.assert_array_equal(dataset[0]["observation.state"].numpy(), F.state_vector(first[1][0]))
    np.testing.assert_array_equal(dataset[15]["action"].numpy(), np.float32(third[1][0].command))
    assert read_sidecar(root)["episodes"]["2"]["success"] is None
    assert uncommitted(root) == []

    with pytest.raises(ValueError, match="fps"):
        Recorder(root, REPO_ID, fps=15)
    with pytest.raises(ValueError, match="encoded with"):
        Recorder(root, REPO_ID, vcodec="h264")


def test_discard_mark_after_save_and_bad_input(tmp_path):
    root = tmp_path / "ds"
    rng = np.random.default_rng(2)
    with Recorder(root, REPO_ID, image_size=SIZE, vcodec=VCODEC) as recorder:
        with pytest.raises(RecordingError, match="another recorder"):
            Recorder(root, REPO_ID)  # one writer per dataset (a lock the kernel drops even on kill -9)
        assert recording_in_progress(root)
        recorder.start_episode("thrown away")
        for i in range(3):
            recorder.add_frame(make_state(i, rng), make_image(i), make_image(i, 1), 0.01)
        recorder.discard_episode()
        assert not recorder.recording
        record_episode(recorder, 3, rng, "kept")
        recorder.mark(True)  # between episodes: labels the last saved one
        recorder.start_episode("resized")
        state = make_state(0, rng)
        recorder.add_frame(state, make_image(0, size=(128, 96)), make_image(0, 1, size=(128, 96)))  # resized to 64x48
        with pytest.raises(ValueError, match="root_height"):
            recorder.add_frame(RobotState(**{**{f: getattr(state, f) for f in state.__struct_fields__}, "root_height": None}),
                               make_image(1), make_image(1, 1))
        assert recorder.episode_frames == 1
        recorder.save_episode()
    assert not recording_in_progress(root)
    dataset = load(root)
    assert dataset.num_episodes == 2 and dataset.num_frames == 4
    assert dataset[0]["task"] == "kept"
    assert read_sidecar(root)["episodes"]["0"]["success"] is True


def test_auto_codec_is_refused(tmp_path):
    with pytest.raises(ValueError, match="GPU"):
        Recorder(tmp_path / "ds", REPO_ID, vcodec="auto")


# ---- the bus -------------------------------------------------------------------------------------------------


class FakeRobot(threading.Thread):
    """Publishes state and commands at 50 Hz and both head cameras at 30 Hz, paced to wall time."""

    def __init__(self, bus: Bus, camera_hz: float = 30.0, cameras: bool = True):
        super().__init__(daemon=True)
        self.bus, self.camera_hz, self.cameras = bus, camera_hz, cameras
        self.rng = np.random.default_rng(5)
        self.published: dict[float, RobotState] = {}
        self.halt = threading.Event()

    def run(self) -> None:
        start, tick, next_camera = time.perf_counter(), 0, 0.0
        while not self.halt.is_set():
            t = tick * 0.02
            now = time.time()
            self.bus.publish("cmd", Command(values=commands.default_command(), seq=tick, stamp=now - 0.002, operator_stamp=now - 0.005))
            state = make_state(tick, self.rng, time_s=t, stamp=now)
            self.published[t] = state
            self.bus.publish("state", state)
            if self.cameras and t >= next_camera - 1e-9:
                next_camera = t + 1.0 / self.camera_hz
                for c, topic in enumerate(("camera/left", "camera/right")):
                    self.bus.publish(topic, CameraFrame.from_image(make_image(tick, c), index=tick, time=t, stamp=now))
            tick += 1
            lag = tick * 0.02 - (time.perf_counter() - start)
            if lag > 0:
                time.sleep(lag)


def send_control(bus: Bus, action: str, done, task: str | None = None, timeout: float = 20.0, step=None,
                 resend_after: float = 1.5) -> None:
    """Publish an episode control until ``done()``: the first puts on a fresh connection can be lost.

    Each put is re-sent after ``resend_after`` seconds without effect; a stop that saves must wait
    longer than the save, or the resent stop lands after it ("stop while not recording: ignored").
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        bus.publish("episode", EpisodeControl(action=action, stamp=time.time(), task=task))
        if wait_until(done, resend_after, step=step):
            return
    pytest.fail(f"episode {action!r} had no effect within {timeout} s")


@pytest.mark.timeout(120)
def test_the_recorder_reports_what_it_saved_what_it_could_not_and_when_it_stopped(tmp_path):
    from ulc_teleop.ui.operator import Operator

    root = tmp_path / "ds"
    endpoint = free_local_endpoint()
    with Bus(listen=[endpoint]) as robot_bus, Bus(connect=[endpoint]) as recorder_bus:
        operator = Operator(robot_bus)  # the console's view of the recorder: its status, nothing else
        recorder = Recorder(root, REPO_ID, image_size=SIZE, vcodec=VCODEC, min_free_bytes=0)
        bus_recorder = BusRecorder(recorder_bus, recorder).start()
        robot = FakeRobot(robot_bus, cameras=False)
        robot.start()

        def reported(check) -> bool:
            return wait_until(lambda: (status := operator.recorder()) is not None and check(status), 20)

        try:
            assert reported(lambda s: s.repo_id == REPO_ID and s.episodes == 0 and not s.recording)
            # A robot without a head camera: states arrive, no frame can be recorded, the stop saves nothing.
            send_control(robot_bus, "start", operator.is_recording, task="blind")
            assert reported(lambda s: s.last_event == "frame not recorded: no camera frames received yet")
            send_control(robot_bus, "stop", lambda: not operator.is_recording())
            assert reported(lambda s: "before any frame was recorded (no camera frames received yet): nothing saved"
                            in s.last_event and s.episodes == 0)
            robot.cameras = True
            send_control(robot_bus, "start", operator.is_recording, task="seen")
            assert reported(lambda s: s.episode_frames >= 10)
            send_control(robot_bus, "stop", lambda: (s := operator.recorder()) is not None and s.episodes == 1,
                         timeout=60.0, resend_after=30.0)  # the connection is up: the stop is not lost, the save may be slow
            assert operator.recorder().last_event.startswith("episode 0 saved (")
            # The disk fills mid-episode: the recorder stops, and says so until someone looks.
            send_control(robot_bus, "start", operator.is_recording, task="no room")
            recorder.min_free_bytes = 1 << 60
            assert reported(lambda s: s.failed and not s.recording and s.episodes == 1)
            assert "stopped: " in operator.recorder().last_event and "free" in operator.recorder().last_event
            time.sleep(2.5)
            assert operator.recorder().failed  # its last word stays, however old
        finally:
            robot.halt.set()
            robot.join()
            bus_recorder.stop()
            recorder.close()
            operator.stop()
    assert isinstance(bus_recorder.error, DiskFullError) and bus_recorder.saved == [0]


@pytest.mark.timeout(120)
def test_bus_recorder_samples_at_dataset_fps(tmp_path):
    root = tmp_path / "ds"
    endpoint = free_local_endpoint()
    with Bus(listen=[endpoint]) as robot_bus, Bus(connect=[endpoint]) as recorder_bus:
        robot = FakeRobot(robot_bus)
        recorder = Recorder(root, REPO_ID, image_size=SIZE, vcodec=VCODEC)
        bus_recorder = BusRecorder(recorder_bus, recorder).start()
        robot.start()
        try:
            for episode, task in enumerate(("first", "second")):
                send_control(robot_bus, "start", lambda: recorder.recording, task=task)
                assert wait_until(lambda: recorder.episode_frames >= 15, 20)
                send_control(robot_bus, "stop", lambda e=episode: len(bus_recorder.saved) > e)
            send_control(robot_bus, "mark_success", lambda: read_sidecar(root)["episodes"]["1"]["success"] is True)
            send_control(robot_bus, "start", lambda: recorder.recording, task="discarded")
            send_control(robot_bus, "discard", lambda: not recorder.recording)
        finally:
            robot.halt.set()
            robot.join()
            bus_recorder.stop()
            recorder.close()
        assert bus_recorder.error is None and bus_recorder.saved == [0, 1]

    dataset = load(root)
    assert dataset.num_episodes == 2
    raw = dataset.hf_dataset.with_format(None)  # python floats: float64 columns exactly as stored
    for episode in range(2):
        rows = [r for r in raw if r["episode_index"] == episode]
        times = np.array([r["timing.robot_time"] for r in rows])
        steps = np.diff(times)
        # robot-time sampling on the 50 Hz tick grid: 20 or 40 ms apart, 33 ms on average -- and,
        # when a starved CPU delays the recorder thread past a tick, a longer (visible) gap
        assert np.all(steps > 0.019), steps  # never the same state twice
        np.testing.assert_allclose(steps / 0.02, np.round(steps / 0.02), atol=1e-6)
        assert np.mean(steps < 0.041) > 0.8 and abs(np.mean(steps) - 1 / 30) < 0.01, steps
        for r in rows:  # every frame is a published state, recorded exactly
            np.testing.assert_array_equal(np.float32(r["observation.state"]), F.state_vector(robot.published[r["timing.robot_time"]]))
            assert r["timing.command_latency_known"] == 1 and 0 <= r["timing.command_latency"] < 1.0
            assert all(t <= r["timing.robot_time"] for t in r["timing.camera_time"])
    assert [dataset[0]["task"], dataset[len(dataset) - 1]["task"]] == ["first", "second"]


@pytest.mark.timeout(120)
class _LateFeed:
    """Feeds a BusRecorder whose thread has not started: each message published and waited for until queued."""

    def __init__(self, bus: Bus, bus_recorder: BusRecorder, rng):
        self.bus, self.bus_recorder, self.rng = bus, bus_recorder, rng
        self.published = {}

    def arrive(self, topic: str, message, queued) -> None:
        """Publish and wait until it is queued (or counted as dropped): each topic has its own delivery thread."""
        def size() -> int:
            return len(queued) + sum(m for kind, m in list(queued) if kind == "dropped") if queued is self.bus_recorder._events else len(queued)

        before = size()
        self.bus.publish(topic, message)
        assert wait_until(lambda: size() > before, 10), topic

    def tick(self, k: int) -> None:
        t = round(0.02 * k, 6)
        self.published[t] = make_state(k, self.rng, time_s=t)
        self.bus.publish("cmd", Command(values=commands.default_command(), seq=k, stamp=time.time(), operator_stamp=time.time()))
        if k % 2 == 0:  # the cameras at 25 Hz
            for c, camera in enumerate(("head_left", "head_right")):
                image = CameraFrame.from_image(make_image(k, c), index=k, time=t, stamp=time.time())
                self.arrive(F.CAMERA_TOPICS[camera], image, self.bus_recorder._images[camera])
        self.arrive("state", self.published[t], self.bus_recorder._events)

    def episode(self, action: str, task: str | None = None) -> None:
        self.arrive("episode", EpisodeControl(action=action, stamp=time.time(), task=task), self.bus_recorder._events)


def record_late(root: Path, rng, ticks: int, task: str = "late"):
    """States 0..ticks with an episode started after state 0 and stopped before the last, all queued
    before the recorder's thread starts; returns the BusRecorder (stopped) and its feed."""
    with Bus(listen=[free_local_endpoint()]) as bus:  # its own publications reach its subscribers
        recorder = Recorder(root, REPO_ID, image_size=SIZE, vcodec=VCODEC)
        bus_recorder = BusRecorder(bus, recorder)  # subscribed, but its thread not started yet
        feed = _LateFeed(bus, bus_recorder, rng)
        feed.tick(0)
        feed.episode("start", task=task)
        for k in range(1, ticks):
            feed.tick(k)
        feed.episode("stop")
        feed.tick(ticks)
        bus_recorder.start()
        try:
            assert bus_recorder.wait_for_episodes(1, 60)
        finally:
            bus_recorder.stop()
            recorder.close()
    return bus_recorder, feed


def test_bus_recorder_that_wakes_late_records_every_state_between_start_and_stop(tmp_path):
    """A thread held up (a starved CPU, an episode being saved) still samples the states in arrival order."""
    root = tmp_path / "ds"
    bus_recorder, feed = record_late(root, np.random.default_rng(3), ticks=10)
    assert bus_recorder.error is None and bus_recorder.skipped == {}
    raw = load(root).hf_dataset.with_format(None)
    # the first state after the start, then the first at or after each 1/30 s slot -- and nothing after the stop
    assert [r["timing.robot_time"] for r in raw] == pytest.approx([0.02, 0.06, 0.10, 0.12, 0.16])
    assert [r["timing.camera_time"] for r in raw] == [pytest.approx([t, t]) for t in (0.0, 0.04, 0.08, 0.12, 0.16)]
    for r in raw:
        np.testing.assert_array_equal(np.float32(r["observation.state"]), F.state_vector(feed.published[round(r["timing.robot_time"], 6)]))


def test_a_clock_reset_seen_late_keeps_the_images_already_on_the_new_clock(tmp_path, monkeypatch):
    """The thread reaches the reset's first state only after the new clock's images pushed every old one
    out of its backlog: the images it kept are the new episode's, not thrown away with the old clock's."""
    import threading

    import ulc_teleop.recording.recorder as recorder_module

    monkeypatch.setattr(recorder_module, "IMAGE_BACKLOG", 4)
    root, rng = tmp_path / "ds", np.random.default_rng(6)
    released = threading.Event()
    with Bus(listen=[free_local_endpoint()]) as bus:
        recorder = Recorder(root, REPO_ID, image_size=SIZE, vcodec=VCODEC)
        bus_recorder = BusRecorder(bus, recorder)
        sample = bus_recorder._sample

        def stalled(state) -> None:  # the thread falls behind exactly at the reset
            if state.time < bus_recorder._last_t:
                released.wait(20)
            sample(state)

        bus_recorder._sample = stalled
        bus_recorder.start()

        def tick(k: int) -> None:
            t = round(0.02 * k, 6)
            if k % 2 == 0:
                for c, camera in enumerate(("head_left", "head_right")):
                    bus.publish(F.CAMERA_TOPICS[camera], CameraFrame.from_image(make_image(k, c), index=k, time=t, stamp=time.time()))
                time.sleep(0.01)
            bus.publish("state", make_state(k, rng, time_s=t))
            time.sleep(0.01)

        try:
            send_control(bus, "start", lambda: recorder.recording, task="reset")
            for k in range(1, 11):  # the old clock, to 0.2 s
                tick(k)
            assert wait_until(lambda: recorder.episode_frames >= 4, 20)
            for k in range(1, 13):  # the new clock: the backlog ends with its images at 0.12 ... 0.24 s
                tick(k)
            assert wait_until(lambda: [im.time for im in bus_recorder._images["head_left"]] == [0.12, 0.16, 0.2, 0.24], 10)
            released.set()
            send_control(bus, "stop", lambda: len(bus_recorder.saved) == 2)
        finally:
            released.set()
            bus_recorder.stop()
            recorder.close()
    assert bus_recorder.error is None
    raw = load(root).hf_dataset.with_format(None)
    second = [r for r in raw if r["episode_index"] == 1]
    assert second and min(r["timing.robot_time"] for r in second) == pytest.approx(0.12)
    assert all(r["timing.camera_time"][0] <= r["timing.robot_time"] + 1e-9 for r in second)


def test_a_blank_task_records_under_the_default_task(tmp_path):
    """A task box left with spaces in it: the episode is recorded, the recorder goes on."""
    root = tmp_path / "ds"
    bus_recorder, _ = record_late(root, np.random.default_rng(5), ticks=4, task="   ")
    assert bus_recorder.error is None and bus_recorder.saved == [0]
    dataset = load(root)
    assert list(dataset.meta.tasks.index) == [DEFAULT_TASK]


def test_a_recorder_far_behind_drops_states_never_episode_control_and_says_so(tmp_path, monkeypatch):
    """Past the backlog the newest states are dropped and counted against the episode; the stop still saves it."""
    import ulc_teleop.recording.recorder as recorder_module

    monkeypatch.setattr(recorder_module, "EVENT_BACKLOG", 4)
    root = tmp_path / "ds"
    bus_recorder, _ = record_late(root, np.random.default_rng(4), ticks=10)
    # queued: state 0, start, states 1-3; states 4-9 dropped; stop queued; state 10 dropped after it
    assert bus_recorder.error is None
    assert bus_recorder.skipped == {"the recorder fell over 4 states behind: states dropped": 6}
    assert bus_recorder.saved == [0]
    assert [r["timing.robot_time"] for r in load(root).hf_dataset.with_format(None)] == pytest.approx([0.02, 0.06])


class _Hold:
    """A controller that holds the default pose (enough to publish real sim data)."""

    name, policy_version = "hold", "test"

    def reset(self, state) -> None:
        pass

    def compute(self, state, command) -> np.ndarray:
        return G1_JOINTS.default.copy()


@pytest.mark.timeout(180)
def test_records_the_simulated_robot_node(tmp_path):
    from ulc_teleop.app.robot_node import NodeConfig, RobotNode
    from ulc_teleop.robots.mujoco_backend import MujocoG1

    root = tmp_path / "ds"
    endpoint = free_local_endpoint()
    robot = MujocoG1()
    robot.connect()
    robot.reset()
    with Bus(listen=[endpoint]) as robot_bus, Bus(connect=[endpoint]) as recorder_bus:
        node = RobotNode(robot_bus, robot, _Hold(), NodeConfig(camera_fps=30, camera_size=SIZE, jpeg_quality=None))
        recorder = Recorder(root, REPO_ID, image_size=SIZE, vcodec=VCODEC)
        bus_recorder = BusRecorder(recorder_bus, recorder).start()

        def tick() -> None:  # in this thread: the EGL renderer belongs to the thread that created it
            node.tick()
            time.sleep(0.01)

        try:
            assert wait_until(lambda: bus_recorder._status is not None, 30, step=tick), "no ControllerStatus arrived"
            send_control(robot_bus, "start", lambda: recorder.recording, task="stand", step=tick)
            assert wait_until(lambda: recorder.episode_frames >= 20, 30, step=tick)
            robot_bus.publish("request", ControlRequest(action="estop", stamp=time.time()))
            assert wait_until(lambda: node.loop.safety.mode.value == "damp", 10, step=tick)
            frames = recorder.episode_frames
            assert wait_until(lambda: recorder.episode_frames >= frames + 5, 30, step=tick)
            send_control(robot_bus, "stop", lambda: bus_recorder.saved == [0], step=tick)
        finally:
            bus_recorder.stop()
            recorder.close()
            node.close()
            robot.disconnect()
    assert bus_recorder.error is None
    dataset = load(root)
    modes = np.asarray(dataset.hf_dataset.with_format("numpy")["control.mode"]).ravel()
    assert modes[0] == F.CONTROL_MODES.index("run") and modes[-1] == F.CONTROL_MODES.index("damp")
    item = dataset[len(dataset) - 1]  # damping: the joint targets are where the joints were, not the zeros sent
    np.testing.assert_allclose(item["control.joint_targets"].numpy(), item["observation.state"][F.Q].numpy(), atol=0.05)
    item = dataset[0]
    assert 0.5 < float(item["observation.state"][F.ROOT_HEIGHT]) < 1.0  # the pelvis, standing
    assert read_sidecar(root)["episodes"]["0"]["controller"]["name"] == "hold"  # from the node's ControllerStatus
    assert float(item["observation.images.head_left"].std()) > 0.01  # a real rendering, not a blank frame


# ---- crash safety ---------------------------------------------------------------------------------------------


def _reader(stream, lines: queue.Queue) -> None:
    for line in stream:
        lines.put(line)


def _wait_line(lines: queue.Queue, seen: list[str], needle: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(needle in line for line in seen):
            return
        with contextlib.suppress(queue.Empty):
            seen.append(lines.get(timeout=0.2))
    pytest.fail(f"{needle!r} not seen in the recorder's output:\n{''.join(seen[-30:])}")


@pytest.mark.timeout(240)
def test_kill_9_mid_episode_keeps_every_saved_episode(tmp_path):
    """`ulc-teleop record` in a real subprocess: 2 episodes saved, a 3rd under way, then SIGKILL."""
    root = tmp_path / "ds"
    endpoint = free_local_endpoint()
    with Bus(listen=[endpoint]) as bus:
        robot = FakeRobot(bus)
        robot.start()
        child = subprocess.Popen(
            [sys.executable, "-m", "ulc_teleop.cli", "record", "--dataset-root", str(root), "--repo-id", REPO_ID,
             "--connect", endpoint, "--image-size", "64x48", "--vcodec", VCODEC, "--min-free-mb", "1"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, "HF_HUB_OFFLINE": "1"},
        )
        lines: queue.Queue = queue.Queue()
        seen: list[str] = []
        threading.Thread(target=_reader, args=(child.stdout, lines), daemon=True).start()
        try:
            _wait_line(lines, seen, "recording into", 120)

            def logged(needle):
                def done():
                    while not lines.empty():
                        seen.append(lines.get())
                    return sum(needle in line for line in seen)
                return done

            for episode in range(3):
                started = logged("episode started")
                count = started()
                send_control(bus, "start", lambda: started() > count, task=f"task {episode}")  # noqa: B023 -- waited on here
                time.sleep(1.5)  # ~45 frames (fewer on a starved CPU, never none)
                if episode < 2:
                    send_control(bus, "stop", logged(f"episode {episode} saved"))
            assert child.poll() is None
            child.send_signal(signal.SIGKILL)
            child.wait(10)
        finally:
            robot.halt.set()
            robot.join()
            if child.poll() is None:
                child.kill()
    assert child.returncode == -signal.SIGKILL

    dataset = load(root)  # plain LeRobot, no recovery first
    assert dataset.num_episodes == 2
    assert [int(n) for n in dataset.meta.episodes["length"]] == [int(read_sidecar(root)["episodes"][k]["frames"]) for k in ("0", "1")]
    assert dataset[len(dataset) - 1]["task"] == "task 1"
    # What the killed episode left (its encoder's staging mp4) is cleaned up by the next session, which appends.
    with Recorder(root, REPO_ID) as recorder:
        assert uncommitted(root) == [] and recorder.num_episodes == 2
        assert record_episode(recorder, 3, np.random.default_rng(9), "after the crash")[0] == 2
    assert load(root).num_episodes == 3


_KILLED_IN_SAVE = r"""
import sys, time
sys.path.insert(0, {tests!r})
from test_recorder import Recorder, record_episode, REPO_ID, SIZE, VCODEC
import numpy as np
import lerobot.datasets.dataset_metadata as dm
rng = np.random.default_rng(0)
recorder = Recorder({root!r}, REPO_ID, image_size=SIZE, vcodec=VCODEC)
record_episode(recorder, 5, rng, "one")
record_episode(recorder, 5, rng, "two")
write_stats = dm.write_stats
def hang(*args, **kwargs):  # inside save_episode: data and videos written, info.json says 3 episodes
    write_stats(*args, **kwargs)
    print("IN_SAVE", flush=True)
    time.sleep(600)
dm.write_stats = hang
record_episode(recorder, 5, rng, "three")
"""


@pytest.mark.timeout(180)
def test_kill_9_inside_save_episode_is_rolled_back(tmp_path):
    root = tmp_path / "ds"
    script = _KILLED_IN_SAVE.format(tests=str(Path(__file__).parent), root=str(root))
    child = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                             text=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    try:
        assert child.stdout.readline().strip() == "IN_SAVE"
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
    left = uncommitted(root)
    assert any("info.json" in item for item in left) and any("data/" in item for item in left)
    from ulc_teleop.cli import main
    from ulc_teleop.recording.check import check_dataset
    from ulc_teleop.replay import load_episode

    report = check_dataset(root, REPO_ID, decode=False)
    assert not report.ok and "ulc-teleop dataset recover" in report.errors[0]  # not "corrupted": what to do
    assert load_episode(root, 1).frames == 5  # replay reads only what was saved
    assert main(["dataset", "recover", str(root)]) == 0
    assert uncommitted(root) == [] and check_dataset(root, REPO_ID, decode=False).ok
    dataset = load(root)
    assert dataset.num_episodes == 2 and dataset.num_frames == 10
    with Recorder(root, REPO_ID) as recorder:
        assert record_episode(recorder, 2, np.random.default_rng(3), "three")[0] == 2
    assert load(root).num_episodes == 3


# ---- a full disk ------------------------------------------------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path):
    """An 8 MB tmpfs (root only); skipped where mounting is not allowed."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    mount_point = tmp_path / "disk"
    mount_point.mkdir()
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mount_point)], capture_output=True)
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {result.stderr.decode().strip()}")
    try:
        yield mount_point
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], check=False)


def _fill(directory: Path) -> Path:
    filler = directory / "filler"
    with open(filler, "wb") as handle:
        try:
            while True:
                handle.write(b"\0" * 65536)
                handle.flush()
        except OSError as error:
            assert error.errno == errno.ENOSPC
    return filler


def test_full_tmpfs_stops_recording_and_keeps_the_dataset_loadable(small_disk):
    from ulc_teleop.recording.check import check_dataset

    root = small_disk / "ds"
    rng = np.random.default_rng(4)
    recorder = Recorder(root, REPO_ID, image_size=SIZE, vcodec=VCODEC, min_free_bytes=0)
    record_episode(recorder, 5, rng, "before the disk filled up")
    filler = _fill(small_disk)
    with pytest.raises(DiskFullError, match="disk full") as caught:
        record_episode(recorder, 30, rng, "no room")
    assert "1 saved episodes" in str(caught.value)
    assert isinstance(recorder.failed, DiskFullError)
    with pytest.raises(DiskFullError):
        recorder.start_episode("again")  # stopped for good
    recorder.close()
    assert load(root).num_episodes == 1  # while the disk is still full
    assert check_dataset(root, REPO_ID).ok
    filler.unlink()
    with Recorder(root, REPO_ID, min_free_bytes=0) as recorder:
        assert record_episode(recorder, 3, rng, "after cleaning up")[0] == 1
    assert load(root).num_episodes == 2


def test_enospc_during_save_rolls_back(tmp_path, monkeypatch):
    """Wherever a write fails with ENOSPC -- here the info.json rewrite, after the episode's data and videos were written."""
    import lerobot.datasets.dataset_metadata as dm

    root = tmp_path / "ds"
    rng = np.random.default_rng(6)
    recorder = Recorder(root, REPO_ID, image_size=SIZE, vcodec=VCODEC, min_free_bytes=0)
    record_episode(recorder, 4, rng, "saved")
    files_before = latest_commit(root)["files"]

    def no_space(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(dm, "write_info", no_space)
    with pytest.raises(DiskFullError, match="disk full while saving episode 1"):
        record_episode(recorder, 4, rng, "lost")
    monkeypatch.undo()
    with pytest.raises(DiskFullError):
        recorder.add_frame(make_state(0, rng), make_image(0), make_image(0, 1))
    recorder.close()
    assert uncommitted(root) == [] and latest_commit(root)["files"] == files_before
    dataset = load(root)
    assert dataset.num_episodes == 1 and dataset.num_frames == 4


def test_low_free_space_refuses_to_start_or_continue(tmp_path, monkeypatch):
    root = tmp_path / "ds"
    rng = np.random.default_rng(7)
    recorder = Recorder(root, REPO_ID, image_size=SIZE, vcodec=VCODEC, min_free_bytes=0)
    recorder.min_free_bytes = 1 << 60
    with pytest.raises(DiskFullError, match="not starting"):
        recorder.start_episode("no room")
    recorder.min_free_bytes = 0
    recorder.start_episode("room at first")
    recorder.add_frame(make_state(0, rng), make_image(0), make_image(0, 1))
    recorder.min_free_bytes = 1 << 60
    with pytest.raises(DiskFullError, match="discarded"):
        for i in range(1, 20):
            recorder.add_frame(make_state(i, rng), make_image(i), make_image(i, 1))
    assert not recorder.recording
    recorder.close()
    assert (root / SIDECAR).exists() and uncommitted(root) == []



@pytest.mark.parametrize("fps", [0, 51, 60, 29.97])
def test_a_dataset_fps_the_recorder_cannot_keep_is_refused(tmp_path, fps):
    with pytest.raises(ValueError, match="fps must be a whole number from 1 to the 50 Hz control rate"):
        Recorder(tmp_path / "ds", REPO_ID, fps=fps, image_size=SIZE, vcodec=VCODEC)
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize("size", [(0, 0), (321, 241), (320, -240), (8192, 240), (320.5, 240)])
def test_an_image_size_the_encoders_cannot_take_is_refused_before_the_dataset_exists(tmp_path, size):
    with pytest.raises(ValueError, match="image size must be even whole numbers from 2 to 4096"):
        Recorder(tmp_path / "ds", REPO_ID, image_size=size, vcodec=VCODEC)
    assert not (tmp_path / "ds").exists()


def test_appending_to_a_dataset_with_an_extra_feature_is_refused(tmp_path):
    import json

    root = tmp_path / "ds"
    with Recorder(root, REPO_ID, image_size=SIZE, vcodec=VCODEC) as recorder:
        record_episode(recorder, 2, np.random.default_rng(0), "one")
    info = json.loads((root / "meta/info.json").read_text())
    info["features"]["timing.extra"] = {"dtype": "float32", "shape": [1], "names": None}
    (root / "meta/info.json").write_text(json.dumps(info))
    from ulc_teleop.recording.recorder import commit

    commit(root)  # as if recorded so: not a leftover to roll back
    with pytest.raises(ValueError, match=r"another schema \(differs in \['timing.extra'\]\)"):
        Recorder(root, REPO_ID)


@pytest.mark.timeout(120)
def test_a_robot_clock_that_goes_back_splits_the_episode(tmp_path):
    """A simulator's reset pose takes robot time back to 0 and teleports the robot: two episodes, each in order."""
    root, rng = tmp_path / "ds", np.random.default_rng(4)
    with Bus(listen=[free_local_endpoint()]) as bus:
        recorder = Recorder(root, REPO_ID, image_size=SIZE, vcodec=VCODEC)
        bus_recorder = BusRecorder(bus, recorder).start()

        def tick(k: int) -> None:
            t = round(0.02 * k, 6)
            for c, camera in enumerate(("head_left", "head_right")):
                bus.publish(F.CAMERA_TOPICS[camera], CameraFrame.from_image(make_image(k, c), index=k, time=t, stamp=time.time()))
            time.sleep(0.01)  # the images are there before their state
            bus.publish("state", make_state(k, rng, time_s=t))
            time.sleep(0.01)

        try:
            send_control(bus, "start", lambda: recorder.recording, task="reach")
            for k in range(1, 31):
                tick(k)
            for k in range(1, 16):  # the clock restarted
                tick(k)
            assert wait_until(lambda: len(bus_recorder.saved) == 1 and recorder.episode_frames >= 3, 20)
            send_control(bus, "stop", lambda: len(bus_recorder.saved) == 2)
        finally:
            bus_recorder.stop()
            recorder.close()
    assert bus_recorder.error is None
    raw = load(root).hf_dataset.with_format(None)
    for episode in (0, 1):
        times = np.array([r["timing.robot_time"] for r in raw if r["episode_index"] == episode])
        assert len(times) >= 3 and np.all(np.diff(times) > 0)
    assert read_sidecar(root)["episodes"]["1"]["task"] == "reach"
    assert max(r["timing.robot_time"] for r in raw if r["episode_index"] == 1) <= 0.3 + 1e-9
