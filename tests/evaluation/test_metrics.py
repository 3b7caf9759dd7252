"""Tracking metrics on synthetic trajectories with known errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ulc_teleop.controller import commands as C
from ulc_teleop.evaluation.metrics import (
    METRICS,
    TrackingAccumulator,
    capability_mask,
    fallen,
    measure,
    step_errors,
    summarize_seeds,
    tilt_of,
)

ALL = ("velocity", "yaw_rate", "height", "torso_yaw", "torso_pitch", "torso_roll", "arms")
ARM_DEFAULT = C.DEFAULT[C.ARMS]


def wxyz(rotation: Rotation) -> np.ndarray:
    x, y, z, w = rotation.as_quat()
    return np.array([w, x, y, z])


def torso_quat(pelvis_yaw, yaw, roll, pitch) -> np.ndarray:
    """World torso orientation: pelvis heading, then ZXY (yaw, roll, pitch) relative to it."""
    return wxyz(Rotation.from_euler("Z", pelvis_yaw) * Rotation.from_euler("ZXY", [yaw, roll, pitch]))


def command(**fields) -> np.ndarray:
    cmd = C.default_command()
    for name, value in fields.items():
        cmd[C.index(name)] = value
    return cmd


def synthetic_trajectory():
    """Two steps with hand-computed errors; the pelvis faces +y (yaw 90°)."""
    pelvis = wxyz(Rotation.from_euler("Z", np.pi / 2))
    arms1 = ARM_DEFAULT + np.r_[np.full(7, 0.1), np.full(7, -0.2)]  # |err| mean 0.15
    arms2 = ARM_DEFAULT + 0.05  # 0.05
    m1 = measure([0, 0, 0.70], pelvis, [0.0, 1.0, 0.0], [0, 0, 0.5], torso_quat(np.pi / 2, 0.3, 0.0, 0.2), arms1)
    c1 = command(vx=0.8, vy=0.0, wz=0.3, height=0.75, torso_yaw=0.1, torso_roll=0.0, torso_pitch=0.5)
    # Step 2: heading-frame velocity (0, 0.5) from world (-0.5, 0, 0); torso yaw wraps around ±π.
    m2 = measure([0, 0, 0.80], pelvis, [-0.5, 0.0, 0.0], [0, 0, -0.1], torso_quat(np.pi / 2, 3.1, -0.1, 0.0), arms2)
    c2 = command(vx=0.0, vy=0.2, wz=0.1, height=0.75, torso_yaw=-3.1, torso_roll=0.1, torso_pitch=0.0)
    expected = {
        "E_v": (0.2 + 0.3) / 2,
        "E_w": (0.2 + 0.2) / 2,
        "E_h": (0.05 + 0.05) / 2,
        "E_y": (0.2 + (2 * np.pi - 6.2)) / 2,
        "E_p": (0.3 + 0.0) / 2,
        "E_r": (0.0 + 0.2) / 2,
        "E_a": (0.15 + 0.05) / 2,
    }
    return [m1, m2], [c1, c2], expected


def test_measure_rotates_velocity_into_heading_frame_and_reads_torso_euler():
    (m1, m2), _, _ = synthetic_trajectory()
    np.testing.assert_allclose(m1.velocity_xy, [[1.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(m2.velocity_xy, [[0.0, 0.5]], atol=1e-12)
    np.testing.assert_allclose(m1.torso, [[0.3, 0.0, 0.2]], atol=1e-12)
    np.testing.assert_allclose(m1.yaw_rate, [0.5])
    np.testing.assert_allclose(m1.height, [0.70])


def trajectory_errors(measurements, intended, capabilities) -> dict:
    """Mean absolute errors of a whole trajectory, accumulated step by step as the harness does."""
    accumulator = TrackingAccumulator(tuple(capabilities))
    for measurement, command in zip(measurements, intended, strict=True):
        accumulator.add(step_errors(measurement, command))
    return accumulator.result()


def test_synthetic_trajectory_has_the_known_errors():
    measurements, commands, expected = synthetic_trajectory()
    result = trajectory_errors(measurements, commands, ALL)
    for metric in METRICS:
        assert result[metric] == pytest.approx(expected[metric], abs=1e-12), metric
    assert result["samples"] == 2


def test_step_errors_are_per_env():
    measurements, commands, expected = synthetic_trajectory()
    m1, m2 = measurements
    both = measure(np.r_[[[0, 0, 0.70]], [[0, 0, 0.80]]],
                   np.tile(wxyz(Rotation.from_euler("Z", np.pi / 2)), (2, 1)),
                   [[0.0, 1.0, 0.0], [-0.5, 0.0, 0.0]], [[0, 0, 0.5], [0, 0, -0.1]],
                   np.stack([torso_quat(np.pi / 2, 0.3, 0.0, 0.2), torso_quat(np.pi / 2, 3.1, -0.1, 0.0)]),
                   np.stack([m1.arms[0], m2.arms[0]]))
    errors = step_errors(both, np.stack(commands))
    np.testing.assert_allclose(errors["E_v"], [0.2, 0.3], atol=1e-12)
    np.testing.assert_allclose(errors["E_y"], [0.2, 2 * np.pi - 6.2], atol=1e-12)
    np.testing.assert_allclose(errors["E_a"], [0.15, 0.05], atol=1e-12)


def test_missing_capability_is_null():
    measurements, commands, _ = synthetic_trajectory()
    result = trajectory_errors(measurements, commands, ("velocity", "yaw_rate", "arms"))
    assert result["E_v"] is not None and result["E_w"] is not None and result["E_a"] is not None
    for metric in ("E_h", "E_y", "E_p", "E_r"):
        assert result[metric] is None


def test_capability_mask_covers_the_command_fields():
    assert capability_mask(ALL).all()
    mask = capability_mask(("velocity", "torso_pitch"))
    assert mask.tolist() == [i in (0, 1, C.index("torso_pitch")) for i in range(C.DIM)]
    with pytest.raises(ValueError):
        capability_mask(("flying",))


def test_masked_steps_and_fall_statistics():
    acc = TrackingAccumulator(ALL)
    acc.add({m: np.array([1.0, 100.0]) for m in METRICS}, mask=np.array([True, False]))
    acc.add({m: np.array([3.0, 5.0]) for m in METRICS})
    acc.end_episode(True, 1.5)
    acc.end_episode(False)
    acc.end_episode(True, 2.5)
    acc.end_episode(False)
    result = acc.result()
    assert result["E_v"] == pytest.approx(3.0)  # (1 + 3 + 5) / 3
    assert result["fall_rate"] == 0.5
    assert result["time_to_fall"] == pytest.approx(2.0)
    assert TrackingAccumulator(ALL).result()["time_to_fall"] is None


def test_fall_detection_by_height_and_tilt():
    upright = wxyz(Rotation.identity())
    tilted = wxyz(Rotation.from_euler("X", 1.2))
    assert tilt_of(tilted) == pytest.approx(1.2)
    arms = np.tile(ARM_DEFAULT, (3, 1))
    m = measure([[0, 0, 0.7], [0, 0, 0.2], [0, 0, 0.7]], [upright, upright, tilted], np.zeros((3, 3)), np.zeros((3, 3)),
                [upright, upright, tilted], arms)
    assert fallen(m).tolist() == [False, True, True]
    deepest = float(C.LOWER[C.index("height")])  # a squat a few mm short of the deepest command is not a fall
    m = measure([[0, 0, deepest - 0.01], [0, 0, 0.24], [0, 0, 0.7]], [upright] * 3, np.zeros((3, 3)), np.zeros((3, 3)),
                [upright] * 3, arms)
    assert fallen(m).tolist() == [False, True, False]


def test_summarize_seeds_mean_std_and_nulls():
    rows = [{**{m: 1.0 for m in METRICS}, "E_h": None, "fall_rate": 0.0, "time_to_fall": None},
            {**{m: 3.0 for m in METRICS}, "E_h": None, "fall_rate": 0.5, "time_to_fall": 4.0}]
    mean, std = summarize_seeds(rows)
    assert mean["E_v"] == 2.0 and std["E_v"] == 1.0
    assert mean["E_h"] is None and std["E_h"] is None
    assert mean["fall_rate"] == 0.25
    assert mean["time_to_fall"] == 4.0 and std["time_to_fall"] == 0.0
