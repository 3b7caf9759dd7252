"""Integral action on the arm joint targets, shared by the ULC runtime and its training env."""

from __future__ import annotations

import numpy as np

from ulc_teleop.controller.gait import CONTROL_HZ
from ulc_teleop.robots.g1.joints import ARM_JOINTS

DEFAULT_GAIN = 2.0  # 1/s: the steady error decays with a 0.5 s time constant
ARM_INTEGRAL_LIMIT = 0.5  # rad per joint: about the sag of a horizontal arm under 2 kg


class ArmIntegrator:
    """Integral action on the arm joint targets of N robots.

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
    item 26).  A gain of 0 is no integrator: ULC policies trained without one (the
    gain is in each policy's metadata).  The baseline's PD arms do without it:
    with it the baseline no longer held a −0.65 rad torso twist (same item).
    """

    def __init__(self, num_envs: int, gain: float, limit: float = ARM_INTEGRAL_LIMIT, dt: float = 1.0 / CONTROL_HZ):
        if not (np.isfinite(gain) and gain >= 0.0):
            raise ValueError(f"arm integral gain must be a finite number >= 0, not {gain!r}")
        self.gain, self.limit, self.dt = float(gain), float(limit), float(dt)
        self.offset = np.zeros((num_envs, len(ARM_JOINTS)))

    def reset(self, env_ids=slice(None)) -> None:
        self.offset[env_ids] = 0.0

    def __call__(self, q_arms: np.ndarray, target_arms: np.ndarray) -> np.ndarray:
        """Advance one control step on the measured arm joints (N, 14); returns the offsets (N, 14) to add."""
        if self.gain:
            self.offset = np.clip(self.offset + self.gain * self.dt * (target_arms - q_arms), -self.limit, self.limit)
        return self.offset
