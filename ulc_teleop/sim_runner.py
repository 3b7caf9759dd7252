"""Headless simulation: the G1 in MuJoCo under a controller, a status line per second."""

from __future__ import annotations

import time

from ulc_teleop.robots.base import LowCmd
from ulc_teleop.robots.mujoco_backend import MujocoG1

CONTROL_DT = 0.02


def run_headless(seconds: float, scene: str = "flat", controller: str = "hold", realtime: bool = False) -> int:
    robot = MujocoG1(scene=scene, realtime=realtime)
    robot.connect()
    state = robot.read_state()
    if controller != "hold":
        print(f"controller {controller!r} is not built yet; holding the default pose with PD")
    robot.send_command(LowCmd.hold(state.q))
    wall_start = time.perf_counter()
    next_report = 1.0
    steps = int(round(seconds / CONTROL_DT))
    for _ in range(steps):
        state = robot.step(CONTROL_DT)
        if state.time + 1e-9 >= next_report:
            wall = time.perf_counter() - wall_start
            print(f"t={state.time:6.2f}s  rtf={state.time / wall:7.1f}x  base_height={robot.sim.base_position()[2]:.3f}m", flush=True)
            next_report += 1.0
    robot.disconnect()
    return 0
