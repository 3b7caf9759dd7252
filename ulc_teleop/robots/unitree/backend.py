"""The real G1 behind :class:`~ulc_teleop.robots.base.RobotBackend`, over Unitree DDS.

The robot must be in its low-level (debug) mode: with the robot hanging or lying down, put it in
damping with the remote (L2 + B), then debug mode (L2 + R2), so its own locomotion no longer
writes ``rt/lowcmd``.  Then this backend is the only writer: each :meth:`UnitreeG1.send_command`
becomes one ``rt/lowcmd`` with the firmware's CRC and the ``mode_machine`` the robot reports, and
each :meth:`UnitreeG1.step` waits out the control period and returns the newest ``rt/lowstate``.

What keeps it safe is layered: the control loop's :class:`~ulc_teleop.controller.safety.SafetyLayer`
(joint and torque limits, watchdog, tilt, e-stop, non-finite values) decides every command, and
L2 + B on the robot's own remote is an e-stop (:meth:`UnitreeG1.estop_pressed`); this
backend refuses malformed ones (:func:`~ulc_teleop.robots.base.validate_low_cmd`), raises
:class:`RobotStateTimeout` when the robot stops reporting (the node then damps), and
:meth:`UnitreeG1.disconnect` leaves every motor damping.

The G1's pelvis IMU is the one ``rt/lowstate`` carries; the torso's orientation is the pelvis's
turned through the waist's yaw, roll and pitch joints (:func:`torso_imu_from_waist`).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from cyclonedds.core import DDSException, InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader, InvalidSample
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from ulc_teleop.controller.base import CONTROL_DT
from ulc_teleop.controller.frames import axis_quat, quat_mul, quat_to_matrix
from ulc_teleop.controller.processing import quintic_blend
from ulc_teleop.controller.safety import Mode, SafetyEvent, SafetyLayer
from ulc_teleop.robots.base import NUM_MOTORS, ImuState, LowCmd, LowState, RobotBackend, validate_low_cmd
from ulc_teleop.robots.g1.joints import G1_JOINTS, WAIST_JOINTS
from ulc_teleop.robots.unitree import idl
from ulc_teleop.robots.unitree.crc import low_cmd_crc

# The waist's joints turn the torso about these pelvis axes, in this order (yaw, roll, pitch).
WAIST_AXES = (2, 0, 1)


@dataclass
class DdsConfig:
    """Where the robot is: ``interface`` is the network interface on its 192.168.123.x network
    (``lo``, the default, reaches only a stand-in on this machine), ``domain_id`` Unitree's 0."""

    interface: str = "lo"
    domain_id: int = 0
    connect_timeout: float = 2.0  # s to wait for the first rt/lowstate
    state_timeout: float = 0.1  # s without a fresh rt/lowstate before the robot counts as lost


_DOMAINS: dict[int, tuple[str, Domain]] = {}  # cyclonedds allows one configured Domain per id and process


def open_domain(config: DdsConfig) -> DomainParticipant:
    """A participant in a cyclonedds domain bound to ``config.interface``.

    On the loopback interface, which has no multicast, discovery goes by unicast to this machine's
    participant ports; elsewhere by the multicast the robot itself uses.  Participants of one
    process share its domain (a stand-in and a backend in one process talk inside it).
    """
    if config.interface == "lo":
        general = "<AllowMulticast>false</AllowMulticast>"
        discovery = ("<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>"
                     "<Peers><Peer address=\"127.0.0.1\"/></Peers></Discovery>")
    else:
        general, discovery = "", ""
    xml = (f"<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface name=\"{config.interface}\"/>"
           f"</Interfaces>{general}</General>{discovery}</Domain></CycloneDDS>")
    if config.domain_id not in _DOMAINS:
        _DOMAINS[config.domain_id] = (config.interface, Domain(config.domain_id, xml))
    elif _DOMAINS[config.domain_id][0] != config.interface:
        raise ValueError(f"DDS domain {config.domain_id} is already open on interface {_DOMAINS[config.domain_id][0]!r} "
                         f"in this process, not {config.interface!r}")
    return DomainParticipant(config.domain_id)


class Newest:
    """The newest valid sample of ``topic``, taken when asked.

    No listener: a cyclonedds listener runs in the writer's thread for a writer in this process,
    and deleting its reader while one runs deadlocked the two threads (seen in the tests).
    """

    def __init__(self, participant: DomainParticipant, topic: Topic):
        self.reader = DataReader(participant, topic)
        self._waitset = WaitSet(participant)
        self._waitset.attach(ReadCondition(self.reader, SampleState.Any | ViewState.Any | InstanceState.Any))
        self.sample = None
        self.taken_at = 0.0  # monotonic time of the last take that found one

    def poll(self) -> bool:
        """Take whatever has arrived; True if there was a sample."""
        samples = [sample for sample in self.reader.take(N=64) if not isinstance(sample, InvalidSample)]  # not disposals
        if samples:
            self.sample, self.taken_at = samples[-1], time.monotonic()
        return bool(samples)

    def wait(self, timeout: float) -> bool:
        """Take what has arrived, or block until something does, at most ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not self.poll():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._waitset.wait(duration(seconds=remaining))
        return True


def torso_imu_from_waist(pelvis: ImuState, q: np.ndarray, dq: np.ndarray) -> ImuState:
    """The torso's IMU reading implied by the pelvis IMU and the waist joints: orientation exact
    for a rigid chain; angular velocity the pelvis's plus the waist joints' rates, in the torso
    frame; the pelvis's specific force rotated into the torso frame (lever arm neglected)."""
    angles, rates = q[list(WAIST_JOINTS)], dq[list(WAIST_JOINTS)]
    partial = [axis_quat(axis, angle) for axis, angle in zip(WAIST_AXES, angles)]
    waist = quat_mul(partial[0], quat_mul(partial[1], partial[2]))
    to_torso = quat_to_matrix(waist).T  # pelvis frame -> torso frame
    gyro = to_torso @ pelvis.gyroscope
    # Each joint's rate about its axis, carried through the joints after it into the torso frame.
    after = np.eye(3)
    for index in (2, 1, 0):
        axis = np.zeros(3)
        axis[WAIST_AXES[index]] = 1.0
        gyro = gyro + after @ axis * rates[index]
        after = after @ quat_to_matrix(partial[index]).T
    return ImuState(quat_mul(pelvis.quaternion, waist), gyro, to_torso @ pelvis.accelerometer)


MIN_STAND_SECONDS = 1.0  # faster, the default gains swing the limbs from any start pose at full torque


class StandUpAborted(RuntimeError):
    """The move to the default pose stopped half way (e-stop, tilt, a bad reading); the motors damp."""


def move_to_default(robot: RobotBackend, seconds: float, estop_requested: Callable[[], bool] = lambda: False) -> None:
    """Bring every joint from where it is to the default pose along a quintic ramp, with the
    default gains and the safety layer's joint and torque clamps: how a robot hanging in its
    gantry gets into the pose a controller starts from.

    The safety layer watches every step as it watches the control loop: L2 + B on the robot's
    remote, an e-stop the operator asked for on the bus (``estop_requested``: the robot node's
    pending requests, since the node is not ticking yet), a tilt past its limit or a non-finite
    reading damps the motors and raises :class:`StandUpAborted`.
    """
    if not (math.isfinite(seconds) and seconds >= MIN_STAND_SECONDS):
        raise ValueError(f"the stand-up takes at least {MIN_STAND_SECONDS:.1f} s, not {seconds}")
    trips: list[SafetyEvent] = []
    safety = SafetyLayer(on_event=trips.append)
    state = robot.read_state()
    start = state.q
    steps = int(round(seconds / CONTROL_DT))
    for step in range(1, steps + 1):
        if robot.estop_pressed():
            safety.trip("robot_estop", Mode.DAMP, state, "e-stop held on the robot")
        elif estop_requested():
            safety.estop(state)
        if safety.update(state, command_age=0.0) is Mode.DAMP:
            robot.send_command(LowCmd.damping())
            raise StandUpAborted(f"stand-up stopped after {(step - 1) * CONTROL_DT:.2f} s: {trips[-1].detail}; the motors damp")
        robot.send_command(safety.command(state, start + (G1_JOINTS.default - start) * quintic_blend(step / steps)))
        state = robot.step(CONTROL_DT)


class RobotStateTimeout(RuntimeError):
    """The robot stopped publishing ``rt/lowstate``: no command can be trusted any more."""


class UnitreeG1(RobotBackend):
    """A 29-DoF G1 in low-level mode over Unitree DDS."""

    def __init__(self, config: DdsConfig | None = None):
        self.config = config or DdsConfig()
        self._participant = None
        self._state: Newest | None = None
        self._writer: DataWriter | None = None
        self._message = idl.LowCmd_()
        self._lock = threading.Lock()  # one reader or writer call at a time, none after the damping on disconnect
        self._stepped_at = 0.0
        self._start = 0.0

    def connect(self) -> None:
        try:
            self._participant = participant = open_domain(self.config)
            self._state = Newest(participant, Topic(participant, idl.LOW_STATE_TOPIC, idl.LowState_))
            self._writer = DataWriter(participant, Topic(participant, idl.LOW_CMD_TOPIC, idl.LowCmd_))
        except DDSException as error:
            raise ConnectionError(f"cannot open DDS domain {self.config.domain_id} on interface {self.config.interface!r}: {error}") from error
        if not self._state.wait(self.config.connect_timeout):
            self.disconnect()
            raise ConnectionError(f"no {idl.LOW_STATE_TOPIC} within {self.config.connect_timeout:.1f} s on interface "
                                  f"{self.config.interface!r}, DDS domain {self.config.domain_id}: is the robot on, "
                                  "on this network, and in debug mode?")
        self._start = self._stepped_at = time.monotonic()

    def disconnect(self) -> None:
        with self._lock:
            if self._writer is not None and self._state.sample is not None:
                for _ in range(5):  # a lost datagram must not leave the last stiff command applied
                    self._write(LowCmd.damping())
                    time.sleep(0.002)
            self._writer = self._state = self._participant = None

    def read_state(self) -> LowState:
        with self._lock:
            if self._state is None or self._state.sample is None:
                raise ConnectionError("UnitreeG1 is not connected to a robot")
            self._state.poll()
            message, taken_at = self._state.sample, self._state.taken_at
        motors = message.motor_state[:NUM_MOTORS]
        q = np.array([m.q for m in motors], dtype=np.float64)
        dq = np.array([m.dq for m in motors], dtype=np.float64)
        imu = message.imu_state
        pelvis = ImuState(np.array(imu.quaternion, np.float64), np.array(imu.gyroscope, np.float64),
                          np.array(imu.accelerometer, np.float64))
        return LowState(tick=int(message.tick), time=taken_at - self._start, q=q, dq=dq,
                        tau_est=np.array([m.tau_est for m in motors], dtype=np.float64),
                        pelvis_imu=pelvis, torso_imu=torso_imu_from_waist(pelvis, q, dq))

    def estop_pressed(self) -> bool:
        """L2 + B held on the robot's remote: Unitree's own damping chord, here the e-stop."""
        with self._lock:
            if self._state is None:
                return False
            self._state.poll()
            sample = self._state.sample
        if sample is None:
            return False
        at = idl.REMOTE_BUTTONS_OFFSET
        buttons = sample.wireless_remote[at] | sample.wireless_remote[at + 1] << 8
        chord = idl.BUTTON_L2 | idl.BUTTON_B
        return buttons & chord == chord

    def send_command(self, command: LowCmd) -> None:
        validate_low_cmd(command)
        with self._lock:
            if self._writer is None:
                raise ConnectionError("UnitreeG1 is not connected to a robot")
            self._write(command)

    def _write(self, command: LowCmd) -> None:
        message = self._message
        message.mode_pr = idl.MODE_PR
        message.mode_machine = self._state.sample.mode_machine  # the robot rejects another hardware type's
        for i, motor in enumerate(message.motor_cmd[:NUM_MOTORS]):
            motor.mode = idl.MOTOR_ENABLED
            motor.q, motor.dq, motor.tau = float(command.q[i]), float(command.dq[i]), float(command.tau[i])
            motor.kp, motor.kd = float(command.kp[i]), float(command.kd[i])
        message.crc = low_cmd_crc(message)
        self._writer.write(message)

    def step(self, duration: float) -> LowState:
        """Wait until ``duration`` has passed since the last step and return the newest state;
        raise :class:`RobotStateTimeout` if none newer came within ``state_timeout``."""
        self._stepped_at += duration
        delay = self._stepped_at - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            self._stepped_at = time.monotonic()  # late: do not try to catch up with a burst
        with self._lock:
            if self._state is None:
                raise ConnectionError("UnitreeG1 is not connected to a robot")
            fresh = self._state.wait(self.config.state_timeout)
        if not fresh:
            raise RobotStateTimeout(f"no {idl.LOW_STATE_TOPIC} for {self.config.state_timeout:.2f} s")
        return self.read_state()
