"""The head-camera node: a real robot's stereo head camera, on the bus.

The simulator's robot node renders its head cameras; a real robot's camera is a
device, often on the robot's onboard computer rather than where ``ulc-teleop
real`` runs.  This node publishes ``camera/left`` and ``camera/right`` from a
:class:`~ulc_teleop.robots.head_camera.HeadCamera` wherever the camera is plugged
in, in the robot node's process (``real --camera``) or on its own
(``ulc-teleop head-camera``), so that the console shows it and the recorder
stores it.

Frames carry robot time, like the sim's: the newest ``state`` message's time plus
how long before or after its arrival the frame was read (the bus's latency, well
under a millisecond on loopback, is the error).  While no state is arriving --
before the robot node starts, or after it stops -- there is no robot time to
stamp with and no frame is published.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from ulc_teleop.recording import features as F
from ulc_teleop.transport import messages as M
from ulc_teleop.transport.bus import Bus

if TYPE_CHECKING:
    from ulc_teleop.robots.head_camera import HeadCamera

# Left eye then right, as the datasets name them (one source for both).
CAMERA_TOPICS = tuple(F.CAMERA_TOPICS[camera] for camera in F.CAMERAS)
# The robot node publishes state at 50 Hz: older than this, it is not running.
STATE_STALE_SECONDS = 0.5


def publish_stereo(bus: Bus, left: np.ndarray, right: np.ndarray, *, index: int, robot_time: float, stamp: float,
                   jpeg_quality: int | None) -> None:
    """One stereo pair on the bus: both eyes with the same index and times."""
    for topic, image in zip(CAMERA_TOPICS, (left, right), strict=True):
        bus.publish(topic, M.CameraFrame.from_image(np.ascontiguousarray(image), index=index, time=robot_time, stamp=stamp,
                                                    jpeg_quality=jpeg_quality))


class CameraNode:
    """Publishes ``camera`` at most ``fps`` pairs a second, each eye ``size`` (width, height)."""

    def __init__(self, bus: Bus, camera: HeadCamera, *, fps: float = 15.0, size: tuple[int, int] = (320, 240),
                 jpeg_quality: int | None = 85):
        if fps <= 0:
            raise ValueError(f"camera fps must be positive, got {fps}")
        self.bus, self.camera, self.size, self.jpeg_quality = bus, camera, size, jpeg_quality
        self.period = 1.0 / fps
        self.published = 0
        self.unstamped = 0  # pairs read while no robot state arrived
        self._states = bus.latest("state")
        self._next_read = 0.0

    def start(self) -> CameraNode:
        self.camera.start(self._on_frames, self.size)
        return self

    def _on_frames(self, left: np.ndarray, right: np.ndarray, read_at: float) -> None:
        early = 0.25 * self.period  # a frame due but read a little early, by the camera's jitter, still counts
        if read_at < self._next_read - early:
            return
        newest = self._states.snapshot()
        if newest is None or read_at - newest[1] > STATE_STALE_SECONDS:
            self.unstamped += 1
            return
        state, received_at = newest
        on_time = read_at < self._next_read + early
        self._next_read = (self._next_read if on_time else read_at) + self.period
        publish_stereo(self.bus, left, right, index=self.published, robot_time=state.time + (read_at - received_at),
                       stamp=time.time(), jpeg_quality=self.jpeg_quality)
        self.published += 1

    @property
    def error(self) -> Exception | None:
        """Why the camera stopped delivering, if it did."""
        return self.camera.error

    def close(self) -> None:
        """Stop publishing (the camera stops with it; whoever opened it may close it again)."""
        self.camera.close()
        self._states.subscription.undeclare()
