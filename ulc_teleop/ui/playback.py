"""State playback: a recorded episode's robot states and head-camera frames in viser.

Play/pause, a frame scrubber and a speed control; the robot is posed from the
recorded joint angles, pelvis orientation and root height (datasets carry no
planar base position, so the robot stays over the origin), and the left/right
head camera frames are shown side by side as they were recorded.
"""

from __future__ import annotations

import functools
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
import viser

from ulc_teleop.recording import features as F
from ulc_teleop.transport import messages as M
from ulc_teleop.ui.robot_view import RobotView

_ZERO3, _ZERO_JOINTS = np.zeros(3), np.zeros(M.NUM_JOINTS)


class EpisodeFrames:
    """An episode's stereo frames (H, 2W, 3) side by side, decoded when shown (the newest 64 kept):
    a 10-minute episode decoded whole would take 8 GB."""

    def __init__(self, dataset, frames: int):
        self._dataset, self._frames = dataset, frames
        self._decode = functools.lru_cache(maxsize=64)(self._decode_frame)

    def __len__(self) -> int:
        return self._frames

    def __getitem__(self, index: int) -> np.ndarray:
        if not 0 <= index < self._frames:
            raise IndexError(f"frame {index} of {self._frames}")
        return self._decode(int(index))

    def _decode_frame(self, index: int) -> np.ndarray:
        item = self._dataset[index]
        return np.concatenate([_to_uint8(item[F.IMAGE_KEYS[camera]]) for camera in F.CAMERAS], axis=1)


def load_episode(root: Path, repo_id: str, episode: int):
    """(states (T, 69), stereo frames (:class:`EpisodeFrames`), fps, task) of one saved episode.

    The states come from the parquet files the recorder committed (``replay.load_episode``: a save in
    progress or a damaged file is a ReplayError), the frames from LeRobot's video decoder, offline."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ulc_teleop.replay import load_episode as load_recorded

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    recorded = load_recorded(root, episode)
    dataset = LeRobotDataset(repo_id, root=root, episodes=[episode])
    return recorded.state.astype(np.float32), EpisodeFrames(dataset, recorded.frames), recorded.fps, recorded.task


def _to_uint8(chw) -> np.ndarray:
    """LeRobot decodes video frames as float C×H×W in [0, 1]."""
    return (np.clip(chw.numpy().transpose(1, 2, 0), 0, 1) * 255).astype(np.uint8)


def state_message(row: np.ndarray, index: int, fps: float) -> M.RobotState:
    quat = row[F.PELVIS_QUAT].astype(np.float64)
    return M.RobotState(
        tick=index, time=index / fps, q=row[F.Q], dq=row[F.DQ], tau_est=_ZERO_JOINTS, pelvis_quat=quat,
        pelvis_gyro=row[F.PELVIS_GYRO], pelvis_accel=_ZERO3, torso_quat=quat, torso_gyro=_ZERO3, stamp=0.0,
        base_pos=np.array([0.0, 0.0, float(row[F.ROOT_HEIGHT])]), base_quat=quat, root_height=float(row[F.ROOT_HEIGHT]),
    )


class Playback:
    def __init__(self, server: viser.ViserServer, states: np.ndarray, images: np.ndarray, fps: float, title: str):
        self.server, self.states, self.images, self.fps = server, states, images, fps
        self.view = RobotView(server)
        gui = server.gui
        gui.add_markdown(f"**{title}** · {len(states)} frames at {fps:g} fps")
        self.camera = gui.add_image(images[0], label="head cameras (left | right)")
        self.frame = gui.add_slider("frame", min=0, max=len(states) - 1, step=1, initial_value=0)
        self.playing = gui.add_checkbox("playing", initial_value=True)
        self.speed = gui.add_slider("speed", min=0.25, max=4.0, step=0.25, initial_value=1.0)
        self.frame.on_update(lambda _: self.show(int(self.frame.value)))
        self._stop = threading.Event()
        self.show(0)

    def show(self, index: int) -> None:
        self.view.update(state_message(self.states[index], index, self.fps))
        self.camera.image = self.images[index]

    def run(self) -> None:
        """Advance the scrubber while playing; loops at the end of the episode."""
        while not self._stop.is_set():
            if self.playing.value:
                self.frame.value = (int(self.frame.value) + 1) % len(self.states)
            time.sleep(1.0 / (self.fps * float(self.speed.value)))

    def stop(self) -> None:
        self._stop.set()


def serve(root: Path, repo_id: str, episode: int, host: str = "127.0.0.1", port: int = 8081) -> int:
    from ulc_teleop.replay import ReplayError

    try:
        states, images, fps, task = load_episode(root, repo_id, episode)
    except ReplayError as error:
        print(f"ulc-teleop replay: {error}", file=sys.stderr)
        return 2
    server = viser.ViserServer(host=host, port=port)
    print(f"playback of {repo_id} episode {episode} at http://{host}:{port}/", flush=True)
    playback = Playback(server, states, images, fps, f"{repo_id} · episode {episode} · {task}")
    try:
        playback.run()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
