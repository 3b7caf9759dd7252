"""The MuJoCo G1 on Unitree DDS, as a G1 in debug mode: the real-robot path, run without a robot.

``ulc-teleop real`` (the :class:`~ulc_teleop.robots.unitree.backend.UnitreeG1` backend) cannot
tell it from the robot: it publishes ``rt/lowstate`` every ``state_period`` of wall time (one
physics step, 5 ms, by default: 200 Hz where the robot's board publishes at 500 Hz), paced in real time, and applies the newest ``rt/lowcmd`` whose CRC checks out, as the motor board does
(a command with a wrong CRC is dropped and counted in :attr:`SimBridge.rejected`; a motor slot
not enabled gets no torque).  Until the first valid command it holds its start pose, as a robot
hanging in its gantry waits for the operator.
"""

from __future__ import annotations

import threading

import numpy as np
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic

from ulc_teleop.robots.base import NUM_MOTORS, LowCmd, LowState
from ulc_teleop.robots.mujoco_backend import MujocoG1
from ulc_teleop.robots.unitree import idl
from ulc_teleop.robots.unitree.backend import DdsConfig, Newest, open_domain
from ulc_teleop.robots.unitree.crc import low_cmd_crc

# The hardware type this stand-in reports in mode_machine; a backend echoes whatever it hears.
MODE_MACHINE = 5


def low_cmd_of(message: idl.LowCmd_) -> LowCmd:
    """The motor command a LowCmd_ asks of the 29 motors (a disabled slot: no torque)."""
    motors = message.motor_cmd[:NUM_MOTORS]
    enabled = np.array([m.mode == idl.MOTOR_ENABLED for m in motors])
    field = {name: np.array([getattr(m, name) for m in motors], dtype=np.float64) * enabled
             for name in ("q", "dq", "tau", "kp", "kd")}
    return LowCmd(**field)


def low_state_message(state: LowState, tick: int, remote_buttons: int = 0) -> idl.LowState_:
    message = idl.LowState_(mode_machine=MODE_MACHINE, tick=tick)
    at = idl.REMOTE_BUTTONS_OFFSET
    message.wireless_remote[at:at + 2] = [remote_buttons & 0xFF, remote_buttons >> 8]
    message.imu_state.quaternion = [float(v) for v in state.pelvis_imu.quaternion]
    message.imu_state.gyroscope = [float(v) for v in state.pelvis_imu.gyroscope]
    message.imu_state.accelerometer = [float(v) for v in state.pelvis_imu.accelerometer]
    for i, motor in enumerate(message.motor_state[:NUM_MOTORS]):
        motor.mode = idl.MOTOR_ENABLED
        motor.q, motor.dq, motor.tau_est = float(state.q[i]), float(state.dq[i]), float(state.tau_est[i])
    return message


class SimBridge:
    """Runs ``robot`` (a connected, real-time :class:`MujocoG1`) behind Unitree's DDS topics."""

    def __init__(self, robot: MujocoG1, config: DdsConfig | None = None, state_period: float | None = None):
        """``state_period``: seconds of robot time per ``rt/lowstate`` sample, a whole number of physics steps."""
        state_period = robot.dt if state_period is None else float(state_period)
        steps = state_period / robot.dt
        if not (steps >= 1 and abs(steps - round(steps)) < 1e-9):
            raise ValueError(f"state_period must be a whole number of physics steps ({robot.dt} s), not {state_period}")
        self.robot, self.config, self.state_period = robot, config or DdsConfig(), state_period
        self.rejected = 0
        self.applied = 0
        self.last_command: LowCmd | None = None
        self.remote_buttons = 0  # the buttons held on the simulated remote (``idl.BUTTON_*``)
        self._commands: Newest | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> SimBridge:
        self._participant = participant = open_domain(self.config)
        self._writer = DataWriter(participant, Topic(participant, idl.LOW_STATE_TOPIC, idl.LowState_))
        self._commands = Newest(participant, Topic(participant, idl.LOW_CMD_TOPIC, idl.LowCmd_))
        self._thread = threading.Thread(target=self._run, name="dds-sim-bridge", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        robot, tick = self.robot, 0
        robot.send_command(LowCmd.hold(robot.read_state().q))
        while not self._stop.is_set():
            if self._commands.poll():
                message = self._commands.sample
                if low_cmd_crc(message) == message.crc:
                    self.last_command = low_cmd_of(message)
                    robot.send_command(self.last_command)
                    self.applied += 1
                else:
                    self.rejected += 1
            state = robot.step(self.state_period)
            tick += 1
            self._writer.write(low_state_message(state, tick, self.remote_buttons))

    def wait(self, seconds: float | None = None) -> None:
        """Serve for ``seconds`` (None: until interrupted)."""
        self._stop.wait(seconds)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._writer = self._commands = self._participant = None

    def __enter__(self) -> SimBridge:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
