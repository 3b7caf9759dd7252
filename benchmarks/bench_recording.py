"""Recording throughput: two head cameras rendered by MujocoG1, encoded into a LeRobot dataset.

    .venv/bin/python benchmarks/bench_recording.py [--seconds 5] [--sizes 320x240,640x480] [--codecs libsvtav1,h264]

For each image size and codec:

* ``render``: MuJoCo stereo renders alone (ms per left+right pair).  The robot
  moves (waist yaw and arms follow sines, set kinematically) so consecutive
  frames differ as in teleoperation and the encoder gets real work.
* ``encode``: ``Recorder.add_frame`` fed pre-rendered frames as fast as it
  accepts them (the streaming encoder threads apply back-pressure), then
  ``save_episode``; frames/s = frames / (feeding + save).
* ``record``: render + ``add_frame`` in one loop, as a recorder next to the
  sim would run: the sustained frames/s.
* the time share of encoding vs rendering, as process CPU time per frame of
  the render-only and encode-only phases (thread attribution would not work:
  Mesa's llvmpipe renders in its own threads, like the encoders).
* ``save_episode`` wall time (encode flush + parquet + finalize + commit +
  reopen for the next episode) and the dataset size per minute of recording.

The CPU may be shared (e.g. with a training job): the load average is
printed with the results.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np

from ulc_teleop.controller import commands
from ulc_teleop.recording.recorder import Recorder
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS, WAIST_JOINTS
from ulc_teleop.robots.mujoco_backend import MujocoG1
from ulc_teleop.transport.messages import RobotState

FPS = 30


class MovingRobot:
    """MujocoG1 posed kinematically along a smooth trajectory (no controller needed to move the cameras)."""

    def __init__(self):
        import mujoco

        self.mujoco = mujoco
        self.robot = MujocoG1()
        self.robot.connect()
        self.robot.reset()
        model = self.robot.model
        self.qpos_index = np.array([model.joint(n).qposadr[0] for n in G1_JOINTS.names])
        self.frame = 0

    def advance(self) -> RobotState:
        t = self.frame / FPS
        self.frame += 1
        q = G1_JOINTS.default.copy()
        q[WAIST_JOINTS[0]] = 0.6 * np.sin(0.8 * t)
        q[ARM_JOINTS] += 0.4 * np.sin(1.5 * t + np.arange(len(ARM_JOINTS)))
        data = self.robot.data
        data.qpos[self.qpos_index] = q
        self.mujoco.mj_forward(self.robot.model, data)
        state = self.robot.read_state()
        sim = self.robot.sim
        return RobotState(
            tick=self.frame, time=t, q=state.q, dq=state.dq, tau_est=state.tau_est,
            pelvis_quat=state.pelvis_imu.quaternion, pelvis_gyro=state.pelvis_imu.gyroscope,
            pelvis_accel=state.pelvis_imu.accelerometer, torso_quat=state.torso_imu.quaternion,
            torso_gyro=state.torso_imu.gyroscope, stamp=time.time(), base_pos=sim.base_position(),
            base_quat=sim.base_quaternion(), base_lin_vel=sim.base_linear_velocity(), joint_targets=q,
            command=commands.default_command(), mode="run",
        )

    def render(self, size):
        return self.robot.sim.render_stereo(*size)

    def close(self):
        self.robot.disconnect()


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def dataset_bytes(root: Path) -> int:
    return sum(p.stat().st_size for d in ("data", "videos", "meta") for p in (root / d).rglob("*") if p.is_file())


def bench(size, codec: str, seconds: float, workdir: Path) -> dict:
    robot = MovingRobot()
    result = {"size": f"{size[0]}x{size[1]}", "codec": codec}

    # render alone
    robot.render(size)
    frames, started, cpu0 = [], time.perf_counter(), _cpu()
    while time.perf_counter() - started < min(seconds, 3.0) or len(frames) < 10:
        state = robot.advance()
        frames.append((state, *robot.render(size)))
    result["render_ms_per_pair"] = 1000 * (time.perf_counter() - started) / len(frames)
    result["render_cpu_ms_per_frame"] = 1000 * (_cpu() - cpu0) / len(frames)

    root = workdir / f"{codec}_{size[0]}x{size[1]}"
    recorder = Recorder(root, "bench/recording", fps=FPS, image_size=size, vcodec=codec, min_free_bytes=0)

    # encode alone, fed pre-rendered frames
    recorder.start_episode("encode only")
    count, started, cpu0 = 0, time.perf_counter(), _cpu()
    while time.perf_counter() - started < seconds:
        state, left, right = frames[count % len(frames)]
        recorder.add_frame(state, left, right, 0.01)
        count += 1
    fed = time.perf_counter() - started
    recorder.save_episode()
    total = time.perf_counter() - started
    result.update(encode_fps=count / total, encode_feed_fps=count / fed, encode_frames=count,
                  encode_cpu_ms_per_frame=1000 * (_cpu() - cpu0) / count, save_episode_s=recorder.last_save_s)
    render_cpu, encode_cpu = result["render_cpu_ms_per_frame"], result["encode_cpu_ms_per_frame"]
    result["encode_cpu_share"] = encode_cpu / (render_cpu + encode_cpu)
    size_before = dataset_bytes(root)

    # render + record in one loop
    recorder.start_episode("render and record")
    count, render_s, add_s = 0, 0.0, 0.0
    cpu0, started = _cpu(), time.perf_counter()
    while time.perf_counter() - started < seconds:
        t0 = time.perf_counter()
        state = robot.advance()
        left, right = robot.render(size)
        t1 = time.perf_counter()
        recorder.add_frame(state, left, right, 0.01)
        t2 = time.perf_counter()
        render_s += t1 - t0
        add_s += t2 - t1
        count += 1
    loop_s = time.perf_counter() - started
    recorder.save_episode()
    recorded = dataset_bytes(root) - size_before
    result.update(
        record_fps=count / loop_s, record_frames=count, record_cpu_ms_per_frame=1000 * (_cpu() - cpu0) / count,
        record_render_wall_share=render_s / loop_s, record_add_frame_wall_share=add_s / loop_s,
        save_episode_s_2=recorder.last_save_s, save_episode_steps=recorder.last_save_steps, mb_per_minute=recorded / 1e6 / (count / FPS) * 60,
    )
    recorder.close()
    robot.close()
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="per measurement")
    parser.add_argument("--sizes", default="320x240,640x480")
    parser.add_argument("--codecs", default="libsvtav1,h264")
    parser.add_argument("--keep", metavar="DIR", help="write the datasets here and keep them")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    args = parser.parse_args(argv)
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    workdir = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_recording_"))
    workdir.mkdir(parents=True, exist_ok=True)
    results = []
    try:
        for codec in args.codecs.split(","):
            for size in sizes:
                result = bench(size, codec, args.seconds, workdir)
                results.append(result)
                print(f"{result['codec']:>9} {result['size']:>8}: render {result['render_ms_per_pair']:6.1f} ms/pair | "
                      f"encode-only {result['encode_fps']:6.1f} fps | render+record {result['record_fps']:5.1f} fps "
                      f"| CPU/frame: render {result['render_cpu_ms_per_frame']:5.1f} ms, encode {result['encode_cpu_ms_per_frame']:5.1f} ms "
                      f"({100 * result['encode_cpu_share']:3.0f}% encoding) | "
                      f"save_episode {result['save_episode_s']:.2f}/{result['save_episode_s_2']:.2f} s | "
                      f"{result['mb_per_minute']:5.1f} MB/min", flush=True)
                print("           save_episode steps (s): " + ", ".join(f"{k} {v:.2f}" for k, v in result["save_episode_steps"].items()))
    finally:
        if not args.keep:
            shutil.rmtree(workdir, ignore_errors=True)
    load = os.getloadavg()
    print(f"cpus {os.cpu_count()}, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}")
    if args.json:
        Path(args.json).write_text(json.dumps({"results": results, "loadavg": load, "cpus": os.cpu_count()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
