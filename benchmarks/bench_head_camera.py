"""Cost of the real robot's head camera per published stereo pair.

    python benchmarks/bench_head_camera.py [--pairs 300] [--capture 1280x480] [--size 320x240]

A side-by-side stereo stream (MJPG, as a UVC stereo camera delivers it, here a
video file of camera-like noise) is read by ``HeadCamera``'s own code: grab and
decode, split, resize and convert each eye, then JPEG-encode both as the camera
node publishes them.  Printed: the median and p99 time of each stage per pair,
and the share of one core a 30 fps camera takes published at 15 pairs a second
(every frame is read and split, every other one encoded).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from ulc_teleop.recording.recorder import parse_size
from ulc_teleop.robots.head_camera import CameraSpec, HeadCamera
from ulc_teleop.transport import messages as M


def write_stream(path: Path, frames: int, size: tuple[int, int]) -> None:
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8), (9, 9), 0)  # texture, not flat colour
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    for index in range(frames):
        writer.write(np.roll(base, 4 * index, axis=1))
    writer.release()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=300)
    parser.add_argument("--capture", default="1280x480", help="the side-by-side frame, both eyes")
    parser.add_argument("--size", default="320x240", help="each eye as published")
    args = parser.parse_args()
    size = parse_size(args.size)
    with tempfile.TemporaryDirectory() as directory:
        source = Path(directory) / "stereo.avi"
        write_stream(source, args.pairs + 1, parse_size(args.capture))
        camera = HeadCamera(CameraSpec(str(source))).open()
        stages: dict[str, list[float]] = {"read": [], "eyes": [], "jpeg": []}
        for _ in range(args.pairs):
            t0 = time.perf_counter()
            frames, _ = camera.read_frames()
            t1 = time.perf_counter()
            left, right = camera.split_eyes(frames, size)
            t2 = time.perf_counter()
            for image in (left, right):
                M.CameraFrame.from_image(image, index=0, time=0.0, stamp=0.0, jpeg_quality=85)
            t3 = time.perf_counter()
            for stage, seconds in zip(stages, (t1 - t0, t2 - t1, t3 - t2), strict=True):
                stages[stage].append(seconds * 1e3)
        camera.close()
    total = np.sum([stages[s] for s in stages], axis=0)
    print(f"head camera: {args.capture} side by side -> 2 x {size[0]}x{size[1]}, {args.pairs} pairs")
    for stage, values in (*stages.items(), ("total", total)):
        print(f"  {stage:5s} median {np.median(values):6.2f} ms  p99 {np.percentile(values, 99):6.2f} ms")
    load = 30 * (np.median(stages["read"]) + np.median(stages["eyes"])) + 15 * np.median(stages["jpeg"])
    print(f"  a 30 fps camera published at 15 pairs/s: {load / 10:.1f} % of one core")


if __name__ == "__main__":
    main()
