"""The 50 Hz control loop: state → command → controller → safety → motors.

The loop owns nothing but the wiring.  Commands arrive through
:meth:`ControlLoop.submit` (from the bus or a script), pass the validator
(NaN rejected, ranges clamped) and are timestamped in robot time for the
watchdog (their arrival, not their sender's stamp: the operator's clock is
another machine's, so a burst of delayed commands counts as a live stream).
With a ``limiter`` (the robot node has one) the controller is given the command
moved toward the latest one at ``commands.MAX_RATE``, whoever sent it (a
console restarted at the standing command, a script, a stream resuming after a
hold).  An e-stop held on the robot itself damps it.  A controller that raises
damps the robot (``controller_error``) instead of ending the loop, so the motors keep getting commands and an e-stop
or re-arm still reaches them.  Stepping the sim as fast as possible makes a run
deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ulc_teleop.controller.base import CONTROL_DT, Controller
from ulc_teleop.controller.commands import VELOCITY, CommandValidator, default_command
from ulc_teleop.controller.processing import RateLimiter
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
    targets: np.ndarray  # the position targets sent; in DAMP (no stiffness, no target) the joints' positions after the tick
    mode: Mode  # the mode the motor command was sent in


@dataclass
class ControlLoop:
    robot: RobotBackend
    controller: Controller
    safety: SafetyLayer = field(default_factory=SafetyLayer)
    validator: CommandValidator = field(default_factory=CommandValidator)
    limiter: RateLimiter | None = None  # None: the controller is given each command as it came (the evaluation's goals)

    def __post_init__(self):
        self.restart()

    def restart(self) -> None:
        """Start from the robot as it is now, at the standing command, the watchdog counting from now.

        Also what a simulator reset needs: the keyframe takes the robot's clock back, and a command
        stamped on the old clock would look fresh until the clock caught up with it.  A restart
        re-arms (``SafetyLayer.rearm``): it leaves HOLD or DAMP, so only an explicit start-over calls
        it (building the loop, the sim's ``reset`` request, the node taking over after the real
        robot's stand-up), never a trip's own recovery.
        """
        self.state = self.robot.read_state()
        self.command = default_command()
        self.command_time = self.state.time
        if self.limiter is not None:
            self.limiter.reset(self.command)
        self.safety.rearm(self.state)
        self.controller.reset(self.state)

    def rearm(self) -> bool:
        """Leave HOLD or DAMP on purpose (``SafetyLayer.rearm``); the controller starts afresh from the
        robot as it is.  False, and nothing changed, when the loop was running."""
        if not self.safety.rearm(self.state):
            return False
        if self.limiter is not None:  # from standing in place, whatever it was given before
            self.limiter.reset(hold_command(self.command))
        self.controller.reset(self.state)
        return True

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
        if self.robot.estop_pressed():
            self.safety.trip("robot_estop", Mode.DAMP, self.state, "e-stop held on the robot")
        mode = self.safety.update(self.state, self.state.time - self.command_time)
        targets, command = None, self.command
        if mode is not Mode.DAMP:
            command = self.command if mode is Mode.RUN else hold_command(self.command)
            if self.limiter is not None:
                command = self.limiter.step(command)
            try:
                targets = self.controller.compute(self.state, command)
            except Exception as error:  # noqa: BLE001 - any controller failure must end in damping, not a dead loop
                self.safety.trip("controller_error", Mode.DAMP, self.state, f"{type(error).__name__}: {error}")
        low_cmd = self.safety.command(self.state, targets)
        sent_mode = self.safety.mode
        self.robot.send_command(low_cmd)
        self.state = self.robot.step(CONTROL_DT)
        self.safety.check_state(self.state)  # a bad reading damps now, before anyone acts on it
        sent_targets = np.array(self.state.q if sent_mode is Mode.DAMP else low_cmd.q)
        return TickResult(self.state, command.copy(), sent_targets, sent_mode)
