"""Tests for the Holosoma G1 locomotion policy wrapper (needs holosoma-inference 0.1.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ulc_teleop.controller.frames import projected_gravity
from ulc_teleop.controller.gait import PHASE_DT
from ulc_teleop.robots.g1.joints import DAMPED_ARM_JOINTS, G1_JOINTS

pytest.importorskip("onnxruntime")
pytest.importorskip("holosoma_inference")

from ulc_teleop.controller import holosoma_loco as hl  # noqa: E402
from ulc_teleop.controller.holosoma_loco import HolosomaLocomotionPolicy  # noqa: E402

UPRIGHT = np.array([0.0, 0.0, -1.0])
ZERO3 = np.zeros(3)


@pytest.fixture(scope="module")
def policy():
    return HolosomaLocomotionPolicy()


@pytest.fixture()
def fresh(policy):
    policy.reset()
    return policy


def test_layout_is_sorted_and_100_wide():
    names = [t.name for t in hl.OBS_TERMS]
    assert names == sorted(names)
    assert hl.OBS_DIM == 100
    expected = {
        "actions": (slice(0, 29), 1.0),
        "base_ang_vel": (slice(29, 32), 0.25),
        "command_ang_vel": (slice(32, 33), 1.0),
        "command_lin_vel": (slice(33, 35), 1.0),
        "cos_phase": (slice(35, 37), 1.0),
        "dof_pos": (slice(37, 66), 1.0),
        "dof_vel": (slice(66, 95), 0.05),
        "projected_gravity": (slice(95, 98), 1.0),
        "sin_phase": (slice(98, 100), 1.0),
    }
    assert {n: (hl.OBS_SLICES[n], hl.OBS_SCALES[n]) for n in names} == expected


def test_model_signature_and_metadata(policy):
    (inp,) = policy._session.get_inputs()
    assert inp.name == "actor_obs" and list(inp.shape) == [1, 100]
    assert policy.policy_joint_names == G1_JOINTS.names  # policy order is DDS order
    np.testing.assert_allclose(policy.kp, G1_JOINTS.kp, rtol=1e-6)
    rule = np.ones(len(G1_JOINTS.names), dtype=bool)
    rule[DAMPED_ARM_JOINTS] = False  # the arms' kd is ours
    np.testing.assert_allclose(policy.kd[rule], G1_JOINTS.kd[rule], rtol=1e-6)
    assert np.all(policy.kd[~rule] < G1_JOINTS.kd[~rule])
    assert policy.kp[G1_JOINTS.index["left_knee_joint"]] == pytest.approx(99.098427777)
    assert policy.kd[G1_JOINTS.index["right_wrist_yaw_joint"]] == pytest.approx(1.068141502)
    np.testing.assert_allclose(policy.default_pose, G1_JOINTS.default)
    np.testing.assert_allclose(policy.command_low, [-1, -1, -1])
    np.testing.assert_allclose(policy.command_high, [1, 1, 1])
    assert policy.action_scale == 0.25


def test_observation_slices(fresh):
    rng = np.random.default_rng(0)
    q = fresh.default_pose + rng.uniform(-0.3, 0.3, 29)
    dq = rng.uniform(-2, 2, 29)
    gyro = np.array([0.4, -0.8, 1.2])
    gravity = np.array([0.1, -0.2, -0.97])
    fresh._last_action = rng.uniform(-1, 1, 29)
    command = np.array([0.3, -0.2, 0.5])
    obs = fresh.build_observation(q, dq, gyro, gravity, command)
    assert obs.shape == (1, 100) and obs.dtype == np.float32
    o = obs[0].astype(np.float64)
    s = hl.OBS_SLICES
    np.testing.assert_allclose(o[s["actions"]], fresh._last_action, atol=1e-6)
    np.testing.assert_allclose(o[s["base_ang_vel"]], 0.25 * gyro, atol=1e-6)
    np.testing.assert_allclose(o[s["command_ang_vel"]], [0.5], atol=1e-6)
    np.testing.assert_allclose(o[s["command_lin_vel"]], [0.3, -0.2], atol=1e-6)
    np.testing.assert_allclose(o[s["cos_phase"]], [1.0, -1.0], atol=1e-6)  # phase (0, pi)
    np.testing.assert_allclose(o[s["dof_pos"]], q - G1_JOINTS.default, atol=1e-6)
    np.testing.assert_allclose(o[s["dof_vel"]], 0.05 * dq, atol=1e-6)
    np.testing.assert_allclose(o[s["projected_gravity"]], gravity, atol=1e-6)
    np.testing.assert_allclose(o[s["sin_phase"]], [0.0, 0.0], atol=1e-6)


def test_command_is_clipped_to_training_range(fresh):
    obs = fresh.build_observation(G1_JOINTS.default, np.zeros(29), ZERO3, UPRIGHT, [3.0, -2.0, 1.5])
    np.testing.assert_allclose(obs[0, hl.OBS_SLICES["command_lin_vel"]], [1.0, -1.0])
    np.testing.assert_allclose(obs[0, hl.OBS_SLICES["command_ang_vel"]], [1.0])


def test_gait_phase(fresh):
    walk = [0.4, 0.0, 0.0]
    fresh.advance_phase(walk)
    np.testing.assert_allclose(fresh.phase, [PHASE_DT, PHASE_DT - math.pi])
    assert PHASE_DT == pytest.approx(2 * math.pi / 50)
    for _ in range(49):
        fresh.advance_phase(walk)
    # one full 1.0 s gait period at 50 Hz: back to the start (0, pi) == (0, -pi)
    np.testing.assert_allclose(np.sin(fresh.phase), [0, 0], atol=1e-9)
    np.testing.assert_allclose(np.cos(fresh.phase), [1, -1], atol=1e-9)
    assert np.all(fresh.phase >= -math.pi) and np.all(fresh.phase < math.pi)
    # zero command: both feet at pi
    fresh.advance_phase([0.0, 0.0, 0.0])
    assert fresh.standing
    np.testing.assert_allclose(fresh.phase, [math.pi, math.pi])
    fresh.advance_phase([0.005, 0.0, 0.0])  # below threshold is still standing
    np.testing.assert_allclose(fresh.phase, [math.pi, math.pi])
    # first moving tick after standing resets to (0, pi) without advancing
    fresh.advance_phase([0.0, 0.0, 0.3])
    assert not fresh.standing
    np.testing.assert_allclose(fresh.phase, [0.0, math.pi])


def test_standing_targets_near_default(fresh):
    targets = fresh.act(G1_JOINTS.default, np.zeros(29), ZERO3, UPRIGHT, ZERO3)
    assert targets.shape == (29,)
    assert np.all(np.isfinite(targets))
    assert np.max(np.abs(targets - G1_JOINTS.default)) < 0.2
    obs = fresh.last_observation[0]
    np.testing.assert_allclose(obs[hl.OBS_SLICES["sin_phase"]], [0, 0], atol=1e-6)
    np.testing.assert_allclose(obs[hl.OBS_SLICES["cos_phase"]], [-1, -1], atol=1e-6)
    # targets = default + 0.25 * action, and the raw action feeds the next obs
    np.testing.assert_allclose(targets, G1_JOINTS.default + 0.25 * fresh.last_action, atol=1e-9)
    fresh.act(G1_JOINTS.default, np.zeros(29), ZERO3, UPRIGHT, ZERO3)
    np.testing.assert_allclose(
        fresh.last_observation[0, hl.OBS_SLICES["actions"]], (targets - G1_JOINTS.default) / 0.25, atol=1e-5
    )


def test_deterministic(policy):
    rng = np.random.default_rng(1)
    inputs = [
        (G1_JOINTS.default + rng.normal(0, 0.05, 29), rng.normal(0, 0.5, 29), rng.normal(0, 0.2, 3), UPRIGHT, cmd)
        for cmd in ([0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.2, 0.1, -0.3])
        for _ in range(3)
    ]

    def rollout():
        policy.reset()
        return np.stack([policy.act(*args) for args in inputs])

    np.testing.assert_array_equal(rollout(), rollout())


def test_joint_order_round_trip(policy):
    x = np.arange(29.0)
    np.testing.assert_array_equal(policy.to_dds(policy.to_policy(x)), x)
    np.testing.assert_array_equal(policy.to_policy(policy.to_dds(x)), x)
    names = np.array(G1_JOINTS.names)
    assert tuple(policy.to_policy(names)) == policy.policy_joint_names


def test_rejects_bad_inputs(fresh):
    with pytest.raises(ValueError):
        fresh.act(np.zeros(28), np.zeros(29), ZERO3, UPRIGHT, ZERO3)
    with pytest.raises(ValueError):
        fresh.act(G1_JOINTS.default, np.full(29, np.nan), ZERO3, UPRIGHT, ZERO3)


def test_projected_gravity_from_quat():
    np.testing.assert_allclose(projected_gravity([1, 0, 0, 0]), UPRIGHT, atol=1e-12)
    # pitched forward by 0.3 rad about y: gravity tilts towards +x in the body frame
    a = 0.3
    g = projected_gravity([math.cos(a / 2), 0, math.sin(a / 2), 0])
    np.testing.assert_allclose(g, [math.sin(a), 0, -math.cos(a)], atol=1e-12)


def test_missing_package_error(monkeypatch):
    def missing(name):
        raise ModuleNotFoundError(name)

    monkeypatch.setattr(hl.importlib.resources, "files", missing)
    with pytest.raises(hl.HolosomaNotInstalledError, match="pip install --no-deps holosoma-inference==0.1.3"):
        hl.model_path()


def test_batched_policy_equals_one_policy_per_env():
    n, rng = 5, np.random.default_rng(3)
    batched = hl.BatchedHolosomaPolicy(n)
    singles = [HolosomaLocomotionPolicy() for _ in range(n)]
    commands = rng.uniform(-1.2, 1.2, (n, 3))
    commands[0] = 0.0  # one env standing
    for step in range(12):
        q = G1_JOINTS.default + rng.normal(0.0, 0.05, (n, 29))
        dq, gyro = rng.normal(0.0, 0.5, (n, 29)), rng.normal(0.0, 0.2, (n, 3))
        gravity = np.tile(UPRIGHT, (n, 1)) + rng.normal(0.0, 0.02, (n, 3))
        if step == 6:  # env 2 starts a new episode
            batched.reset(np.arange(n) == 2)
            singles[2].reset()
        targets = batched.act(q, dq, gyro, gravity, commands)
        expected = np.stack([p.act(q[i], dq[i], gyro[i], gravity[i], commands[i]) for i, p in enumerate(singles)])
        np.testing.assert_allclose(targets, expected, atol=1e-5)
    assert targets.shape == (n, 29)
