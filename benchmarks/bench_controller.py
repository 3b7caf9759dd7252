"""Controller step latency: observation build + inference + action processing.

Prints p50/p99 over many ticks for the baseline (holosoma legs + PD arms) and
the ULC policy (newest shipped policy, or a freshly initialised actor exported
the same way when none ships yet).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.baseline import BaselineController
from ulc_teleop.controller.ulc_policy import UlcController, newest_policy
from ulc_teleop.robots.mujoco_backend import MujocoG1


def ulc_controller() -> tuple[UlcController, str]:
    try:
        return UlcController(newest_policy()), "shipped"
    except FileNotFoundError:
        from ulc_teleop.controller.training.trainer import Trainer

        directory = Path(tempfile.mkdtemp())
        trainer = Trainer(directory / "run", num_envs=2, nthread=1)
        return UlcController(trainer.export(directory, "untrained")), "untrained (no policy shipped)"


def latency(controller, ticks: int = 2000) -> np.ndarray:
    robot = MujocoG1()
    robot.connect()
    state = robot.read_state()
    controller.reset(state)
    command = C.default_command()
    samples = []
    for _ in range(ticks):
        start = time.perf_counter()
        controller.compute(state, command)
        samples.append(time.perf_counter() - start)
    robot.disconnect()
    return np.array(samples) * 1e6


def main() -> None:
    ulc, origin = ulc_controller()
    for name, controller in (("baseline", BaselineController()), (f"ulc [{origin}]", ulc)):
        us = latency(controller)
        print(f"{name}: controller step p50 {np.percentile(us, 50):.0f} us, p99 {np.percentile(us, 99):.0f} us")


if __name__ == "__main__":
    main()
