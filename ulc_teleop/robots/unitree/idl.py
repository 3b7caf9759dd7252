"""Unitree's ``unitree_hg`` low-level message types (G1, H1-2), declared for cyclonedds.

The G1's motor board reads ``rt/lowcmd`` and writes ``rt/lowstate`` at 500 Hz (the torso's
orientation is computed from the pelvis IMU and the waist joints: ``backend.torso_imu_from_waist``).  A message carries 35 motor slots, of which the
29-DoF G1 uses the first 29 in DDS motor order (``robots.g1.joints``); the type names, field
order and widths below are what the robot's firmware declares, so they must not change.
"""

# No ``from __future__ import annotations``: cyclonedds reads these annotations as live types.
from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import autoid, final
from cyclonedds.idl.types import array, float32, int16, uint8, uint32

MOTOR_SLOTS = 35
LOW_CMD_TOPIC, LOW_STATE_TOPIC = "rt/lowcmd", "rt/lowstate"
MODE_PR = 0  # ankles and waist commanded as pitch/roll joints (not the parallel A/B motors)
MOTOR_ENABLED = 1
# LowState_.wireless_remote: the robot's remote, 2 header bytes, then a little-endian uint16 of
# buttons (bit 0 R1, 1 L1, 2 start, 3 select, 4 R2, 5 L2, 6 F1, 7 F2, 8 A, 9 B, 10 X, 11 Y,
# 12-15 up, right, down, left), then the sticks as float32 (lx, rx, ry, L2, ly).
REMOTE_BUTTONS_OFFSET = 2
BUTTON_L2, BUTTON_B = 1 << 5, 1 << 9


def _zeros(n: int):
    return field(default_factory=lambda: [0] * n)


@dataclass
@final
@autoid("sequential")
class MotorCmd_(IdlStruct, typename="unitree_hg.msg.dds_.MotorCmd_"):  # noqa: N801 (the firmware's name)
    mode: uint8 = 0
    q: float32 = 0.0
    dq: float32 = 0.0
    tau: float32 = 0.0
    kp: float32 = 0.0
    kd: float32 = 0.0
    reserve: uint32 = 0


@dataclass
@final
@autoid("sequential")
class LowCmd_(IdlStruct, typename="unitree_hg.msg.dds_.LowCmd_"):  # noqa: N801
    mode_pr: uint8 = MODE_PR
    mode_machine: uint8 = 0
    motor_cmd: array[MotorCmd_, MOTOR_SLOTS] = field(default_factory=lambda: [MotorCmd_() for _ in range(MOTOR_SLOTS)])
    reserve: array[uint32, 4] = _zeros(4)
    crc: uint32 = 0


@dataclass
@final
@autoid("sequential")
class IMUState_(IdlStruct, typename="unitree_hg.msg.dds_.IMUState_"):  # noqa: N801
    quaternion: array[float32, 4] = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])  # w, x, y, z
    gyroscope: array[float32, 3] = _zeros(3)
    accelerometer: array[float32, 3] = _zeros(3)
    rpy: array[float32, 3] = _zeros(3)
    temperature: int16 = 0


@dataclass
@final
@autoid("sequential")
class MotorState_(IdlStruct, typename="unitree_hg.msg.dds_.MotorState_"):  # noqa: N801
    mode: uint8 = 0
    q: float32 = 0.0
    dq: float32 = 0.0
    ddq: float32 = 0.0
    tau_est: float32 = 0.0
    temperature: array[int16, 2] = _zeros(2)
    vol: float32 = 0.0
    sensor: array[uint32, 2] = _zeros(2)
    motorstate: uint32 = 0
    reserve: array[uint32, 4] = _zeros(4)


@dataclass
@final
@autoid("sequential")
class LowState_(IdlStruct, typename="unitree_hg.msg.dds_.LowState_"):  # noqa: N801
    version: array[uint32, 2] = _zeros(2)
    mode_pr: uint8 = MODE_PR
    mode_machine: uint8 = 0
    tick: uint32 = 0
    imu_state: IMUState_ = field(default_factory=IMUState_)
    motor_state: array[MotorState_, MOTOR_SLOTS] = field(default_factory=lambda: [MotorState_() for _ in range(MOTOR_SLOTS)])
    wireless_remote: array[uint8, 40] = _zeros(40)
    reserve: array[uint32, 4] = _zeros(4)
    crc: uint32 = 0
