"""Batched MuJoCo physics for training, behind a narrow interface.

Each control step all envs advance ``decimation`` physics steps inside
``mujoco.rollout`` (C++, one thread per core, GIL released), with the PD
control held constant over the substeps as the motor drivers do.  The task
code sees only arrays: ``qpos``, ``qvel``, ``sensors`` (by name) for all envs,
so an MJX / MuJoCo Warp backend can replace this class without touching it.

Domain randomisation that changes the model (friction, masses) gives each env
its own ``MjModel`` copy; ``rollout`` accepts one model per env.
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import rollout

from ulc_teleop.robots.g1 import description as d
from ulc_teleop.robots.g1.joints import G1_JOINTS
from ulc_teleop.robots.g1.mjcf import build_spec

FULL_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS
FEET = d.FOOT_BODIES


def build_training_model() -> mujoco.MjModel:
    """The light-collision G1 plus the sensors the rewards need."""
    spec = build_spec("training")
    # Frame sensors use the body frame (XBODY), not mjOBJ_BODY: that is the
    # body's principal-inertia frame, rotated ~90° in the feet.
    body_obj, frame_obj, site_obj = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_XBODY, mujoco.mjtObj.mjOBJ_SITE
    spec.add_sensor(name="com", type=mujoco.mjtSensor.mjSENS_SUBTREECOM, objtype=body_obj, objname="pelvis")
    for foot in FEET:
        body = spec.body(foot)
        body.add_site(name=f"{foot}_touch", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0.035, 0, -0.03], size=[0.1, 0.045, 0.012], group=5)
        spec.add_sensor(name=f"{foot}_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=frame_obj, objname=foot)
        spec.add_sensor(name=f"{foot}_quat", type=mujoco.mjtSensor.mjSENS_FRAMEQUAT, objtype=frame_obj, objname=foot)
        spec.add_sensor(name=f"{foot}_linvel", type=mujoco.mjtSensor.mjSENS_FRAMELINVEL, objtype=frame_obj, objname=foot)
        spec.add_sensor(name=f"{foot}_touch", type=mujoco.mjtSensor.mjSENS_TOUCH, objtype=site_obj, objname=f"{foot}_touch")
    for name in G1_JOINTS.names:
        spec.add_sensor(name=f"{name}_torque", type=mujoco.mjtSensor.mjSENS_ACTUATORFRC, objtype=mujoco.mjtObj.mjOBJ_ACTUATOR, objname=name)
    spec.option.iterations = 4
    spec.option.ls_iterations = 8
    return spec.compile()


class BatchedPhysics:
    def __init__(self, num_envs: int, decimation: int = 4, nthread: int = 2, model: mujoco.MjModel | None = None):
        self.model = model or build_training_model()
        self.num_envs, self.decimation = num_envs, decimation
        self.models = [self._copy(self.model) for _ in range(num_envs)]
        self._datas = [mujoco.MjData(self.model) for _ in range(nthread)]
        self._rollout = rollout.Rollout(nthread=nthread)
        self.nstate = mujoco.mj_stateSize(self.model, FULL_STATE)
        self.state = np.zeros((num_envs, self.nstate))
        self.sensordata = np.zeros((num_envs, self.model.nsensordata))
        self._nq, self._nv = self.model.nq, self.model.nv
        self._qpos = slice(1, 1 + self._nq)  # FULLPHYSICS: time, qpos, qvel, act, ...
        self._qvel = slice(1 + self._nq, 1 + self._nq + self._nv)
        self.sensor_slices = {self.model.sensor(i).name: slice(self.model.sensor_adr[i], self.model.sensor_adr[i] + self.model.sensor_dim[i])
                              for i in range(self.model.nsensor)}
        joints = [self.model.joint(n) for n in G1_JOINTS.names]
        self.joint_qpos = np.array([j.qposadr[0] for j in joints])
        self.joint_qvel = np.array([j.dofadr[0] for j in joints])
        self.actuator_of_joint = np.array([self.model.actuator(n).id for n in G1_JOINTS.names])
        self._out_state = np.zeros((num_envs, decimation, self.nstate))
        self._out_sensors = np.zeros((num_envs, decimation, self.model.nsensordata))
        self._ctrl = np.zeros((num_envs, decimation, self.model.nu))
        self._scratch = mujoco.MjData(self.model)

    @staticmethod
    def _copy(model: mujoco.MjModel) -> mujoco.MjModel:
        import copy

        return copy.copy(model)

    @property
    def qpos(self) -> np.ndarray:
        return self.state[:, self._qpos]

    @property
    def qvel(self) -> np.ndarray:
        return self.state[:, self._qvel]

    def sensor(self, name: str) -> np.ndarray:
        return self.sensordata[:, self.sensor_slices[name]]

    def masses_changed(self, env: int) -> None:
        """Recompute what MuJoCo derives from an env's body masses (``mj_setConst``): without it the
        subtree masses stay the compiled ones, and the centre of mass sensor reads Σ m·x over the old
        total (0.45 m off at 3.6 m from the origin with the torso 5 kg heavier)."""
        mujoco.mj_setConst(self.models[env], self._scratch)  # scratch data: setConst overwrites its state

    def set_state(self, env_ids: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Place envs at (qpos, qvel) and recompute their sensors (reset path, not hot)."""
        data = self._scratch
        for k, env in enumerate(env_ids):
            model = self.models[env]
            mujoco.mj_resetData(model, data)
            data.qpos[:], data.qvel[:] = qpos[k], qvel[k]
            mujoco.mj_forward(model, data)
            mujoco.mj_getState(model, data, self.state[env], FULL_STATE)
            self.sensordata[env] = data.sensordata

    def step(self, joint_targets: np.ndarray) -> None:
        """Hold PD targets (N, 29, DDS order) for ``decimation`` physics steps."""
        ctrl = np.zeros((self.num_envs, self.model.nu))
        ctrl[:, self.actuator_of_joint] = joint_targets * G1_JOINTS.kp
        self._ctrl[:] = ctrl[:, None, :]
        self._rollout.rollout(self.models, self._datas, self.state, self._ctrl,
                              state=self._out_state, sensordata=self._out_sensors)
        self.state[:] = self._out_state[:, -1]
        self.sensordata[:] = self._out_sensors[:, -1]

    def close(self) -> None:
        self._rollout.close()
