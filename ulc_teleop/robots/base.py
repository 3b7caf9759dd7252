"""The low-level robot interface every backend implements (MuJoCo, Unitree DDS).

It mirrors what the real G1 offers over ``rt/lowstate`` / ``rt/lowcmd``: per
motor a position/velocity/torque estimate, two IMUs, and per motor a command
with Unitree's LowCmd fields (q, dq, kp, kd, tau), the motor driver computing
tau_out = kp·(q − q_meas) + kd·(dq − dq_meas) + tau every servo tick.  Things
only a simulator knows (base pose, contacts, centre of mass, rendered cameras)
live behind :meth:`RobotBackend.sim`, which a real backend does not provide.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from ulc_teleop.robots.g1.joints import G1_JOINTS

NUM_MOTORS = G1_JOINTS.count


@dataclass
class ImuState:
    quaternion: np.ndarray  # (4,) w, x, y, z: orientation in the world frame
    gyroscope: np.ndarray  # (3,) rad/s, body frame
    accelerometer: np.ndarray  # (3,) m/s², body frame, includes gravity


@dataclass
class LowState:
    """One sample of the robot's proprioception, joints in DDS motor order."""

    tick: int  # servo ticks since start
    time: float  # robot time, s
    q: np.ndarray  # (29,) rad
    dq: np.ndarray  # (29,) rad/s
    tau_est: np.ndarray  # (29,) N·m
    pelvis_imu: ImuState
    torso_imu: ImuState


@dataclass
class LowCmd:
    """Per-motor command with Unitree's LowCmd fields, DDS motor order."""

    q: np.ndarray = field(default_factory=lambda: G1_JOINTS.default.copy())
    dq: np.ndarray = field(default_factory=lambda: np.zeros(NUM_MOTORS))
    kp: np.ndarray = field(default_factory=lambda: G1_JOINTS.kp.copy())
    kd: np.ndarray = field(default_factory=lambda: G1_JOINTS.kd.copy())
    tau: np.ndarray = field(default_factory=lambda: np.zeros(NUM_MOTORS))

    @classmethod
    def hold(cls, q) -> LowCmd:
        """Stiff PD hold at ``q`` with the default gains."""
        return cls(q=np.array(q, dtype=np.float64))

    @classmethod
    def damping(cls) -> LowCmd:
        """Zero stiffness, joint damping only: the safe state to fall back to."""
        return cls(q=np.zeros(NUM_MOTORS), kp=np.zeros(NUM_MOTORS), kd=G1_JOINTS.kd.copy())


class InvalidLowCmd(ValueError):
    """A motor command with wrong shapes, non-finite numbers or values past the motors' bounds; never applied."""


# The backends' last gate, wider than the safety layer's clamps (``safety.TargetClamp``: a target
# past a joint's limit by no more than its torque reach effort/kp nor than the joint stands inside
# it; the default gains at most), so that only a command that bypassed the safety layer can meet it.
LOW_CMD_JOINT_MARGIN = 0.1  # rad past that, where a joint's stiffness is on
LOW_CMD_TARGET_OVERSHOOT = np.minimum(G1_JOINTS.torque_reach, G1_JOINTS.upper - G1_JOINTS.lower)
LOW_CMD_GAIN_CEILING = 2.0  # times the default kp and kd


def validate_low_cmd(command: LowCmd) -> None:
    """Raise :class:`InvalidLowCmd` unless every field of ``command`` is a finite (29,) vector, the
    gains lie in [0, ``LOW_CMD_GAIN_CEILING`` × default], each stiff joint's target within its limits
    ± ``LOW_CMD_TARGET_OVERSHOOT`` + ``LOW_CMD_JOINT_MARGIN``, each feed-forward torque within its motor's effort and each velocity
    target within its motor's speed: what every backend checks before a command reaches a motor."""
    fields = {}
    for name in ("q", "dq", "kp", "kd", "tau"):
        value = np.asarray(getattr(command, name))
        if value.shape != (NUM_MOTORS,):
            raise InvalidLowCmd(f"LowCmd.{name} must have shape ({NUM_MOTORS},), got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise InvalidLowCmd(f"LowCmd.{name} has non-finite values at motors {np.flatnonzero(~np.isfinite(value)).tolist()}")
        fields[name] = value.astype(np.float64)

    def refuse(bad: np.ndarray, what: str) -> None:
        if np.any(bad):
            raise InvalidLowCmd(f"LowCmd {what} at motors {np.flatnonzero(bad).tolist()}")

    for gain, default in (("kp", G1_JOINTS.kp), ("kd", G1_JOINTS.kd)):
        refuse((fields[gain] < 0) | (fields[gain] > LOW_CMD_GAIN_CEILING * default),
               f"{gain} outside [0, {LOW_CMD_GAIN_CEILING:g} x default]")
    stiff = fields["kp"] > 0
    overshoot = LOW_CMD_TARGET_OVERSHOOT + LOW_CMD_JOINT_MARGIN
    refuse(stiff & ((fields["q"] < G1_JOINTS.lower - overshoot) | (fields["q"] > G1_JOINTS.upper + overshoot)),
           f"q more than {LOW_CMD_JOINT_MARGIN} rad past the joint limits and the torque reach")
    refuse(np.abs(fields["tau"]) > G1_JOINTS.effort, "tau beyond the motor's effort")
    refuse(np.abs(fields["dq"]) > G1_JOINTS.velocity, "dq beyond the motor's speed")


class RobotBackend(ABC):
    """A G1 that can be read and commanded at the motor level."""

    @abstractmethod
    def connect(self) -> None: ...

    @abstractmethod
    def disconnect(self) -> None: ...

    @abstractmethod
    def read_state(self) -> LowState: ...

    @abstractmethod
    def send_command(self, command: LowCmd) -> None: ...

    @abstractmethod
    def step(self, duration: float) -> LowState:
        """Let ``duration`` seconds of robot time pass (sim: physics; real: wait)."""

    def estop_pressed(self) -> bool:
        """Whether an e-stop on the robot itself is held (the real G1's remote: L2 + B); the
        control loop damps while it is.  A backend without one: never."""
        return False

    @property
    def sim(self):
        """Simulator-only extras; ``None`` on a real robot."""
        return None
