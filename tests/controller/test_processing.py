"""Tests for command processing: quintic interpolation, delayed release, rate limiting."""

from __future__ import annotations

import numpy as np
import pytest

from ulc_teleop.controller import commands
from ulc_teleop.controller.processing import (
    CommandProcessor,
    DelayedRelease,
    QuinticInterpolator,
    RateLimiter,
    delayed_release_step,
    quintic_blend,
)

DT = 0.02
INTERVAL = 1.0
STEPS = round(INTERVAL / DT)  # 50 control steps per interpolation


# ---------------------------------------------------------------- quintic blend


def test_blend_boundary_values():
    assert quintic_blend(0.0) == 0.0
    assert quintic_blend(1.0) == 1.0
    assert quintic_blend(0.5) == pytest.approx(0.5)
    # t = min(t_step / T, 1): beyond the interval the blend is held at 1 (and at 0 before it).
    assert quintic_blend(1.7) == 1.0
    assert quintic_blend(-0.3) == 0.0


def test_blend_derivatives_match_finite_differences():
    h = 1e-4
    # Interior: central differences agree with the polynomial's derivatives, 30t²(1−t)² and 60t(1−t)(1−2t).
    t = np.linspace(0.05, 0.95, 19)
    velocity = (quintic_blend(t + h) - quintic_blend(t - h)) / (2 * h)
    acceleration = (quintic_blend(t + h) - 2 * quintic_blend(t) + quintic_blend(t - h)) / h**2
    np.testing.assert_allclose(velocity, 30 * t**2 * (1 - t) ** 2, atol=1e-6)
    np.testing.assert_allclose(acceleration, 60 * t * (1 - t) * (1 - 2 * t), atol=1e-4)
    # Ends: one-sided differences from inside the interval vanish.
    s0, s1, s2 = quintic_blend([0.0, h, 2 * h])
    assert abs((s1 - s0) / h) < 1e-6
    assert abs((s2 - 2 * s1 + s0) / h**2) < 1e-2
    e0, e1, e2 = quintic_blend([1.0, 1.0 - h, 1.0 - 2 * h])
    assert abs((e0 - e1) / h) < 1e-6
    assert abs((e0 - 2 * e1 + e2) / h**2) < 1e-2


def test_blend_is_monotonic():
    s = quintic_blend(np.linspace(0.0, 1.0, 1001))
    assert np.all(np.diff(s) > 0.0)


# ---------------------------------------------------------------- interpolator


def _interp(num_envs=3, dim=4, initial=0.0):
    return QuinticInterpolator(num_envs, dim, interval=INTERVAL, dt=DT, initial=np.full(dim, initial))


def test_interpolator_reaches_goal_after_interval_and_stays():
    interp = _interp()
    goal = np.array([1.0, -2.0, 0.5, 3.0])
    interp.set_goal(goal)
    trajectory = np.stack([interp.step() for _ in range(STEPS)])
    assert trajectory.shape == (STEPS, 3, 4)
    np.testing.assert_array_equal(trajectory[-1], np.broadcast_to(goal, (3, 4)))
    assert np.all(trajectory[-2] != trajectory[-1])  # not there one step early
    assert interp.done.all()
    for _ in range(20):
        np.testing.assert_array_equal(interp.step(), np.broadcast_to(goal, (3, 4)))


def test_interpolator_follows_quintic_and_is_monotonic():
    interp = _interp(num_envs=1, dim=2)
    goal = np.array([2.0, -1.0])
    interp.set_goal(goal)
    trajectory = np.stack([interp.step()[0] for _ in range(STEPS)])
    t = np.arange(1, STEPS + 1) * DT / INTERVAL
    np.testing.assert_allclose(trajectory, quintic_blend(t)[:, None] * goal, atol=1e-12)
    assert np.all(np.diff(trajectory[:, 0]) > 0.0)
    assert np.all(np.diff(trajectory[:, 1]) < 0.0)
    # Smooth start and stop: the first and last increments are tiny compared with the middle.
    increments = np.abs(np.diff(np.concatenate([[0.0], trajectory[:, 0]])))
    assert increments[0] < 5e-3 * increments.max()  # a linear ramp would give 1
    assert increments[-1] < 5e-3 * increments.max()


def test_interpolator_reset_holds_value():
    interp = _interp()
    interp.reset(np.array([0.1, 0.2, 0.3, 0.4]))
    np.testing.assert_array_equal(interp.current, np.broadcast_to([0.1, 0.2, 0.3, 0.4], (3, 4)))
    np.testing.assert_array_equal(interp.step(), np.broadcast_to([0.1, 0.2, 0.3, 0.4], (3, 4)))


def test_set_goal_midway_starts_from_current_value():
    interp = _interp(num_envs=1, dim=1)
    interp.set_goal(np.array([1.0]))
    for _ in range(STEPS // 2):
        interp.step()
    midway = interp.current.copy()
    assert 0.0 < midway[0, 0] < 1.0
    interp.set_goal(np.array([-1.0]))
    np.testing.assert_array_equal(interp.current, midway)  # setting a goal does not move the command
    np.testing.assert_array_equal(interp.start, midway)
    first = interp.step()
    # Continuous: one step after retargeting moves only a blend-sized sliver away from the midway value.
    assert abs(first[0, 0] - midway[0, 0]) <= abs(-1.0 - midway[0, 0]) * quintic_blend(DT / INTERVAL) + 1e-15
    for _ in range(STEPS - 1):
        last = interp.step()
    assert last[0, 0] == -1.0


def test_interpolator_mask_only_affects_selected_envs():
    interp = _interp(num_envs=4, dim=2)
    mask = np.array([True, False, True, False])
    interp.set_goal(np.array([1.0, 1.0]), env_mask=mask)
    for _ in range(STEPS):
        out = interp.step()
    np.testing.assert_array_equal(out[mask], np.ones((2, 2)))
    np.testing.assert_array_equal(out[~mask], np.zeros((2, 2)))

    # Integer indices and per-selected-env rows work too; goals may be given per env.
    interp.set_goal(np.array([[5.0, 6.0]]), env_mask=np.array([3]))
    interp.reset(np.array([[9.0, 9.0], [8.0, 8.0], [7.0, 7.0], [6.0, 6.0]]), env_mask=np.array([False, True, False, False]))
    for _ in range(STEPS):
        out = interp.step()
    np.testing.assert_array_equal(out, [[1.0, 1.0], [8.0, 8.0], [1.0, 1.0], [5.0, 6.0]])


def test_interpolator_staggered_goals_advance_independently():
    interp = _interp(num_envs=2, dim=1)
    interp.set_goal(np.array([1.0]), env_mask=np.array([True, False]))
    for _ in range(STEPS // 2):
        interp.step()
    interp.set_goal(np.array([1.0]), env_mask=np.array([False, True]))
    for _ in range(STEPS // 2):
        out = interp.step()
    assert out[0, 0] == 1.0
    assert out[1, 0] == pytest.approx(0.5)
    np.testing.assert_allclose(interp.phase, [1.0, 0.5])


def test_interpolator_defaults_to_standing_command_for_ulc_layout():
    interp = QuinticInterpolator(2, commands.DIM)
    np.testing.assert_array_equal(interp.current, np.broadcast_to(commands.DEFAULT, (2, commands.DIM)))


def test_zero_interval_jumps_to_goal():
    interp = QuinticInterpolator(1, 2, interval=0.0, dt=DT, initial=np.zeros(2))
    interp.set_goal(np.array([1.0, 2.0]))
    np.testing.assert_array_equal(interp.step(), [[1.0, 2.0]])


# ---------------------------------------------------------------- delayed release


def test_delayed_release_hand_computed_sequence():
    # One env, two fields.  Field 0 is withheld, withheld, released, released;
    # field 1 is released, withheld, withheld, released.
    deltas = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0]])
    ds = np.array([[1, 0], [1, 1], [0, 1], [0, 0]])
    expected_effective = np.array([[0.0, 10.0], [0.0, 0.0], [6.0, 0.0], [4.0, 90.0]])
    expected_accumulated = np.array([[1.0, 0.0], [3.0, 20.0], [0.0, 50.0], [0.0, 0.0]])

    accumulated = np.zeros(2)
    for delta, d, eff, acc in zip(deltas, ds, expected_effective, expected_accumulated):
        effective, accumulated = delayed_release_step(delta, accumulated, d)
        np.testing.assert_array_equal(effective, eff)
        np.testing.assert_array_equal(accumulated, acc)

    # The class applies the same equations when d is injected.
    delay = DelayedRelease(1, 2, p=0.5, rng=np.random.default_rng(0))
    for delta, d, eff, acc in zip(deltas, ds, expected_effective, expected_accumulated):
        np.testing.assert_array_equal(delay.step(delta[None], d=d[None]), eff[None])
        np.testing.assert_array_equal(delay.accumulated, acc[None])


def test_delayed_release_conserves_increments():
    rng = np.random.default_rng(1)
    delay = DelayedRelease(8, 5, p=0.5, rng=np.random.default_rng(2))
    deltas = rng.normal(size=(40, 8, 5))
    effective = np.stack([delay.step(d) for d in deltas])
    np.testing.assert_allclose(effective.sum(axis=0) + delay.accumulated, deltas.sum(axis=0), atol=1e-12)
    assert np.any(delay.accumulated != 0.0)  # something is actually still held back


def test_delayed_release_p_zero_and_disabled_are_identity():
    deltas = np.random.default_rng(3).normal(size=(10, 4, 3))
    zero_p = DelayedRelease(4, 3, p=0.0, rng=np.random.default_rng(4))
    disabled = DelayedRelease(4, 3, p=0.5, rng=np.random.default_rng(4), enabled=False)
    for delta in deltas:
        np.testing.assert_array_equal(zero_p.step(delta), delta)
        np.testing.assert_array_equal(disabled.step(delta), delta)
    np.testing.assert_array_equal(zero_p.accumulated, 0.0)
    np.testing.assert_array_equal(disabled.accumulated, 0.0)


def test_disabling_releases_pending_increments():
    delay = DelayedRelease(1, 1, rng=np.random.default_rng(0))
    delay.step(np.array([[2.0]]), d=np.array([[1]]))
    delay.enabled = False
    np.testing.assert_array_equal(delay.step(np.array([[1.0]])), [[3.0]])
    np.testing.assert_array_equal(delay.step(np.array([[1.0]])), [[1.0]])


def test_delayed_release_seeded_rng_is_deterministic():
    deltas = np.random.default_rng(5).normal(size=(20, 3, 4))
    a = DelayedRelease(3, 4, rng=np.random.default_rng(42))
    b = DelayedRelease(3, 4, rng=np.random.default_rng(42))
    out_a = np.stack([a.step(d) for d in deltas])
    out_b = np.stack([b.step(d) for d in deltas])
    np.testing.assert_array_equal(out_a, out_b)
    assert 0.3 < np.mean(out_a == 0.0) < 0.7  # about half the increments withheld at p = 0.5


def test_delayed_release_reset_mask():
    delay = DelayedRelease(3, 2, rng=np.random.default_rng(0))
    delay.step(np.ones((3, 2)), d=np.ones((3, 2)))
    delay.reset(np.array([False, True, False]))
    np.testing.assert_array_equal(delay.accumulated, [[1.0, 1.0], [0.0, 0.0], [1.0, 1.0]])


def test_delayed_release_rejects_p_one():
    with pytest.raises(ValueError):
        DelayedRelease(1, 1, p=1.0)


# ---------------------------------------------------------------- command processor


def _processor(num_envs=4, dim=3, seed=0, delay_enabled=True):
    return CommandProcessor(
        num_envs, dim, interval=INTERVAL, dt=DT, delay_p=0.5, rng=np.random.default_rng(seed),
        delay_enabled=delay_enabled, initial=np.zeros(dim),
    )


def test_processor_delay_lags_then_converges_to_goal():
    proc = _processor()
    goal = np.array([1.0, -0.5, 2.0])
    proc.set_goal(goal)
    lagged = False
    for _ in range(STEPS):
        intended, effective = proc.step()
        lagged |= bool(np.any(effective != intended))
    assert lagged
    np.testing.assert_array_equal(intended, np.broadcast_to(goal, (4, 3)))
    # After the goal is reached, every withheld increment is released within a few steps.
    for _ in range(60):
        intended, effective = proc.step()
    np.testing.assert_array_equal(intended, np.broadcast_to(goal, (4, 3)))
    np.testing.assert_array_equal(effective, np.broadcast_to(goal, (4, 3)))
    np.testing.assert_array_equal(proc.delay.accumulated, 0.0)


def test_processor_effective_is_a_past_intended_value():
    # Each field of the delayed command equals the intended value at that field's last release.
    proc = _processor(num_envs=2, dim=2, seed=7)
    proc.set_goal(np.array([1.0, 3.0]))
    last_released = proc.intended
    for _ in range(STEPS):
        intended, effective = proc.step()
        released = ~proc.delay.last_d
        last_released = np.where(released, intended, last_released)
        np.testing.assert_allclose(effective, last_released, atol=1e-12)
        assert np.all(effective <= intended + 1e-12)  # lags behind a rising command, never ahead


def test_processor_without_delay_effective_equals_intended():
    proc = _processor(delay_enabled=False)
    proc.set_goal(np.array([0.3, 0.2, 0.1]))
    for _ in range(STEPS + 5):
        intended, effective = proc.step()
        np.testing.assert_array_equal(effective, intended)


def test_processor_reset_mask():
    proc = _processor(num_envs=3, dim=2)
    proc.set_goal(np.array([1.0, 1.0]))
    for _ in range(10):
        proc.step()
    before = proc.effective
    proc.reset(np.array([5.0, 5.0]), env_mask=np.array([False, True, False]))
    np.testing.assert_array_equal(proc.intended[1], [5.0, 5.0])
    np.testing.assert_array_equal(proc.effective[1], [5.0, 5.0])
    np.testing.assert_array_equal(proc.effective[[0, 2]], before[[0, 2]])
    np.testing.assert_array_equal(proc.delay.accumulated[1], 0.0)
    intended, effective = proc.step()
    np.testing.assert_array_equal(intended[1], [5.0, 5.0])
    np.testing.assert_array_equal(effective[1], [5.0, 5.0])


def test_processor_is_deterministic_with_seed():
    def run(seed):
        proc = _processor(seed=seed)
        proc.set_goal(np.array([1.0, 2.0, 3.0]))
        return np.stack([proc.step()[1] for _ in range(STEPS)])

    np.testing.assert_array_equal(run(11), run(11))
    assert not np.array_equal(run(11), run(12))


# ---------------------------------------------------------------- rate limiter


def test_rate_limiter_respects_per_field_max_step_and_reaches_target():
    limiter = RateLimiter(commands.MAX_RATE, DT)
    np.testing.assert_array_equal(limiter.value, commands.DEFAULT)  # starts standing, not at the first target
    target = np.clip(commands.DEFAULT + 1.0, commands.LOWER, commands.UPPER)
    max_step = commands.MAX_RATE * DT
    previous = limiter.value
    for _ in range(200):
        value = limiter.step(target)
        assert np.all(np.abs(value - previous) <= max_step + 1e-12)
        previous = value
    np.testing.assert_array_equal(value, target)


def test_rate_limiter_full_step_when_far_and_exact_when_near():
    limiter = RateLimiter(np.array([1.0, 10.0]), dt=0.1, initial=np.zeros(2))
    np.testing.assert_allclose(limiter.step(np.array([5.0, -0.5])), [0.1, -0.5])
    np.testing.assert_allclose(limiter.step(np.array([5.0, -0.5])), [0.2, -0.5])
    limiter.reset(np.array([4.95, 0.0]))
    np.testing.assert_array_equal(limiter.step(np.array([5.0, 0.0])), [5.0, 0.0])


def test_rate_limiter_batched_and_rejects_non_finite():
    limiter = RateLimiter(np.array([1.0]), dt=0.5, initial=np.zeros((3, 1)))
    np.testing.assert_allclose(limiter.step(np.array([[2.0], [-2.0], [0.25]])), [[0.5], [-0.5], [0.25]])
    with pytest.raises(ValueError):
        limiter.step(np.array([np.nan]))
