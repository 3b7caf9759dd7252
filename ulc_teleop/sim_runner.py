"""Headless simulation: the G1 in MuJoCo under a controller, a status line per second.

With a controller, a short scripted command sequence plays (stand, walk
forward, turn, twist the torso, stand) so a run shows the robot moving.
"""

from __future__ import annotations

import time

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.loop import ControlLoop
from ulc_teleop.controller.safety import SafetyLayer
from ulc_teleop.robots.base import LowCmd
from ulc_teleop.robots.mujoco_backend import MujocoG1

CONTROL_DT = 0.02

# (start time s, field -> value); each phase starts from the default command.
SCRIPT = (
    (0.0, {}),
    (2.0, {"vx": 0.4}),
    (6.0, {"wz": 0.6}),
    (9.0, {"torso_yaw": 0.4}),
    (12.0, {}),
)


def scripted_command(t: float) -> np.ndarray:
    command = C.default_command()
    for start, fields in SCRIPT:
        if t >= start:
            command = C.default_command()
            for name, value in fields.items():
                command[C.index(name)] = value
    return command


def make_controller(name: str):
    if name == "baseline":
        from ulc_teleop.controller.baseline import BaselineController

        return BaselineController()
    if name == "ulc":
        from ulc_teleop.controller.ulc_policy import UlcController

        return UlcController.load_default()
    raise ValueError(f"unknown controller {name!r}")


def run_headless(seconds: float, scene: str = "flat", controller: str = "baseline", realtime: bool = False) -> int:
    robot = MujocoG1(scene=scene, realtime=realtime)
    robot.connect()
    loop = None
    if controller == "hold":
        robot.send_command(LowCmd.hold(robot.read_state().q))
    else:
        safety = SafetyLayer(on_event=lambda e: print(f"safety: {e.kind} -> {e.mode.value}: {e.detail}", flush=True))
        loop = ControlLoop(robot, make_controller(controller), safety)
    wall_start = time.perf_counter()
    next_report = 1.0
    state = robot.read_state()
    for _ in range(int(round(seconds / CONTROL_DT))):
        if loop is None:
            state = robot.step(CONTROL_DT)
            mode = "hold"
        else:
            loop.submit(scripted_command(state.time))
            result = loop.tick()
            state, mode = result.state, result.mode.value
        if state.time + 1e-9 >= next_report:
            wall = time.perf_counter() - wall_start
            base = robot.sim.base_position()
            print(f"t={state.time:6.2f}s  rtf={state.time / wall:6.1f}x  mode={mode}  base_height={base[2]:.3f}m  "
                  f"x={base[0]:+.2f}m y={base[1]:+.2f}m", flush=True)
            next_report += 1.0
    robot.disconnect()
    return 0
