"""Physics and rendering throughput of the G1 model.

Prints: single-core physics steps/s (PD in the actuators, training collision
profile), batched training-env steps/s (mujoco.rollout, all cores), and
offscreen render ms/frame for one head camera at 640x480 and 320x240.
"""

from __future__ import annotations

import argparse
import os
import time

import ulc_teleop  # noqa: F401  (must precede mujoco: it selects the offscreen GL backend)
import mujoco
from ulc_teleop.robots.g1.joints import G1_JOINTS
from ulc_teleop.robots.mujoco_backend import MujocoG1


def physics_steps_per_second(collision: str, seconds: float) -> float:
    robot = MujocoG1(collision=collision)
    robot.connect()
    model, data = robot.model, robot.data
    data.ctrl[:] = G1_JOINTS.kp * G1_JOINTS.default
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(200):
            mujoco.mj_step(model, data)
        steps += 200
        if data.qpos[2] < 0.4:
            mujoco.mj_resetDataKeyframe(model, data, model.key("default").id)
    return steps / (time.perf_counter() - start)


def training_env_steps_per_second(num_envs: int, seconds: float) -> float:
    import torch

    from ulc_teleop.controller.training.config import TaskCfg
    from ulc_teleop.controller.training.env import UlcEnv

    env = UlcEnv(TaskCfg(num_envs=num_envs))
    actions = torch.zeros(num_envs, 29)
    env.step(actions)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.step(actions)
        steps += num_envs
    env.close()
    return steps / (time.perf_counter() - start)


def render_ms(width: int, height: int, frames: int) -> float:
    robot = MujocoG1(scene="tabletop")
    robot.connect()
    robot.sim.render("head_left", width, height)
    start = time.perf_counter()
    for _ in range(frames):
        robot.sim.render("head_left", width, height)
    elapsed = (time.perf_counter() - start) / frames * 1000
    robot.disconnect()
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    for profile in ("training", "full"):
        print(f"physics steps/s, one core, {profile} collision: {physics_steps_per_second(profile, args.seconds):,.0f}")
    for n in (64, 128, 256):
        print(f"training env steps/s (policy steps, decimation 4), {n} envs: {training_env_steps_per_second(n, args.seconds):,.0f}")
    for width, height in ((640, 480), (320, 240)):
        print(f"render {width}x{height} ({os.environ['MUJOCO_GL']}): {render_ms(width, height, 50):.1f} ms/frame")


if __name__ == "__main__":
    main()
