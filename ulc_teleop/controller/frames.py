"""Rotation helpers shared by controllers, training and evaluation.

All functions take quaternions (w, x, y, z) or rotation matrices with any
leading batch shape, so the training env and the live controller use one code
path.
"""

from __future__ import annotations

import numpy as np


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    q = np.asarray(quat, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) w, x, y, z quaternions: the rotation ``b`` then ``a``."""
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


def axis_quat(axis: int, angle: np.ndarray) -> np.ndarray:
    """The quaternion (..., 4) of a rotation by ``angle`` about body axis ``axis`` (0 x, 1 y, 2 z)."""
    angle = np.asarray(angle, dtype=np.float64)
    quat = np.zeros(angle.shape + (4,))
    quat[..., 0], quat[..., 1 + axis] = np.cos(angle / 2), np.sin(angle / 2)
    return quat


def projected_gravity(quat: np.ndarray) -> np.ndarray:
    """World gravity direction (0, 0, −1) in the body frame: −(third row of R)."""
    return -quat_to_matrix(quat)[..., 2, :]


def yaw_of(quat: np.ndarray) -> np.ndarray:
    q = np.asarray(quat, dtype=np.float64)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def rot_z(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1), np.stack([zero, zero, one], -1)], -2)


def world_to_heading(vectors: np.ndarray, pelvis_quat: np.ndarray) -> np.ndarray:
    """Express world vectors in the yaw-aligned pelvis heading frame."""
    heading = rot_z(yaw_of(pelvis_quat))
    return np.einsum("...ji,...j->...i", heading, vectors)


def rot_x(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([one, zero, zero], -1), np.stack([zero, c, -s], -1), np.stack([zero, s, c], -1)], -2)


def rot_y(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1), np.stack([-s, zero, c], -1)], -2)


def zxy_matrix(yaw_roll_pitch: np.ndarray) -> np.ndarray:
    """R = Rz(yaw)·Rx(roll)·Ry(pitch) from (…, 3) angles."""
    yaw, roll, pitch = np.moveaxis(np.asarray(yaw_roll_pitch, dtype=np.float64), -1, 0)
    return rot_z(yaw) @ rot_x(roll) @ rot_y(pitch)


def zxy_angles(matrix: np.ndarray) -> np.ndarray:
    """(yaw, roll, pitch) (…, 3) of R = Rz(yaw)·Rx(roll)·Ry(pitch), roll within ±π/2."""
    roll = np.arcsin(np.clip(matrix[..., 2, 1], -1.0, 1.0))
    yaw = np.arctan2(-matrix[..., 0, 1], matrix[..., 1, 1])
    pitch = np.arctan2(-matrix[..., 2, 0], matrix[..., 2, 2])
    return np.stack([yaw, roll, pitch], -1)


def _in_heading_frame(pelvis_quat: np.ndarray, quat: np.ndarray) -> np.ndarray:
    heading = rot_z(yaw_of(pelvis_quat))
    return np.einsum("...ji,...jk->...ik", heading, quat_to_matrix(quat))


def torso_yaw_roll_pitch(pelvis_quat: np.ndarray, torso_quat: np.ndarray) -> np.ndarray:
    """Torso orientation relative to the pelvis heading frame, ZXY Euler (yaw, roll, pitch).

    R = Rz(yaw)·Rx(roll)·Ry(pitch); pitch > 0 bends forward.  This is the
    convention of the ULC command's torso fields.
    """
    return zxy_angles(_in_heading_frame(pelvis_quat, torso_quat))


def waist_angles_for_torso(pelvis_quat: np.ndarray, torso_yaw_roll_pitch: np.ndarray) -> np.ndarray:
    """The waist's (yaw, roll, pitch) joint angles (…, 3) that put the torso at ``torso_yaw_roll_pitch``
    (the heading-frame orientation :func:`torso_yaw_roll_pitch` measures) with the pelvis tilted as it is.

    The G1's waist joints turn about the pelvis's z, then x, then y axes, so
    with the pelvis level they are the torso angles themselves; a tilted pelvis
    (a squat pitches it forward, a load rolls it) is undone by the waist.
    """
    pelvis_in_heading = _in_heading_frame(pelvis_quat, pelvis_quat)
    return zxy_angles(np.swapaxes(pelvis_in_heading, -1, -2) @ zxy_matrix(torso_yaw_roll_pitch))


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi
