"""The safety layer between any controller and the motors.

Every tick it (1) clamps targets so that no joint is pushed into its hard stop
(:class:`TargetClamp`), (2) keeps each target within what the motor can push with
its stiffness (|kp·(q* − q)| ≤ τ_max), and (3) decides the mode:

  RUN   → controller targets pass through;
  HOLD  → stand in place: the controller keeps balancing on the last command
          with zero velocity (a bare PD posture hold cannot balance a G1 at
          its motor gains, so there is none: no controller output means DAMP);
  DAMP  → zero stiffness, joint damping only (the robot sinks, slowly and safely).

A stale command stream (watchdog) puts the robot in HOLD; after ``hold_seconds``
in HOLD without recovery, or on an e-stop or a base
tilt beyond ``max_tilt``, it goes to DAMP.  So does a state or a controller
output that is not finite, or a reading no robot can give (an IMU quaternion
that is not a rotation, a joint far past its hard stop): a glitched sensor sample
or a poisoned policy must never become a stiff target (NaN passes every clamp).  Fresh commands bring HOLD (not DAMP)
back to RUN.  Leaving DAMP needs an explicit :meth:`SafetyLayer.rearm`, after
which the stiffness can rise from zero over ``rearm_ramp_seconds`` (the real
robot's path does), so a robot that sank is not snapped back to its targets; a
re-arm of a robot that is not damping changes nothing.  Every
trip is reported through ``on_event`` (the bus publishes it).
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ulc_teleop.controller.frames import projected_gravity
from ulc_teleop.controller.processing import quintic_blend
from ulc_teleop.robots.base import LowCmd, LowState
from ulc_teleop.robots.g1.joints import G1_JOINTS


class Mode(enum.Enum):
    RUN = "run"
    HOLD = "hold"
    DAMP = "damp"


@dataclass(frozen=True)
class SafetyEvent:
    kind: str  # watchdog, tilt, estop, robot_estop, hold_timeout, nan_command, non_finite_state, implausible_state, non_finite_targets, no_targets, controller_error, rearm, recovered
    mode: Mode
    detail: str
    time: float


# rad between the pelvis z axis and vertical past which the robot counts as falling: the safety layer
# damps, a training episode ends and the evaluation counts a fall, all at this one tilt.
MAX_TILT = 1.0


@dataclass
class SafetyConfig:
    watchdog_seconds: float = 0.25
    hold_seconds: float = 5.0
    max_tilt: float = MAX_TILT
    limit_margin: float = 0.02  # rad kept clear of the hard joint limits
    rearm_ramp_seconds: float = 0.0  # after a re-arm, kp rises from 0 to full along a quintic over this long
    quaternion_norm_tolerance: float = 0.1  # |‖q‖ − 1| beyond this: not a rotation (an IMU not yet up reports zeros)
    joint_reading_margin: float = 0.3  # rad past a hard joint limit that no encoder of a working joint reads


def implausible_fields(state: LowState, config: SafetyConfig) -> list[str]:
    """Finite readings no working robot gives: IMU quaternions that are not rotations, joints far past their limits."""
    bad = []
    for imu in ("pelvis_imu", "torso_imu"):
        norm = float(np.linalg.norm(getattr(state, imu).quaternion))
        if abs(norm - 1.0) > config.quaternion_norm_tolerance:
            bad.append(f"{imu}.quaternion (norm {norm:.2f})")
    beyond = np.flatnonzero((state.q < G1_JOINTS.lower - config.joint_reading_margin)
                            | (state.q > G1_JOINTS.upper + config.joint_reading_margin))
    if beyond.size:
        bad.append("q of " + ", ".join(G1_JOINTS.names[i] for i in beyond))
    return bad


def non_finite_fields(state: LowState) -> list[str]:
    """The names of ``state``'s readings that hold a NaN or an infinity."""
    readings = {"q": state.q, "dq": state.dq, "tau_est": state.tau_est}
    for imu in ("pelvis_imu", "torso_imu"):
        for reading in ("quaternion", "gyroscope", "accelerometer"):
            readings[f"{imu}.{reading}"] = getattr(getattr(state, imu), reading)
    return [name for name, value in readings.items() if not np.all(np.isfinite(value))]


class TargetClamp:
    """Joint-limit and torque-limit aware clamp of position targets, shared by the safety layer and the training env.

    A target may lie past a joint's limit (less ``margin``) by no more than the joint stands
    inside it: the PD then pulls a joint far from its stop with up to its full torque, and a joint
    at the stop with none into it (at q = limit the bound is the limit itself).  Clipping targets
    into the limits instead, as the safety layer did up to session 37, cut the pull to
    kp·(limit − q): with both arms raised forward ulc_g1_v9's waist pitch (kp 28.5 N·m/rad) sagged
    to +0.43 rad under a −0.52 target, 26 N·m of its 50, and the torso bent 0.66 rad for an
    upright command (docs/results.md item 59).  Training never clipped, so the policy had learnt
    a stronger waist and ankles than the robot gave it; the env now clamps with this class too.

    Only the stiffness's pull counts, not the damping's −kd·dq: folding that in would move
    a fast joint's target along its motion to make room for the damping, so the clamp would
    weaken the braking.  The motor's driver saturates the sum at its own limit anyway.
    """

    def __init__(self, margin: float):
        self.lower = G1_JOINTS.lower + margin
        self.upper = G1_JOINTS.upper - margin
        self.reach = G1_JOINTS.torque_reach

    def __call__(self, targets: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Targets (…, 29) clamped for measured joint angles q (…, 29)."""
        within_torque = np.clip(targets, q - self.reach, q + self.reach)
        low = self.lower - np.maximum(q - self.lower, 0.0)
        high = self.upper + np.maximum(self.upper - q, 0.0)
        return np.clip(within_torque, low, high)


@dataclass
class SafetyLayer:
    config: SafetyConfig = field(default_factory=SafetyConfig)
    on_event: Callable[[SafetyEvent], None] = lambda event: None
    mode: Mode = Mode.RUN
    trips: int = 0
    _hold_since: float = 0.0
    _rearmed_at: float | None = None

    def __post_init__(self):
        self.clamp_targets = TargetClamp(self.config.limit_margin)

    def trip(self, kind: str, mode: Mode, state: LowState, detail: str = "") -> None:
        if mode is Mode.HOLD and self.mode is not Mode.RUN:
            return
        if mode is Mode.DAMP and self.mode is Mode.DAMP:
            return
        if mode is Mode.HOLD:
            self._hold_since = state.time
        self.mode = mode
        self.trips += 1
        self.on_event(SafetyEvent(kind, mode, detail, state.time))

    def estop(self, state: LowState) -> None:
        self.trip("estop", Mode.DAMP, state, "operator e-stop")

    def rearm(self, state: LowState) -> bool:
        """Leave HOLD or DAMP on purpose; the caller resets the controller when this returns True.

        Only leaving DAMP ramps the stiffness up: the motors were limp.  In HOLD they are still
        stiff, and in RUN there is nothing to leave, so a re-arm there changes nothing: a ramp
        started under a standing robot would drop its stiffness to zero and fold it.
        """
        if self.mode is Mode.RUN:
            return False
        if self.mode is Mode.DAMP and self.config.rearm_ramp_seconds > 0:
            self._rearmed_at = state.time
        self.mode = Mode.RUN
        self.on_event(SafetyEvent("rearm", Mode.RUN, "operator re-armed", state.time))
        return True

    def check_state(self, state: LowState) -> bool:
        """Damp on a reading that is not finite or not plausible; True when the state can be acted on."""
        if bad := non_finite_fields(state):
            self.trip("non_finite_state", Mode.DAMP, state, "non-finite " + ", ".join(bad))
            return False
        if bad := implausible_fields(state, self.config):
            self.trip("implausible_state", Mode.DAMP, state, "implausible " + ", ".join(bad))
            return False
        return True

    def update(self, state: LowState, command_age: float) -> Mode:
        """Advance the mode for this tick from the state's readings, tilt, command age and hold time."""
        if not self.check_state(state):
            return self.mode
        gravity = projected_gravity(state.pelvis_imu.quaternion)
        tilt = float(np.arccos(np.clip(-gravity[2], -1.0, 1.0)))
        if not tilt <= self.config.max_tilt:  # NaN-proof, though check_state leaves none
            self.trip("tilt", Mode.DAMP, state, f"base tilt {tilt:.2f} rad > {self.config.max_tilt:.2f}")
        stale = command_age > self.config.watchdog_seconds
        if self.mode is Mode.RUN and stale:
            self.trip("watchdog", Mode.HOLD, state, f"no command for {command_age:.2f} s")
        elif self.mode is Mode.HOLD and not stale:
            self.mode = Mode.RUN
            self.on_event(SafetyEvent("recovered", Mode.RUN, "command stream back", state.time))
        if self.mode is Mode.HOLD and state.time - self._hold_since > self.config.hold_seconds:
            self.trip("hold_timeout", Mode.DAMP, state, f"held {self.config.hold_seconds:.1f} s without commands")
        return self.mode

    def command(self, state: LowState, targets: np.ndarray | None) -> LowCmd:
        """The motor command for this tick in the current mode."""
        if self.mode is Mode.DAMP:
            return LowCmd.damping()
        if targets is None:  # no controller output outside DAMP: nothing is safe to hold stiffly
            self.trip("no_targets", Mode.DAMP, state, "no controller output")
            return LowCmd.damping()
        if not np.all(np.isfinite(targets)):
            bad = np.flatnonzero(~np.isfinite(targets))
            self.trip("non_finite_targets", Mode.DAMP, state, f"controller gave non-finite targets at motors {bad.tolist()}")
            return LowCmd.damping()
        command = LowCmd.hold(self.clamp_targets(targets, state.q))
        if self._rearmed_at is not None:
            stiffness = float(quintic_blend((state.time - self._rearmed_at) / self.config.rearm_ramp_seconds))
            command.kp = command.kp * stiffness
            if stiffness >= 1.0:
                self._rearmed_at = None
        return command
