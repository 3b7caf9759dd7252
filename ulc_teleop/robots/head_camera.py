"""The real G1's stereo head camera, read with OpenCV for the robot node to publish.

The simulator renders its head cameras; a real robot has a camera on its head and
the robot node publishes what it sees instead.  Two kinds of camera are common on
the G1: one binocular UVC camera that delivers both eyes side by side in each
frame (left eye in the left half), or two separate cameras.  Either is an OpenCV
source: a V4L2 device (``/dev/video0`` or its index), a stream URL, or a video
file, which plays back at its own frame rate, as a camera would deliver it (a
bench rig without the robot's camera).

A thread reads continuously, so the driver's buffer never goes stale, and hands
each new pair, RGB and resized to the frame size the node publishes, to a callback
with the monotonic time it was read.  When the source fails or ends, the thread records
why (:attr:`HeadCamera.error`) and stops: the robot keeps running without images.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

# A camera that has not delivered a frame by then is not delivering (a UVC camera starts in < 1 s).
FIRST_FRAME_TIMEOUT = 5.0
# What a live source's driver may have queued since open(): read and dropped at start(), so the first
# published frame is a fresh one (V4L2 keeps 4 buffers by default).
QUEUED_FRAMES = 4

FramesCallback = Callable[[np.ndarray, np.ndarray, float], None]


@dataclass(frozen=True)
class CameraSpec:
    """Which head camera to open and how.

    ``source``: one side-by-side stereo source, or the left eye's when ``right_source`` is
    given.  ``resolution`` (width, height) is the capture mode asked of a device: the
    side-by-side frame, both eyes, or each of two devices' own; ``None`` keeps the driver's mode.
    """

    source: str
    right_source: str | None = None
    resolution: tuple[int, int] | None = None

    @property
    def side_by_side(self) -> bool:
        return self.right_source is None


def _open(source: str, spec: CameraSpec) -> cv2.VideoCapture:
    device = int(source) if source.isdigit() else source
    capture = cv2.VideoCapture(device)
    if not capture.isOpened():
        raise ConnectionError(f"head camera: cannot open {source!r} (no such device, stream or file, or it is in use)")
    if _is_live(source) and spec.resolution is not None:
        # Compressed frames: a USB 2 link carries a stereo camera's full frame at 30 fps only as MJPG.
        capture.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*"MJPG"))
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, spec.resolution[0])
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, spec.resolution[1])
    return capture


def _is_live(source: str) -> bool:
    """A device or a stream paces itself; a file is read as fast as it decodes."""
    return source.isdigit() or source.startswith("/dev/") or "://" in source


class HeadCamera:
    """The stereo head camera: :meth:`open` it, :meth:`start` it with a callback, :meth:`close` it.

    :meth:`open` raises :class:`ConnectionError` for a source that cannot be opened or yields
    no frame, and :class:`ValueError` for a side-by-side frame that cannot be halved.
    """

    def __init__(self, spec: CameraSpec):
        self.spec = spec
        self.frames_read = 0
        self.error: Exception | None = None
        self._captures: list[cv2.VideoCapture] = []
        self._period = 0.0  # a file's frame period, to play it back in real time
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._opened = False

    def open(self) -> HeadCamera:
        sources = [self.spec.source] if self.spec.side_by_side else [self.spec.source, self.spec.right_source]
        try:
            for source in sources:
                self._captures.append(_open(source, self.spec))
            if not _is_live(self.spec.source):
                self._period = 1.0 / (self._captures[0].get(cv2.CAP_PROP_FPS) or 30.0)
            deadline = time.monotonic() + FIRST_FRAME_TIMEOUT
            while (read := self.read_frames()) is None:
                if time.monotonic() > deadline or not _is_live(self.spec.source):
                    raise ConnectionError(f"head camera: {' and '.join(map(repr, sources))} opened but gave no frame")
                time.sleep(0.05)
            height, width = read[0][0].shape[:2]
            if self.spec.side_by_side and width % 2:
                raise ValueError(f"head camera: a side-by-side frame must have an even width, got {width} px")
            if self.spec.resolution is not None and _is_live(self.spec.source) and (width, height) != self.spec.resolution:
                wanted = f"{self.spec.resolution[0]}x{self.spec.resolution[1]}"
                raise ValueError(f"head camera: asked {self.spec.source!r} for {wanted}, it delivers {width}x{height}")
            self._opened = True  # that frame only proved the source; by start() it is old
        except BaseException:
            self._release()
            raise
        return self

    def read_frames(self) -> tuple[list[np.ndarray], float] | None:
        """The next frame of every source (BGR) and when they were read, or None when one gave nothing."""
        for capture in self._captures:  # grab every camera first, then decode: the pair is as close in time as can be
            if not capture.grab():
                return None
        read_at = time.monotonic()
        frames = [capture.retrieve()[1] for capture in self._captures]
        if any(frame is None for frame in frames):
            return None
        self.frames_read += 1
        return frames, read_at

    def split_eyes(self, frames: list[np.ndarray], size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Both eyes as RGB images of ``size``: the halves of a side-by-side frame, or the two sources' frames."""
        if self.spec.side_by_side:
            half = frames[0].shape[1] // 2
            frames = [frames[0][:, :half], frames[0][:, half:]]
        left, right = (cv2.cvtColor(cv2.resize(frame, size, interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
                       for frame in frames)
        return left, right

    def start(self, on_frames: FramesCallback, size: tuple[int, int]) -> HeadCamera:
        """Read in a thread of its own, calling ``on_frames(left, right, read_at)`` for every pair,
        each eye RGB at ``size`` (width, height)."""
        if not self._opened:
            raise RuntimeError("head camera: open() it before start()")
        size = (int(size[0]), int(size[1]))
        self._thread = threading.Thread(target=self._run, args=(on_frames, size), name="head-camera", daemon=True)
        self._thread.start()
        return self

    def _run(self, on_frames: FramesCallback, size: tuple[int, int]) -> None:
        try:
            if _is_live(self.spec.source):
                for _ in range(QUEUED_FRAMES):
                    self.read_frames()
            while not self._stop.is_set():
                read = self.read_frames()
                if read is None:
                    raise ConnectionError(f"head camera: {self.spec.source!r} stopped delivering frames "
                                          f"after {self.frames_read}")
                frames, read_at = read
                on_frames(*self.split_eyes(frames, size), read_at)
                if self._period:
                    self._stop.wait(max(0.0, read_at + self._period - time.monotonic()))
        except Exception as error:  # noqa: BLE001 -- say why the images stopped; the robot keeps running
            self.error = error
            if not self._stop.is_set():
                print(f"head camera stopped: {error}", file=sys.stderr, flush=True)
        finally:
            self._release()  # here, not from close(): never under a grab() still blocking in this thread

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        self._stop.set()
        if self._thread is None:
            self._release()
        else:
            self._thread.join(timeout=5.0)

    def _release(self) -> None:
        for capture in self._captures:
            capture.release()
        self._captures.clear()
