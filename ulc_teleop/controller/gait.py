"""A two-foot gait clock, batched: phase per foot in [−π, π), advanced 2π/(50 Hz·1 s) a tick.

Standing (|v_xy| and |ωz| below 0.01) parks both feet at π; the first moving
tick restarts at (0, π), left and right half a cycle apart.  The published
holosoma locomotion policy is driven by exactly this clock, and the ULC policy
observes it too: with it, distilling the clock-driven teacher is well posed
(without it the student must guess the gait phase from a 0.12 s history).
"""

from __future__ import annotations

import math

import numpy as np

from ulc_teleop.controller.base import CONTROL_HZ

GAIT_PERIOD = 1.0
PHASE_DT = 2.0 * math.pi / (CONTROL_HZ * GAIT_PERIOD)
STANDING_THRESHOLD = 0.01
INITIAL_PHASE = (0.0, math.pi)
STANDING_PHASE = (math.pi, math.pi)


class GaitClock:
    def __init__(self, num_envs: int = 1):
        self.phase = np.tile(np.array(INITIAL_PHASE), (num_envs, 1))
        self.standing = np.zeros(num_envs, dtype=bool)

    def reset(self, env_mask=None) -> None:
        mask = slice(None) if env_mask is None else env_mask
        self.phase[mask] = INITIAL_PHASE
        self.standing[mask] = False

    def step(self, velocity_command: np.ndarray) -> np.ndarray:
        """Advance one tick for commands (N, 3) = (vx, vy, ωz); returns the phase (N, 2)."""
        command = np.atleast_2d(velocity_command)
        advanced = np.fmod(self.phase + PHASE_DT + math.pi, 2.0 * math.pi) - math.pi
        stand = (np.linalg.norm(command[:, :2], axis=-1) < STANDING_THRESHOLD) & (np.abs(command[:, 2]) < STANDING_THRESHOLD)
        start = ~stand & self.standing
        advanced[stand] = STANDING_PHASE
        advanced[start] = INITIAL_PHASE
        self.phase, self.standing = advanced, stand
        return self.phase

    def features(self) -> np.ndarray:
        """(N, 4): sin(left), sin(right), cos(left), cos(right)."""
        return np.concatenate([np.sin(self.phase), np.cos(self.phase)], axis=-1)
