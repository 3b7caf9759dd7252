"""State playback of a recorded episode in a real viser server."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
import viser

from ulc_teleop.recording import features as F
from ulc_teleop.recording.recorder import Recorder
from ulc_teleop.robots.g1.joints import G1_JOINTS
from ulc_teleop.transport.messages import RobotState
from ulc_teleop.ui.playback import Playback, load_episode

REPO_ID = "test/playback"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _state(i: int) -> RobotState:
    q = G1_JOINTS.default + 0.02 * i
    return RobotState(
        tick=i, time=i / 30, q=q, dq=np.zeros(29), tau_est=np.zeros(29), pelvis_quat=[1.0, 0, 0, 0],
        pelvis_gyro=np.zeros(3), pelvis_accel=[0, 0, 9.81], torso_quat=[1.0, 0, 0, 0], torso_gyro=np.zeros(3),
        stamp=0.0, base_pos=[0.0, 0.0, 0.7], base_quat=[1.0, 0, 0, 0], root_height=0.7, joint_targets=q, command=np.zeros(21),
        mode="run",
    )


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    import datasets.config

    datasets.config.HF_DATASETS_CACHE = tmp_path_factory.mktemp("arrow")
    root = tmp_path_factory.mktemp("data") / "ds"
    recorder = Recorder(root, REPO_ID, fps=30, image_size=(64, 48), vcodec="libsvtav1")
    recorder.start_episode("wave")
    for i in range(8):
        image = np.full((48, 64, 3), 30 * i, dtype=np.uint8)
        recorder.add_frame(_state(i), image, 255 - image, 0.01)
    recorder.save_episode()
    recorder.close()
    return root


def test_loads_states_and_side_by_side_frames(dataset):
    states, images, fps, task = load_episode(dataset, REPO_ID, 0)
    assert states.shape == (8, F.STATE_DIM) and fps == 30 and task == "wave"
    assert len(images) == 8 and images[7].shape == (48, 128, 3)  # decoded as shown
    np.testing.assert_allclose(states[3, F.Q], G1_JOINTS.default + 0.06, atol=1e-6)
    assert abs(float(images[7][:, :64].mean()) - 210) < 10 and abs(float(images[7][:, 64:].mean()) - 45) < 10
    with pytest.raises(IndexError):
        images[8]


def test_an_episode_that_was_never_saved_is_refused_with_exit_2(dataset, capsys):
    from ulc_teleop.ui.playback import serve

    assert serve(dataset, REPO_ID, 1, port=_free_port()) == 2
    assert "there is no episode 1" in capsys.readouterr().err


def test_scrubber_poses_the_robot_from_the_recorded_state(dataset):
    states, images, fps, _ = load_episode(dataset, REPO_ID, 0)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port())
    try:
        playback = Playback(server, states, images, fps, "test")
        playback.show(5)
        knee = playback.view.model.joint("left_knee_joint").qposadr[0]
        assert playback.view.data.qpos[knee] == pytest.approx(G1_JOINTS.default[3] + 0.1, abs=1e-5)
        assert playback.view.data.qpos[2] == pytest.approx(0.7, abs=1e-5)
        np.testing.assert_array_equal(playback.camera.image, images[5])
        playback.playing.value = True
        runner = threading.Thread(target=playback.run)
        runner.start()
        time.sleep(0.3)  # ~9 frames at 30 fps
        playback.stop()
        runner.join(2.0)
        assert not runner.is_alive() and int(playback.frame.value) != 5
    finally:
        server.stop()
