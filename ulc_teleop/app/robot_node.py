"""The robot node: controller + robot backend, speaking on the bus.

It subscribes to ``cmd`` (ULC commands, from one source at a time:
:class:`CommandSources`) and ``request`` (e-stop, re-arm, reset), runs the 50 Hz control loop, and publishes ``state`` every tick, the
head cameras at ``camera_fps``, ``safety`` events as they happen and
``controller`` status once a second.  The watchdog runs on robot time since
the last command arrived, so a silent operator makes the robot stand still,
then damp.  Any :class:`~ulc_teleop.robots.base.RobotBackend` drives it: on a
real robot (no ``sim``) the state carries no simulator ground truth (the root
height is the kinematic estimate over the lower foot), there are no rendered
cameras (a :class:`~ulc_teleop.app.camera_node.CameraNode` publishes the robot's
own), a ``reset`` request only re-arms, every re-arm raises the
stiffness from zero over ``REAL_REARM_RAMP_SECONDS``, and the backend paces the
ticks.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ulc_teleop.app.camera_node import publish_stereo
from ulc_teleop.controller.base import Controller
from ulc_teleop.controller.loop import ControlLoop, TickResult
from ulc_teleop.controller.processing import RateLimiter
from ulc_teleop.controller.safety import SafetyConfig, SafetyEvent, SafetyLayer, non_finite_fields
from ulc_teleop.robots.base import LowCmd, RobotBackend
from ulc_teleop.robots.kinematics import PelvisHeightEstimator
from ulc_teleop.transport import messages as M
from ulc_teleop.transport.bus import Bus


class CommandSources:
    """The ``cmd`` topic, followed one source at a time.

    Two senders on one bus (a second console, one left open) would otherwise
    take turns at the motors every tick, and a forgotten one would keep the
    watchdog fed.  The first source heard is followed; commands from any
    other are dropped, each new one reported once (:meth:`take_reports`),
    until the followed source has been silent for ``release_after`` seconds
    (wall time): then the next source heard is followed instead.
    """

    def __init__(self, bus: Bus, release_after: float):
        self.release_after = release_after
        self.followed: str | None = None
        self._newest: M.Command | None = None
        self._heard = -float("inf")  # monotonic arrival of the followed source's newest command
        self._count = 0
        self._ignored: set[str] = set()
        self._reports: list[str] = []
        self._changed = threading.Condition()
        self.subscription = bus.subscribe("cmd", self._on_command)

    def _on_command(self, command: M.Command) -> None:
        now = time.monotonic()
        with self._changed:
            if command.source != self.followed:
                if self.followed is not None and now - self._heard <= self.release_after:
                    if command.source not in self._ignored:
                        self._ignored.add(command.source)
                        self._reports.append(f"commands from {command.source or 'an unnamed source'} ignored: "
                                             f"following {self.followed or 'an unnamed source'}")
                    return
                if self.followed is not None:
                    self._reports.append(f"now following {command.source or 'an unnamed source'} "
                                         f"({self.followed or 'an unnamed source'} went silent)")
                self.followed = command.source
                self._ignored.discard(command.source)
            self._newest, self._heard = command, now
            self._count += 1
            self._changed.notify_all()

    @property
    def count(self) -> int:
        """Commands taken from followed sources so far."""
        return self._count

    @property
    def message(self) -> M.Command | None:
        return self._newest

    def wait(self, timeout: float, after: int) -> bool:
        """Block until more than ``after`` commands were taken (or ``timeout``); True if they were."""
        with self._changed:
            return self._changed.wait_for(lambda: self._count > after, timeout)

    def take_reports(self) -> list[str]:
        with self._changed:
            reports, self._reports = self._reports, []
        return reports

    def undeclare(self) -> None:
        self.subscription.undeclare()


@dataclass
class NodeConfig:
    camera_fps: float = 15.0
    camera_size: tuple[int, int] = (320, 240)
    jpeg_quality: int | None = 85
    status_period: float = 1.0
    # Render the head cameras in a thread of their own (from a snapshot of the pose), so
    # rendering never stalls the 50 Hz loop; a frame is skipped while the last one renders.
    render_thread: bool = False
    safety: SafetyConfig = field(default_factory=SafetyConfig)


# A real robot that damped down sank or lies in its gantry: re-armed, it stiffens over this long
# instead of being pulled to the controller's targets at each motor's torque limit.
REAL_REARM_RAMP_SECONDS = 2.0


class CameraWorker:
    """Renders and publishes stereo frames from pose snapshots, off the control thread."""

    def __init__(self, node: RobotNode):
        import mujoco

        from ulc_teleop.robots.mujoco_backend import SimExtras

        self._node = node
        self._mujoco = mujoco
        self._model = node.robot.model
        self._data = mujoco.MjData(self._model)
        self._extras = SimExtras(self._model, self._data)
        self._pending: tuple[np.ndarray, float] | None = None
        self._wake = threading.Condition()
        self._stop = False
        self.skipped = 0
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._run, name="camera-render", daemon=True)
        self._thread.start()

    def submit(self, qpos: np.ndarray, robot_time: float) -> None:
        with self._wake:
            if self._pending is not None:
                self.skipped += 1
            self._pending = (qpos.copy(), robot_time)
            self._wake.notify()

    def _run(self) -> None:
        try:
            while True:
                with self._wake:
                    self._wake.wait_for(lambda: self._pending is not None or self._stop)
                    if self._stop:
                        return
                    (qpos, robot_time), self._pending = self._pending, None
                self._data.qpos[:] = qpos
                self._mujoco.mj_kinematics(self._model, self._data)  # poses only: no contacts or dynamics
                self._mujoco.mj_camlight(self._model, self._data)
                self._node.publish_frames(self._extras.render_stereo(*self._node.config.camera_size), robot_time)
        except Exception as error:  # noqa: BLE001 -- say why the cameras stopped, the robot keeps running
            self.error = error
            print(f"robot node: head cameras stopped: {error!r}", file=sys.stderr, flush=True)
        finally:
            self._extras.close()  # in this thread: it owns the renderers' GL context

    def close(self) -> None:
        with self._wake:
            self._stop = True
            self._wake.notify()
        self._thread.join(timeout=5.0)


class RobotNode:
    def __init__(self, bus: Bus, robot: RobotBackend, controller: Controller, config: NodeConfig | None = None):
        self.bus, self.robot, self.config = bus, robot, config or NodeConfig()
        if robot.sim is None:  # the cameras here are the simulator's renderings
            ramp = max(self.config.safety.rearm_ramp_seconds, REAL_REARM_RAMP_SECONDS)
            self.config = replace(self.config, camera_fps=0.0, safety=replace(self.config.safety, rearm_ramp_seconds=ramp))
        self.loop = ControlLoop(robot, controller, SafetyLayer(config=self.config.safety, on_event=self._on_safety),
                                limiter=RateLimiter())  # no publisher can step the motors' command
        self._pelvis_height = PelvisHeightEstimator() if robot.sim is None else None
        self._commands = CommandSources(bus, release_after=self.config.safety.watchdog_seconds)
        self._handled_commands = 0
        self._requests: list[M.ControlRequest] = []
        self._lock = threading.Lock()
        self._request_sub = bus.subscribe("request", self._on_request)
        self._frame_index = 0
        self._next_camera = 0.0
        self._next_status = 0.0
        self._clock_origin = (time.perf_counter(), 0.0)  # (wall, robot time) the real-time pacing counts from
        self.last_command_latency = float("nan")
        self._stop = threading.Event()
        self._camera_worker = CameraWorker(self) if self.config.render_thread and self.config.camera_fps > 0 else None

    # ---- bus callbacks -------------------------------------------------------------------------
    def _on_safety(self, event: SafetyEvent) -> None:
        self.bus.publish("safety", M.SafetyEvent(kind=event.kind, mode=event.mode.value, stamp=time.time(), detail=event.detail))

    def _on_request(self, request: M.ControlRequest) -> None:
        with self._lock:
            self._requests.append(request)

    def estop_requested(self) -> bool:
        """An e-stop waits among the requests the node has not applied yet (it is not ticking, e.g. while
        the real robot stands up: ``robots.unitree.backend.move_to_default``)."""
        with self._lock:
            return any(request.action == "estop" for request in self._requests)

    def _apply_requests(self) -> None:
        with self._lock:
            requests, self._requests = self._requests, []
        for request in requests:
            if request.action == "estop":
                self.loop.safety.estop(self.loop.state)
            elif request.action == "rearm" or (request.action == "reset" and self.robot.sim is None):
                self.loop.rearm()  # a real robot is put back by hand: only re-armed
            elif request.action == "reset":
                self.robot.reset()
                self.loop.restart()  # the sim robot was moved under it and its clock went back
                self._restart_clock()

    def wait_for_command(self, count: int, timeout: float) -> bool:
        """Block until ``count`` commands have arrived (scripted, as-fast-as-possible runs)."""
        return self._commands.wait(timeout, after=count - 1)

    # ---- one tick ------------------------------------------------------------------------------
    def tick(self) -> TickResult:
        self._apply_requests()
        for report in self._commands.take_reports():
            self.bus.publish("safety", M.SafetyEvent(kind="command_source", mode=self.loop.safety.mode.value,
                                                     stamp=time.time(), detail=report))
        count = self._commands.count
        if count > self._handled_commands:
            self._handled_commands = count
            message = self._commands.message
            self.loop.submit(message.values)
            self.last_command_latency = time.time() - message.operator_stamp
        result = self.loop.tick()
        self._publish_state(result)
        if self.config.camera_fps > 0 and result.state.time >= self._next_camera:
            self._next_camera += 1.0 / self.config.camera_fps
            self._publish_cameras(result.state.time)
        if result.state.time >= self._next_status:
            self._next_status += self.config.status_period
            controller = self.loop.controller
            self.bus.publish("controller", M.ControllerStatus(
                name=controller.name, mode=result.mode.value, policy_version=controller.policy_version, stamp=time.time()))
        return result

    def _publish_state(self, result: TickResult) -> None:
        s, sim = result.state, self.robot.sim
        if non_finite_fields(s):  # the loop has damped on it; the state message cannot carry it, the safety event says why
            return
        if sim is None:
            truth = dict(root_height=self._pelvis_height(s.q, s.pelvis_imu.quaternion))
        else:
            base = sim.base_position()
            truth = dict(base_pos=base, base_quat=sim.base_quaternion(), base_lin_vel=sim.base_linear_velocity(),
                         object_poses=sim.object_poses(), root_height=float(base[2]))
        self.bus.publish("state", M.RobotState(
            tick=s.tick, time=s.time, q=s.q, dq=s.dq, tau_est=s.tau_est,
            pelvis_quat=s.pelvis_imu.quaternion, pelvis_gyro=s.pelvis_imu.gyroscope, pelvis_accel=s.pelvis_imu.accelerometer,
            torso_quat=s.torso_imu.quaternion, torso_gyro=s.torso_imu.gyroscope, stamp=time.time(),
            joint_targets=result.targets, command=result.command, mode=result.mode.value, **truth,
        ))

    def _publish_cameras(self, robot_time: float) -> None:
        if self._camera_worker is not None:
            self._camera_worker.submit(self.robot.data.qpos, robot_time)
        else:
            self.publish_frames(self.robot.sim.render_stereo(*self.config.camera_size), robot_time)

    def publish_frames(self, stereo: tuple[np.ndarray, np.ndarray], robot_time: float) -> None:
        publish_stereo(self.bus, *stereo, index=self._frame_index, robot_time=robot_time, stamp=time.time(),
                       jpeg_quality=self.config.jpeg_quality)
        self._frame_index += 1

    # ---- run -------------------------------------------------------------------------------------
    def run(self, seconds: float | None = None, realtime: bool = True) -> None:
        """Tick until ``stop()`` (or for ``seconds`` of robot time), paced to wall time when
        ``realtime`` and simulated (a real backend's step waits for the robot's clock).  Whatever
        ends it abnormally, the motors are left damping."""
        realtime = realtime and self.robot.sim is not None
        self._clock_origin = (time.perf_counter(), self.loop.state.time)
        ticked = 0.0
        try:
            while not self._stop.is_set():
                before = self.loop.state.time
                result = self.tick()
                ticked += max(result.state.time - before, 0.0)
                if seconds is not None and ticked >= seconds:
                    break
                if realtime:
                    start_wall, start_sim = self._clock_origin
                    lag = (result.state.time - start_sim) - (time.perf_counter() - start_wall)
                    if lag > 0:
                        time.sleep(lag)
        except BaseException:
            with contextlib.suppress(Exception):  # a robot already gone cannot be damped; the cause is what matters
                self.robot.send_command(LowCmd.damping())
            raise

    def _restart_clock(self) -> None:
        """The robot's clock went back (a simulator reset): pace, render and report from where it is now."""
        now = self.loop.state.time
        self._clock_origin = (time.perf_counter(), now)
        self._next_camera = self._next_status = now

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        """Leave the motors damping (not stiff at the last target) and leave the bus."""
        self.robot.send_command(LowCmd.damping())
        if self._camera_worker is not None:
            self._camera_worker.close()
        self._request_sub.undeclare()
        self._commands.undeclare()


