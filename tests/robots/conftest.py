"""Fixtures for the robot-side tests."""

from __future__ import annotations

import cv2
import numpy as np
import pytest


@pytest.fixture
def write_video(tmp_path):
    """Write a MJPG AVI and return its path: ``write_video(name, frames, fps, slices)``, each frame
    one colour (BGR) per vertical slice -- two slices make a side-by-side stereo camera's stream --
    and a top-left block brighter with the frame's index (mod 256), to tell frames apart."""

    def write(name: str, frames: int, fps: float, slices, size=(160, 60)) -> str:
        path = str(tmp_path / name)
        width, height = size
        writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), fps, (width, height))
        assert writer.isOpened()
        slice_width = width // len(slices)
        for index in range(frames):
            frame = np.zeros((height, width, 3), np.uint8)
            for k, colour in enumerate(slices):
                frame[:, k * slice_width:(k + 1) * slice_width] = colour
            frame[:16, :16] = (6 * index) % 256
            writer.write(frame)
        writer.release()
        return path

    return write
