"""The kinematic pelvis-height estimate a real robot records, against the simulator's truth."""

from __future__ import annotations

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.loop import ControlLoop
from ulc_teleop.controller.ulc_policy import UlcController
from ulc_teleop.robots.kinematics import PelvisHeightEstimator
from ulc_teleop.robots.mujoco_backend import MujocoG1


def test_the_estimate_follows_the_true_pelvis_height_standing_walking_and_squatting():
    estimate = PelvisHeightEstimator()
    robot = MujocoG1()
    robot.connect()
    loop = ControlLoop(robot, UlcController.load_default())
    truth, estimated = [], []
    try:
        for step in range(500):
            command = C.default_command()
            command[C.index("vx")] = 0.3 if 100 <= step < 250 else 0.0
            command[C.index("height")] = 0.5 if step >= 250 else 0.75
            loop.submit(command)
            state = loop.tick().state
            truth.append(robot.sim.base_position()[2])
            estimated.append(estimate(state.q, state.pelvis_imu.quaternion))
    finally:
        robot.disconnect()
    truth, estimated = np.array(truth), np.array(estimated)
    assert truth.max() - truth.min() > 0.2  # it stood, walked and squatted
    assert np.abs(estimated - truth).mean() < 0.005 and np.abs(estimated - truth).max() < 0.03
