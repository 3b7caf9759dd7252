"""Headless simulation: the G1 in MuJoCo under a controller, driven over the bus.

A scripted operator publishes ULC commands on ``cmd`` (stand, walk forward,
turn, twist the torso, stand); the robot node picks them up from the bus like
any remote operator's, and a status line is printed each second of sim time.
The sim runs as fast as the CPU allows unless ``realtime``; each published
command is awaited on the node's side before the tick, so a fast run stays
deterministic and never trips the watchdog spuriously.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import CONTROL_DT
from ulc_teleop.robots.mujoco_backend import MujocoG1

COMMAND_WAIT = 1.0  # s of wall time to wait for a command to cross the bus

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


def make_controller(name: str, policy: str | None = None, trained_ranges: bool = False):
    """A controller by name; ``policy`` picks a ULC ONNX file (default: the newest shipped one),
    ``trained_ranges`` limits a ULC policy's operating range to the command ranges it was trained on."""
    if name == "baseline":
        from ulc_teleop.controller.baseline import BaselineController

        return BaselineController()
    if name == "ulc":
        from ulc_teleop.controller.ulc_policy import UlcController, newest_policy

        return UlcController(Path(policy) if policy else newest_policy(), trained_ranges=trained_ranges)
    raise ValueError(f"unknown controller {name!r}")


def run_headless(seconds: float, scene: str = "flat", controller: str = "ulc", realtime: bool = False,
                 connect: list[str] | None = None, listen: list[str] | None = None) -> int:
    from ulc_teleop.app.robot_node import NodeConfig, RobotNode
    from ulc_teleop.transport import messages as M
    from ulc_teleop.transport.bus import Bus

    robot = MujocoG1(scene=scene, realtime=False)
    robot.connect()
    with Bus(connect=connect, listen=listen) as bus:
        node = RobotNode(bus, robot, make_controller(controller), NodeConfig(camera_fps=0.0))
        safety = bus.subscribe("safety", lambda e: print(f"safety: {e.kind} -> {e.mode}: {e.detail}", flush=True))
        wall_start = time.perf_counter()
        next_report, state_time = 1.0, robot.read_state().time
        source = M.new_source("scripted")
        for seq in range(int(round(seconds / CONTROL_DT))):
            now = time.time()
            bus.publish("cmd", M.Command(values=scripted_command(state_time), seq=seq, stamp=now, operator_stamp=now,
                                         source=source))
            node.wait_for_command(seq + 1, COMMAND_WAIT)
            result = node.tick()
            state_time = result.state.time
            if realtime:
                time.sleep(max(0.0, state_time - (time.perf_counter() - wall_start)))
            if state_time + 1e-9 >= next_report:
                wall = time.perf_counter() - wall_start
                base = robot.sim.base_position()
                print(f"t={state_time:6.2f}s  rtf={state_time / wall:6.1f}x  mode={result.mode.value}  "
                      f"base_height={base[2]:.3f}m  x={base[0]:+.2f}m y={base[1]:+.2f}m  "
                      f"cmd_latency={node.last_command_latency * 1e3:.2f}ms", flush=True)
                next_report += 1.0
        safety.undeclare()
        node.close()
    robot.disconnect()
    return 0
