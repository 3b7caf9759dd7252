"""Integral action on joint targets (arms, and the waist from the torso orientation), shared by the ULC runtime and its training env."""

from __future__ import annotations

import numpy as np

from ulc_teleop.controller.base import CONTROL_HZ
from ulc_teleop.controller.frames import wrap_angle
from ulc_teleop.robots.g1.joints import ARM_JOINTS, WAIST_JOINTS

DEFAULT_GAIN = 2.0  # 1/s: the steady error decays with a 0.5 s time constant
ARM_INTEGRAL_LIMIT = 0.5  # rad per joint: about the sag of a horizontal arm under 2 kg
TORSO_INTEGRAL_LIMIT = 0.3  # rad per waist joint: the steady torso errors measured were 0.04-0.1 rad


class IntegralAction:
    """Per-robot offsets for N robots: ``offset += gain·dt·error`` each control step, clipped to ±limit.

    A gain of 0 is no integrator: ULC policies trained without one (each gain
    is in a policy's metadata).
    """

    name = "integral"

    def __init__(self, num_envs: int, size: int, gain: float, limit: float, dt: float = 1.0 / CONTROL_HZ):
        if not (np.isfinite(gain) and gain >= 0.0):
            raise ValueError(f"{self.name} integral gain must be a finite number >= 0, not {gain!r}")
        self.gain, self.limit, self.dt = float(gain), float(limit), float(dt)
        self.offset = np.zeros((num_envs, size))

    def reset(self, env_ids=slice(None)) -> None:
        self.offset[env_ids] = 0.0

    def accumulate(self, error: np.ndarray) -> np.ndarray:
        """Advance one control step on the error (N, size); returns the offsets (N, size) to add."""
        if self.gain:
            self.offset = np.clip(self.offset + self.gain * self.dt * error, -self.limit, self.limit)
        return self.offset


class ArmIntegrator(IntegralAction):
    """Integral action on the arm joint targets.

    A policy's residual arm actions hold the arms off their targets wherever the
    arm reward (σ 0.35 rad over 14 joints) pays too little to correct them, and the
    10 Hz PD gains (14–17 N·m/rad) let gravity and wrist loads do the same; a
    policy has no integral state to remove a steady error with.  At 73 M steps
    the policy's arms stood 0.077 rad off target (mean over the joints, standing)
    without a load and 0.046 rad with 2 kg on each wrist.  Accumulating the error
    (target − measured) into the targets removes a steady error in about 1/gain
    seconds and leaves the policy's residual the motion.  Run on that policy
    without training (gain 2/s) it cut the standing error to 0.003 rad and the arm
    error inside the trained ranges from 0.074 to 0.040 rad (docs/results.md,
    item 26).  The baseline's PD arms do without it: with it the baseline no
    longer held a −0.65 rad torso twist (same item).
    """

    name = "arm"

    def __init__(self, num_envs: int, gain: float, limit: float = ARM_INTEGRAL_LIMIT, dt: float = 1.0 / CONTROL_HZ):
        super().__init__(num_envs, len(ARM_JOINTS), gain, limit, dt)

    def __call__(self, q_arms: np.ndarray, target_arms: np.ndarray) -> np.ndarray:
        """The offsets (N, 14) to add to the arm targets, given the measured arm joints (N, 14)."""
        return self.accumulate(target_arms - q_arms)


class TorsoIntegrator(IntegralAction):
    """Integral action on the waist targets from the torso orientation error.

    The torso command is the torso's yaw, roll and pitch in the pelvis heading
    frame, and the waist's joints (yaw, roll, pitch: ``WAIST_JOINTS``) are
    residual on it, so with the pelvis level and no waist action the PD holds
    the torso at the command less its sag.  The policy left a steady error:
    held 5 s, ulc_g1_v6 twisted 0.26 rad for 0.3, pitched 0.20 for 0.3 and
    rolled 0.14 for 0.2 (0.04 with none).  Accumulating the error (command −
    measured, per angle) into the waist's targets closes it; run on v6 without
    training it held all three exactly and cut the trained-box E_y / E_p / E_r
    from 0.095 / 0.090 / 0.092 to 0.053 / 0.067 / 0.063 rad, but it walked worse
    (E_v 0.276 → 0.300): the policy trains with it (docs/results.md, item 34).
    """

    name = "torso"

    def __init__(self, num_envs: int, gain: float, limit: float = TORSO_INTEGRAL_LIMIT, dt: float = 1.0 / CONTROL_HZ):
        super().__init__(num_envs, len(WAIST_JOINTS), gain, limit, dt)

    def __call__(self, torso: np.ndarray, target_torso: np.ndarray) -> np.ndarray:
        """The offsets (N, 3) to add to the waist targets, given the measured torso yaw, roll, pitch (N, 3)."""
        return self.accumulate(wrap_angle(target_torso - torso))
