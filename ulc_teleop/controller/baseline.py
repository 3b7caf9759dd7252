"""The decoupled (HOMIE-style) baseline: RL legs, PD arms and waist.

Legs come from the published holosoma G1 locomotion policy driven by the
command's (vx, vy, ωz); the waist follows the commanded torso yaw/roll/pitch
clipped to the waist joints' own range (no hip bending, no height control),
and the arms go straight to the commanded joint targets.  It gives the app a
walking robot without a trained ULC policy and is the baseline row of every
evaluation.
"""

from __future__ import annotations

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import Controller
from ulc_teleop.controller.frames import projected_gravity
from ulc_teleop.controller.holosoma_loco import MODEL_RESOURCE, PACKAGE_PIN, HolosomaLocomotionPolicy
from ulc_teleop.robots.base import LowState
from ulc_teleop.robots.g1.joints import G1_JOINTS, LEG_JOINTS

ARM_SWING = 0.3


class BaselineController(Controller):
    name = "baseline"
    policy_version = f"{PACKAGE_PIN}:{MODEL_RESOURCE}"
    capabilities = ("velocity", "yaw_rate", "torso_yaw", "torso_pitch", "torso_roll", "arms")
    # Operational range: where this controller tracks without falling, from the
    # evaluation's reachable-range sweep (docs/results.md).  The waist joints
    # allow far more (±2.62 yaw), but the locomotion policy falls when the
    # upper body twists beyond about 0.85 rad or bends/rolls the waist much.
    command_range = {
        "vx": (-0.45, 0.55), "vy": (-0.45, 0.45), "wz": (-1.2, 1.2),
        "torso_yaw": (-0.8, 0.8), "torso_roll": (-0.1, 0.1), "torso_pitch": (0.0, 0.25),
        # arms: ±ARM_SWING rad around the default pose; wider swings topple the
        # legs' policy, which never saw its arms move.
        **{name: (float(C.DEFAULT[C.index(name)] - ARM_SWING), float(C.DEFAULT[C.index(name)] + ARM_SWING)) for name in C.ARM_FIELDS},
    }

    def __init__(self):
        self.legs = HolosomaLocomotionPolicy()

    def reset(self, state: LowState) -> None:
        self.legs.reset()

    def compute(self, state: LowState, command: np.ndarray) -> np.ndarray:
        policy_targets = self.legs.act(
            state.q, state.dq, state.pelvis_imu.gyroscope, projected_gravity(state.pelvis_imu.quaternion), command[C.VELOCITY]
        )
        targets = np.empty(G1_JOINTS.count)
        targets[LEG_JOINTS] = policy_targets[LEG_JOINTS]
        targets[list(C.COMMANDED_JOINTS)] = C.commanded_joint_angles(command)
        return targets
