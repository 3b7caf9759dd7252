"""Command processing between the operator (or the command sampler) and the policy.

A raw command is a step: the operator moves a slider, the VR hand jumps, the
training sampler draws a new goal.  The ULC policy is trained on commands that
move the way a human's would, so raw goals are shaped before the policy sees
them.  This module holds the shaping, vectorized over a leading batch axis:
every state array is ``(N, D)`` for ``N`` parallel environments (training) and
``N = 1`` on the robot; nothing loops over environments in Python.

Quintic interpolation (ULC paper)
    A new goal is reached along a fifth-order polynomial in normalized time::

        q(t) = q_start + (q_goal - q_start) * s(t)
        s(t) = 10 t^3 - 15 t^4 + 6 t^5,      t = min(t_step / T_interval, 1)

    ``s`` is the unique quintic with s(0)=0, s(1)=1 and zero first and second
    derivatives at both ends, so the command starts and stops with zero
    velocity and zero acceleration: no step in position, velocity or
    acceleration for the policy to track.  ``T_interval`` defaults to 1.0 s.

Stochastic delayed release (ULC paper)
    The ULC paper trains against commands whose increments arrive late and in
    bursts, as teleoperation input does (network jitter, IK stalls, operator
    hesitation).  Per field and per control step a Bernoulli variable
    ``d ~ Bernoulli(p)`` (p = 0.5) decides whether the step's increment is held
    back::

        dq_eff = dq * (1 - d) + A * (1 - d)
        A     <- A * d + dq * d

    ``dq`` is the per-step increment of the interpolated command and ``A`` the
    increment withheld so far.  With d = 1 the increment is added to ``A`` and
    nothing moves; with d = 0 the current increment and everything withheld
    are released at once and ``A`` empties.  Nothing is lost (the sum of
    released increments plus ``A`` equals the sum of raw increments), so the
    delayed command lags the intended one but ends at the same goal.  A
    consequence used below: each field of the delayed command equals the
    intended command's value at that field's most recent release step.

Rate limiting (live teleop)
    On the robot the operator's input is not interpolated toward discrete
    goals; it streams.  :class:`RateLimiter` bounds how far each field may move
    per control step (``commands.MAX_RATE * dt``) so a jump in operator input
    becomes a ramp the policy can follow.

Masks: ``env_mask`` arguments accept ``None`` (all environments), a boolean
array of shape ``(N,)`` or an integer index array.  Goals and reset values may
be ``(D,)`` (broadcast), ``(N, D)`` (rows of the selected envs are used) or
``(M, D)`` with ``M`` the number of selected environments.
"""

from __future__ import annotations

import numpy as np

from ulc_teleop.controller import commands
from ulc_teleop.controller.base import CONTROL_DT

__all__ = [
    "quintic_blend",
    "delayed_release_step",
    "QuinticInterpolator",
    "DelayedRelease",
    "CommandProcessor",
    "RateLimiter",
]

# Normalized phases within this of 1 count as finished, so accumulating
# ``steps * dt / interval`` in floating point cannot leave an env a hair short
# of its goal after exactly ``interval / dt`` steps.
_PHASE_EPS = 1e-9


# --------------------------------------------------------------------------
# Pure functions
# --------------------------------------------------------------------------


def quintic_blend(t) -> np.ndarray:
    """s(t) = 10t^3 - 15t^4 + 6t^5 with t clipped to [0, 1].

    Clipping implements ``t = min(t_step / T_interval, 1)``: once the interval
    has elapsed the blend stays at 1 (the goal is held).
    """
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


def delayed_release_step(delta, accumulated, d) -> tuple[np.ndarray, np.ndarray]:
    """One step of the ULC delayed-release equations, exactly as written.

    ``effective = delta * (1 - d) + accumulated * (1 - d)`` and
    ``new_accumulated = accumulated * d + delta * d``.  ``d`` is 0/1 (bool or
    float) per element: 1 withholds this step's increment, 0 releases it
    together with everything withheld before.  All arguments broadcast.
    """
    delta = np.asarray(delta, dtype=np.float64)
    accumulated = np.asarray(accumulated, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    keep = 1.0 - d
    effective = delta * keep + accumulated * keep
    new_accumulated = accumulated * d + delta * d
    return effective, new_accumulated


# --------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------


def _as_mask(env_mask, num_envs: int) -> np.ndarray:
    """Normalize None / bool (N,) / integer indices into a bool (N,) mask."""
    if env_mask is None:
        return np.ones(num_envs, dtype=bool)
    env_mask = np.asarray(env_mask)
    if env_mask.dtype == bool:
        if env_mask.shape != (num_envs,):
            raise ValueError(f"env_mask must have shape ({num_envs},); got {env_mask.shape}")
        return env_mask
    if not np.issubdtype(env_mask.dtype, np.integer):
        raise TypeError(f"env_mask must be None, a bool array or integer indices; got dtype {env_mask.dtype}")
    mask = np.zeros(num_envs, dtype=bool)
    mask[env_mask.reshape(-1)] = True
    return mask


def _rows_for(value, mask: np.ndarray, dim: int) -> np.ndarray:
    """The (M, D) rows to write into the M selected envs, from (D,), (N, D) or (M, D)."""
    value = np.asarray(value, dtype=np.float64)
    num_envs = mask.shape[0]
    selected = int(mask.sum())
    if value.shape == (dim,):
        return np.broadcast_to(value, (selected, dim))
    if value.shape == (num_envs, dim):
        return value[mask]
    if value.shape == (selected, dim):
        return value
    raise ValueError(f"expected shape ({dim},), ({num_envs}, {dim}) or ({selected}, {dim}); got {value.shape}")


def _initial_rows(initial, num_envs: int, dim: int) -> np.ndarray:
    """Starting state: ``initial`` if given, else the ULC standing command (D == DIM) or zeros."""
    if initial is None:
        initial = commands.DEFAULT if dim == commands.DIM else np.zeros(dim)
    return np.array(_rows_for(initial, np.ones(num_envs, dtype=bool), dim), dtype=np.float64)


def _check_sizes(num_envs: int, dim: int) -> None:
    if int(num_envs) < 1 or int(dim) < 1:
        raise ValueError(f"num_envs and dim must be positive; got {num_envs}, {dim}")


# --------------------------------------------------------------------------
# Quintic interpolation
# --------------------------------------------------------------------------


class QuinticInterpolator:
    """Per-env quintic interpolation from the current command to the latest goal.

    State per env: the interpolation start, the goal and the number of steps
    since the goal was set.  :meth:`step` advances every env by ``dt`` and
    returns ``q(t)``; once ``t`` reaches 1 the goal is returned exactly and held.
    :meth:`set_goal` restarts the selected envs from their *current*
    interpolated value, so the command is continuous when a goal changes
    mid-way (its velocity restarts from zero, as the paper's scheme implies).
    """

    def __init__(self, num_envs: int, dim: int, interval: float = 1.0, dt: float = CONTROL_DT, initial=None):
        _check_sizes(num_envs, dim)
        if not dt > 0.0:
            raise ValueError(f"dt must be positive; got {dt}")
        if not interval >= 0.0:
            raise ValueError(f"interval must be non-negative; got {interval}")
        self.num_envs = int(num_envs)
        self.dim = int(dim)
        self.interval = float(interval)
        self.dt = float(dt)
        start = _initial_rows(initial, self.num_envs, self.dim)
        self._start = start.copy()
        self._goal = start.copy()
        self._current = start.copy()
        self._steps = np.full(self.num_envs, self._finished_steps(), dtype=np.int64)

    def _finished_steps(self) -> int:
        """A step count whose phase is 1 (counts saturate here instead of growing)."""
        if self.interval == 0.0:
            return 0
        return int(np.ceil(self.interval / self.dt)) + 1

    @property
    def phase(self) -> np.ndarray:
        """Normalized time t = min(t_step / T_interval, 1) per env, shape (N,)."""
        if self.interval == 0.0:
            return np.ones(self.num_envs)
        t = self._steps * (self.dt / self.interval)
        return np.where(t >= 1.0 - _PHASE_EPS, 1.0, t)

    @property
    def done(self) -> np.ndarray:
        """Which envs have reached (and now hold) their goal, shape (N,)."""
        return self.phase >= 1.0

    @property
    def current(self) -> np.ndarray:
        """The interpolated command, shape (N, D) (a copy)."""
        return self._current.copy()

    @property
    def goal(self) -> np.ndarray:
        return self._goal.copy()

    @property
    def start(self) -> np.ndarray:
        return self._start.copy()

    def _evaluate(self) -> np.ndarray:
        t = self.phase
        s = quintic_blend(t)[:, None]
        blended = self._start + (self._goal - self._start) * s
        # At t = 1 return the goal bit-for-bit (start + (goal - start) need not be).
        return np.where((t >= 1.0)[:, None], self._goal, blended)

    def set_goal(self, goal, env_mask=None) -> None:
        """Start interpolating the selected envs from their current value toward ``goal``."""
        mask = _as_mask(env_mask, self.num_envs)
        rows = _rows_for(goal, mask, self.dim)
        self._start[mask] = self._current[mask]
        self._goal[mask] = rows
        self._steps[mask] = 0

    def step(self) -> np.ndarray:
        """Advance all envs by ``dt``; return the interpolated command (N, D)."""
        self._steps = np.minimum(self._steps + 1, self._finished_steps())
        self._current = self._evaluate()
        return self._current.copy()

    def reset(self, value, env_mask=None) -> None:
        """Put the selected envs at ``value`` with no interpolation pending."""
        mask = _as_mask(env_mask, self.num_envs)
        rows = _rows_for(value, mask, self.dim)
        self._start[mask] = rows
        self._goal[mask] = rows
        self._current[mask] = rows
        self._steps[mask] = self._finished_steps()


# --------------------------------------------------------------------------
# Stochastic delayed release
# --------------------------------------------------------------------------


class DelayedRelease:
    """Per-field stochastic withholding of command increments (ULC paper).

    Each :meth:`step` samples ``d ~ Bernoulli(p)`` for every env and field and
    applies :func:`delayed_release_step`.  ``p = 0`` never withholds (identity);
    ``p = 1`` would withhold forever, so it is rejected.  With ``enabled``
    False nothing is withheld and no random numbers are drawn; increments
    still pending from before the switch are released on the first disabled
    step, so no part of the command is ever dropped.
    """

    def __init__(self, num_envs: int, dim: int, p: float = 0.5, rng: np.random.Generator | None = None, enabled: bool = True):
        _check_sizes(num_envs, dim)
        if not 0.0 <= p < 1.0:
            raise ValueError(f"delay probability p must be in [0, 1); got {p} (p = 1 never releases)")
        self.num_envs = int(num_envs)
        self.dim = int(dim)
        self.p = float(p)
        self.rng = rng if rng is not None else np.random.default_rng()
        self.enabled = bool(enabled)
        self._accumulated = np.zeros((self.num_envs, self.dim))
        self.last_d = np.zeros((self.num_envs, self.dim), dtype=bool)

    @property
    def accumulated(self) -> np.ndarray:
        """The withheld increment A, shape (N, D) (a copy)."""
        return self._accumulated.copy()

    def sample(self) -> np.ndarray:
        """Draw d ~ Bernoulli(p) for every env and field, shape (N, D), bool."""
        return self.rng.random((self.num_envs, self.dim)) < self.p

    def step(self, delta, d=None) -> np.ndarray:
        """Return the effective increment for this step's raw increment ``delta`` (N, D).

        ``d`` (0/1 per element) overrides the random draw, for tests and replay.
        """
        delta = np.asarray(delta, dtype=np.float64)
        if delta.shape != (self.num_envs, self.dim):
            raise ValueError(f"delta must have shape ({self.num_envs}, {self.dim}); got {delta.shape}")
        if d is None:
            d = self.sample() if self.enabled else np.zeros((self.num_envs, self.dim), dtype=bool)
        d = np.broadcast_to(np.asarray(d), delta.shape)
        effective, self._accumulated = delayed_release_step(delta, self._accumulated, d)
        self.last_d = d.astype(bool)
        return effective

    def reset(self, env_mask=None) -> None:
        """Discard whatever the selected envs have withheld."""
        mask = _as_mask(env_mask, self.num_envs)
        self._accumulated[mask] = 0.0


# --------------------------------------------------------------------------
# Combined processor
# --------------------------------------------------------------------------


class CommandProcessor:
    """Quintic interpolation followed by (optional) stochastic delayed release.

    ``intended`` is the undelayed interpolated command: what the operator (or
    sampler) meant, and what evaluation measures tracking errors against.
    ``effective`` is what the policy is fed: the intended command with the
    delayed-release lag applied (equal to ``intended`` when the delay is off).

    The effective command is kept as ``intended - A``.  By conservation this
    equals the start value plus the sum of released increments, but it cannot
    drift from ``intended`` through floating-point accumulation, and it equals
    the goal exactly once the goal is reached and ``A`` has been released.
    """

    def __init__(
        self,
        num_envs: int,
        dim: int,
        interval: float = 1.0,
        dt: float = CONTROL_DT,
        delay_p: float = 0.5,
        rng: np.random.Generator | None = None,
        delay_enabled: bool = True,
        initial=None,
    ):
        self.interpolator = QuinticInterpolator(num_envs, dim, interval=interval, dt=dt, initial=initial)
        self.delay = DelayedRelease(num_envs, dim, p=delay_p, rng=rng, enabled=delay_enabled)
        self.num_envs = self.interpolator.num_envs
        self.dim = self.interpolator.dim
        self._intended = self.interpolator.current
        self._effective = self._intended.copy()

    @property
    def delay_enabled(self) -> bool:
        return self.delay.enabled

    @delay_enabled.setter
    def delay_enabled(self, value: bool) -> None:
        self.delay.enabled = bool(value)

    @property
    def intended(self) -> np.ndarray:
        """Undelayed interpolated command (N, D) (a copy)."""
        return self._intended.copy()

    @property
    def effective(self) -> np.ndarray:
        """Command the policy sees (N, D) (a copy)."""
        return self._effective.copy()

    def set_goal(self, goal, env_mask=None) -> None:
        """New goal for the selected envs; withheld increments stay pending."""
        self.interpolator.set_goal(goal, env_mask)

    def step(self) -> tuple[np.ndarray, np.ndarray]:
        """Advance one control step; return ``(intended, effective)``, each (N, D)."""
        previous = self._intended
        self._intended = self.interpolator.step()
        self.delay.step(self._intended - previous)
        self._effective = self._intended - self.delay._accumulated
        return self._intended.copy(), self._effective.copy()

    def reset(self, value, env_mask=None) -> None:
        """Put the selected envs at ``value``: no interpolation, nothing withheld."""
        mask = _as_mask(env_mask, self.num_envs)
        self.interpolator.reset(value, mask)
        self.delay.reset(mask)
        current = self.interpolator.current
        self._intended[mask] = current[mask]
        self._effective[mask] = current[mask]


# --------------------------------------------------------------------------
# Live-teleop rate limiter
# --------------------------------------------------------------------------


class RateLimiter:
    """Moves a command toward its target by at most ``max_rate * dt`` per field per step.

    The live controller streams operator input at the control rate; a jump in
    that input (a slider flick, a VR tracking glitch) would otherwise reach the
    policy as a step it was never trained on.  The state may be ``(D,)`` or
    ``(N, D)``; its shape is set by ``initial`` / :meth:`reset`.  Without an
    ``initial`` the limiter starts at the ULC standing command (when
    ``D == commands.DIM``) or zeros, never at the first target, so even the
    first input is ramped.
    """

    def __init__(self, max_rate=None, dt: float = CONTROL_DT, initial=None):
        max_rate = commands.MAX_RATE if max_rate is None else max_rate
        max_rate = np.array(max_rate, dtype=np.float64).reshape(-1)
        if np.any(np.isnan(max_rate)) or np.any(max_rate < 0.0):
            raise ValueError("max_rate must be non-negative (inf means unlimited)")
        if not dt > 0.0:
            raise ValueError(f"dt must be positive; got {dt}")
        self.max_rate = max_rate
        self.dt = float(dt)
        self.dim = max_rate.shape[0]
        if initial is None:
            initial = commands.DEFAULT if self.dim == commands.DIM else np.zeros(self.dim)
        self.reset(initial)

    @property
    def max_step(self) -> np.ndarray:
        """Largest change per field per step, shape (D,)."""
        return self.max_rate * self.dt

    @property
    def value(self) -> np.ndarray:
        return self._value.copy()

    def reset(self, value) -> None:
        """Jump straight to ``value`` (shape (D,) or (N, D)), e.g. the robot's measured state."""
        value = np.array(value, dtype=np.float64)
        if value.ndim not in (1, 2) or value.shape[-1] != self.dim:
            raise ValueError(f"value must have shape ({self.dim},) or (N, {self.dim}); got {value.shape}")
        self._value = value

    def step(self, target) -> np.ndarray:
        """Move toward ``target`` (broadcast to the state's shape) by at most ``max_step``."""
        target = np.broadcast_to(np.asarray(target, dtype=np.float64), self._value.shape)
        if not np.all(np.isfinite(target)):
            raise ValueError("rate limiter target must be finite (validate commands first)")
        limit = self.max_step
        diff = target - self._value
        within = np.abs(diff) <= limit
        # Land on the target exactly when it is in reach; otherwise take a full step.
        self._value = np.where(within, target, self._value + np.sign(diff) * limit)
        return self._value.copy()


def ramp_within(limiter: RateLimiter, target, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The operator side's last step before a command goes out: ``target`` clamped into a controller's
    range (``commands.range_bounds``), ramped by ``limiter``, and kept inside the command space.  The
    console's operator and the scripted tasks both send through it, so a task records only commands
    an operator could send."""
    return np.clip(limiter.step(np.clip(target, lower, upper)), commands.LOWER, commands.UPPER)

