"""What every whole-body controller offers the control loop.

A controller turns the robot's state and a ULC command into 29 joint position
targets (DDS order) once per control tick (50 Hz).  ``capabilities`` names the
command groups it actually tracks, so the evaluation reports "/" for the rest.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ulc_teleop.robots.base import LowState

CONTROL_HZ = 50.0
# The controllers a robot can be driven by, by name (``sim_runner.make_controller`` builds them).
CONTROLLER_NAMES: tuple[str, ...] = ("baseline", "ulc")
CONTROL_DT = 1.0 / CONTROL_HZ

# Command groups a controller may track (metric names in parentheses):
# velocity (E_v), yaw_rate (E_w), height (E_h), torso_yaw/pitch/roll (E_y, E_p, E_r), arms (E_a).
ALL_CAPABILITIES = ("velocity", "yaw_rate", "height", "torso_yaw", "torso_pitch", "torso_roll", "arms")


class Controller(ABC):
    name: str = "controller"
    policy_version: str = ""
    capabilities: tuple[str, ...] = ()
    # Operating range per command field, for evaluation sampling: name -> (low, high).
    command_range: dict[str, tuple[float, float]] = {}

    @abstractmethod
    def reset(self, state: LowState) -> None: ...

    @abstractmethod
    def compute(self, state: LowState, command: np.ndarray) -> np.ndarray:
        """Joint position targets (29, DDS order) for this tick."""
