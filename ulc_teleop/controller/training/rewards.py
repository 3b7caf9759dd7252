"""ULC reward terms: small pure functions on batched arrays, weights in RewardsCfg.

Tracking terms return the kernel exp(−err²/σ²) in [0, 1]; the env multiplies
by the weight (and dt).  Penalties return a non-negative magnitude; their
weights are negative.
"""

from __future__ import annotations

import numpy as np


def exp_kernel(squared_error: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-squared_error / sigma**2)


def track_velocity(v_xy: np.ndarray, v_cmd_xy: np.ndarray, sigma: float) -> np.ndarray:
    return exp_kernel(np.sum((v_xy - v_cmd_xy) ** 2, axis=-1), sigma)


def track_scalar(value: np.ndarray, target: np.ndarray, sigma: float) -> np.ndarray:
    return exp_kernel((value - target) ** 2, sigma)


def track_joints(q: np.ndarray, q_cmd: np.ndarray, sigma: float) -> np.ndarray:
    return exp_kernel(np.sum((q - q_cmd) ** 2, axis=-1), sigma)


def com_over_feet(com_xy: np.ndarray, left_ankle_xy: np.ndarray, right_ankle_xy: np.ndarray, sigma: float) -> np.ndarray:
    midpoint = 0.5 * (left_ankle_xy + right_ankle_xy)
    return exp_kernel(np.sum((com_xy - midpoint) ** 2, axis=-1), sigma)


def lin_vel_z(v_z: np.ndarray) -> np.ndarray:
    return v_z**2


def power(torque: np.ndarray, joint_vel: np.ndarray) -> np.ndarray:
    return np.sum(np.abs(torque * joint_vel), axis=-1)


def joint_acc(joint_vel: np.ndarray, previous_joint_vel: np.ndarray, dt: float) -> np.ndarray:
    return np.sum(((joint_vel - previous_joint_vel) / dt) ** 2, axis=-1)


def action_rate(action: np.ndarray, previous_action: np.ndarray) -> np.ndarray:
    return np.sum((action - previous_action) ** 2, axis=-1)


def action_magnitude(action: np.ndarray) -> np.ndarray:
    return np.sum(action**2, axis=-1)


def base_orientation(roll: np.ndarray, pitch: np.ndarray, roll_mask: np.ndarray, pitch_mask: np.ndarray) -> np.ndarray:
    """Pelvis roll/pitch, each masked off when the torso command asks for that rotation."""
    return roll**2 * roll_mask + pitch**2 * pitch_mask


def soft_limit_excess(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    return np.sum(np.clip(lower - q, 0.0, None) + np.clip(q - upper, 0.0, None), axis=-1)


def torque_limit_excess(torque: np.ndarray, limit: np.ndarray, fraction: float = 0.999) -> np.ndarray:
    return np.sum(np.clip(np.abs(torque) - fraction * limit, 0.0, None), axis=-1)


def joint_deviation(q: np.ndarray, q_default: np.ndarray, q_allowed: np.ndarray | None = None) -> np.ndarray:
    """Σ|q − q_default|, or with ``q_allowed`` Σ of how far each joint is outside the range between its
    default and its allowed position: a posture a command needs is allowed, not asked for."""
    if q_allowed is None:
        return np.sum(np.abs(q - q_default), axis=-1)
    low, high = np.minimum(q_default, q_allowed), np.maximum(q_default, q_allowed)
    return np.sum(np.abs(q - np.clip(q, low, high)), axis=-1)


def feet_air_time(first_contact: np.ndarray, air_time: np.ndarray, moving: np.ndarray, cap: float = 0.4) -> np.ndarray:
    """Σ min(t_air, cap) over feet touching down this step, only when asked to move.

    Only single-foot touchdowns count: a step where both feet land together is
    a hop, not a stride.
    """
    single = first_contact.sum(axis=-1) == 1
    return np.sum(np.minimum(air_time, cap) * first_contact, axis=-1) * moving * single


def feet_slip(foot_vel_xy: np.ndarray, in_contact: np.ndarray) -> np.ndarray:
    return np.sum(np.linalg.norm(foot_vel_xy, axis=-1) * in_contact, axis=-1)


def feet_force(force_z: np.ndarray, threshold: float = 500.0, span: float = 400.0) -> np.ndarray:
    return np.sum(np.clip(force_z - threshold, 0.0, span), axis=-1)


def both_feet_air(in_contact: np.ndarray) -> np.ndarray:
    return (~in_contact.any(axis=-1)).astype(np.float64)


def feet_orientation(foot_gravity_xy: np.ndarray) -> np.ndarray:
    return np.sum(np.sum(foot_gravity_xy**2, axis=-1), axis=-1)
