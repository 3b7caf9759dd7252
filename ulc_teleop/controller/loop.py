"""The 50 Hz control loop: state → command → controller → safety → motors.

The loop owns nothing but the wiring.  Commands arrive through
:meth:`ControlLoop.submit` (from the bus or a script), pass the validator
(NaN rejected, ranges clamped) and are timestamped in robot time for the
watchdog.  An e-stop held on the robot itself damps it.  A controller that raises damps the robot (``controller_error``)
instead of ending the loop, so the motors keep getting commands and an e-stop
or re-arm still reaches them.  Stepping the sim as fast as possible makes a run
deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ulc_teleop.controller.base import CONTROL_DT, Controller
from ulc_teleop.controller.commands import VELOCITY, CommandValidator, default_command
from ulc_teleop.controller.safety import Mode, SafetyEvent, SafetyLayer
from ulc_teleop.robots.base import LowState, RobotBackend


def hold_command(command: np.ndarray) -> np.ndarray:
    """Stand in place: the last command with zero velocity (posture kept)."""
    held = command.copy()
    held[VELOCITY] = 0.0
    return held


@dataclass
class TickResult:
    """One tick, as a recorder must see it to label the robot's motion truthfully."""

    state: LowState  # after the tick
    command: np.ndarray  # what the controller was given: in HOLD the held command, in DAMP the last accepted one
    targets: np.ndarray  # the position targets sent; in DAMP (no stiffness, no target) the joints' positions
    mode: Mode  # the mode the motor command was sent in


@dataclass
class ControlLoop:
    robot: RobotBackend
    controller: Controller
    safety: SafetyLayer = field(default_factory=SafetyLayer)
    validator: CommandValidator = field(default_factory=CommandValidator)

    def __post_init__(self):
        self.state = self.robot.read_state()
        self.command = default_command()
        self.command_time = self.state.time
        self.controller.reset(self.state)

    def submit(self, command) -> np.ndarray:
        """Accept an operator command now; returns the command actually used."""
        rejected = self.validator.rejected
        self.command = self.validator(command)
        if self.validator.rejected > rejected:
            self.safety.on_event(SafetyEvent("nan_command", self.safety.mode, "non-finite command rejected", self.state.time))
            return self.command
        self.command_time = self.state.time
        return self.command

    def tick(self) -> TickResult:
        previous = self.safety.mode
        if self.robot.estop_pressed():
            self.safety.trip("robot_estop", Mode.DAMP, self.state, "e-stop held on the robot")
        mode = self.safety.update(self.state, self.state.time - self.command_time)
        targets, command = None, self.command
        if mode is not Mode.DAMP:
            if previous is Mode.DAMP:
                self.controller.reset(self.state)
            command = self.command if mode is Mode.RUN else hold_command(self.command)
            try:
                targets = self.controller.compute(self.state, command)
            except Exception as error:  # noqa: BLE001 - any controller failure must end in damping, not a dead loop
                self.safety.trip("controller_error", Mode.DAMP, self.state, f"{type(error).__name__}: {error}")
        low_cmd = self.safety.command(self.state, targets)
        sent_mode = self.safety.mode
        sent_targets = np.array(self.state.q if sent_mode is Mode.DAMP else low_cmd.q)
        self.robot.send_command(low_cmd)
        self.state = self.robot.step(CONTROL_DT)
        return TickResult(self.state, command.copy(), sent_targets, sent_mode)
