"""The simulated G1: MuJoCo physics behind the low-level robot interface.

PD runs inside MuJoCo every physics step from the latest command, as the
robot's motor drivers do (see ``g1/mjcf.py``); the backend only rewrites the
actuator gains when a command's kp/kd change.  ``step`` can pace to real time
or run as fast as the CPU allows (deterministic for a given command sequence).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np

from ulc_teleop.robots.base import ImuState, LowCmd, LowState, RobotBackend, validate_low_cmd
from ulc_teleop.robots.g1.joints import G1_JOINTS
from ulc_teleop.robots.g1.mjcf import HEAD_CAMERAS, build_model
from ulc_teleop.robots.scenes import object_qpos_addresses

WRIST_BODIES = ("left_wrist_yaw_link", "right_wrist_yaw_link")


@dataclass(frozen=True)
class ModelIndex:
    """Addresses into MjModel/MjData for DDS-ordered joint vectors."""

    qpos: np.ndarray
    qvel: np.ndarray
    actuator: np.ndarray

    @classmethod
    def of(cls, model: mujoco.MjModel) -> ModelIndex:
        joints = [model.joint(name) for name in G1_JOINTS.names]
        return cls(
            qpos=np.array([j.qposadr[0] for j in joints]),
            qvel=np.array([j.dofadr[0] for j in joints]),
            actuator=np.array([model.actuator(name).id for name in G1_JOINTS.names]),
        )


class SimExtras:
    """What only a simulator can tell: base pose and velocity, the scene's objects, cameras, payload."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData):
        self.model, self.data = model, data
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._wrist_ids = [model.body(b).id for b in WRIST_BODIES]
        self._wrist_mass = model.body_mass[self._wrist_ids].copy()
        self._wrist_inertia = model.body_inertia[self._wrist_ids].copy()
        self._object_qpos = object_qpos_addresses(model)

    def base_position(self) -> np.ndarray:
        return self.data.qpos[0:3].copy()

    def base_quaternion(self) -> np.ndarray:
        return self.data.qpos[3:7].copy()

    def object_poses(self) -> np.ndarray:
        """Poses of the scene's movable objects, (objects, 7): position and w, x, y, z quaternion."""
        return self.data.qpos[self._object_qpos].copy()

    def base_linear_velocity(self) -> np.ndarray:
        """World-frame linear velocity of the pelvis origin."""
        return self.data.qvel[0:3].copy()

    def set_wrist_payload(self, left_kg: float, right_kg: float) -> None:
        """Add mass at the wrists (inertia scaled with it), as a carried load would."""
        for k, (body, extra) in enumerate(zip(self._wrist_ids, (left_kg, right_kg))):
            if not 0.0 <= extra <= 10.0:
                raise ValueError(f"wrist payload must be within [0, 10] kg, got {extra}")
            scale = (self._wrist_mass[k] + extra) / self._wrist_mass[k]
            self.model.body_mass[body] = self._wrist_mass[k] * scale
            self.model.body_inertia[body] = self._wrist_inertia[k] * scale

    def render(self, camera: str, width: int = 320, height: int = 240) -> np.ndarray:
        renderer = self._renderers.get((width, height))
        if renderer is None:
            renderer = self._renderers[(width, height)] = mujoco.Renderer(self.model, height, width)
        renderer.update_scene(self.data, camera=camera)
        return renderer.render()

    def render_stereo(self, width: int = 320, height: int = 240) -> tuple[np.ndarray, np.ndarray]:
        left, right = (self.render(name, width, height) for name in HEAD_CAMERAS)
        return left, right

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()


class MujocoG1(RobotBackend):
    """G1 in MuJoCo.  ``realtime=False`` steps as fast as possible."""

    def __init__(self, scene: str = "flat", collision: str = "full", realtime: bool = False, pose: str = "default"):
        self.scene, self.collision, self.realtime, self.pose = scene, collision, realtime, pose
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self._extras: SimExtras | None = None
        self._gains = (G1_JOINTS.kp.copy(), G1_JOINTS.kd.copy())
        self._wall_start = 0.0

    @property
    def dt(self) -> float:
        return float(self.model.opt.timestep)

    def connect(self) -> None:
        self.model = build_model(self.collision, self.scene)
        self.data = mujoco.MjData(self.model)
        self._index = ModelIndex.of(self.model)
        self._extras = SimExtras(self.model, self.data)
        self._sensors = {name: self.model.sensor(name).adr[0] for name in
                         ("pelvis_quat", "pelvis_gyro", "pelvis_accel", "torso_quat", "torso_gyro", "torso_accel")}
        self.reset(self.pose)

    def disconnect(self) -> None:
        if self._extras is not None:
            self._extras.close()
        self.model = self.data = self._extras = None

    def reset(self, pose: str = "default") -> LowState:
        """Put the robot in a named keyframe pose, standing on the floor, holding it."""
        key = self.model.key(pose).id
        mujoco.mj_resetDataKeyframe(self.model, self.data, key)
        self.send_command(LowCmd.hold(self.data.qpos[self._index.qpos]))
        mujoco.mj_forward(self.model, self.data)
        self._wall_start = time.perf_counter()
        return self.read_state()

    def read_state(self) -> LowState:
        data, idx, s = self.data, self._index, self._sensors
        return LowState(
            tick=int(round(data.time / self.dt)),
            time=float(data.time),
            q=data.qpos[idx.qpos].copy(),
            dq=data.qvel[idx.qvel].copy(),
            tau_est=data.actuator_force[idx.actuator].copy(),
            pelvis_imu=ImuState(data.sensordata[s["pelvis_quat"]:s["pelvis_quat"] + 4].copy(),
                                data.sensordata[s["pelvis_gyro"]:s["pelvis_gyro"] + 3].copy(),
                                data.sensordata[s["pelvis_accel"]:s["pelvis_accel"] + 3].copy()),
            torso_imu=ImuState(data.sensordata[s["torso_quat"]:s["torso_quat"] + 4].copy(),
                               data.sensordata[s["torso_gyro"]:s["torso_gyro"] + 3].copy(),
                               data.sensordata[s["torso_accel"]:s["torso_accel"] + 3].copy()),
        )

    def send_command(self, command: LowCmd) -> None:
        validate_low_cmd(command)
        kp, kd = np.asarray(command.kp, float), np.asarray(command.kd, float)
        act = self._index.actuator
        if not (np.array_equal(kp, self._gains[0]) and np.array_equal(kd, self._gains[1])):
            self.model.actuator_biasprm[act, 1] = -kp
            self.model.actuator_biasprm[act, 2] = -kd
            self._gains = (kp.copy(), kd.copy())
        self.data.ctrl[act] = kp * command.q + kd * command.dq + command.tau

    def step(self, duration: float) -> LowState:
        for _ in range(max(1, int(round(duration / self.dt)))):
            mujoco.mj_step(self.model, self.data)
        if self.realtime:
            lag = self.data.time - (time.perf_counter() - self._wall_start)
            if lag > 0:
                time.sleep(lag)
        return self.read_state()

    @property
    def sim(self) -> SimExtras:
        return self._extras
