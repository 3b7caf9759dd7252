"""The pelvis height a robot without a motion-capture system can measure: from its joints.

The ULC command's root height is the pelvis's height above the ground, which the simulator knows
and a real G1 does not.  Standing on flat ground, the lower foot's contact points are on it, so the
pelvis is as high above the ground as it is above them: the model's forward kinematics from the
pelvis orientation (the IMU) and the joint angles give that.  Off flat ground, or in the air, the
estimate is the height over the lower foot, which is what it says.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ulc_teleop.robots.g1.description import FOOT_BODIES, FOOT_CONTACT_POINTS, FOOT_SPHERE_RADIUS
from ulc_teleop.robots.g1.mjcf import build_model
from ulc_teleop.robots.mujoco_backend import ModelIndex


class PelvisHeightEstimator:
    """``estimate(q, pelvis_quat)``: the pelvis's height above its lower foot's contact points."""

    def __init__(self):
        self._model = build_model("training", "flat")
        self._data = mujoco.MjData(self._model)
        self._index = ModelIndex.of(self._model)
        self._feet = [self._model.body(body).id for body in FOOT_BODIES]
        self._points = np.array(FOOT_CONTACT_POINTS)

    def __call__(self, q: np.ndarray, pelvis_quat: np.ndarray) -> float:
        data = self._data
        data.qpos[0:3] = 0.0
        data.qpos[3:7] = pelvis_quat
        data.qpos[self._index.qpos] = q
        mujoco.mj_kinematics(self._model, data)
        lowest = min(float((data.xpos[foot][:, None] + data.xmat[foot].reshape(3, 3) @ self._points.T)[2].min())
                     for foot in self._feet)
        return FOOT_SPHERE_RADIUS - lowest
