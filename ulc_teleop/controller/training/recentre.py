"""Re-centring the residual arm actions: moving their steady bias out of the actor, keeping what it computes.

The arm integrator (``integral_action.ArmIntegrator``) cancels any steady residual arm
action, so the reward has no gradient against one and the residual's bias
drifts until the integrator runs out of range.  At 162.9 M steps the actor's
mean arm actions reached −2.2 (−0.55 rad) on the right wrist roll and yaw,
whose integrators then sat at their 0.5 rad limit 66 % of the time and could
correct nothing (``benchmarks/arm_residual.py``).

:func:`recentre_arm_actions` subtracts a shift from the actor's arm outputs
and the same shift from the normaliser mean of the arm entries of the
``last_action`` observation, in every history frame, for the actor and for
the critic.  For every state, every hidden activation of both networks is then
what it was: the arm actions come out ``shift`` lower and the networks see
them, normalised, exactly as before.  Only the arm targets move, by
−0.25·shift, which the integrator makes up within about 1/gain seconds where
it had range left, and which is what gives it range back where it had none.
"""

from __future__ import annotations

import numpy as np
import torch

from ulc_teleop.controller.training.normalization import policy_frame_columns
from ulc_teleop.robots.g1.joints import ARM_JOINTS

SETTLE_STEPS = 100  # 2 s: the integrators wind up after the resets


def mean_arm_action(env, actor, steps: int = 500) -> np.ndarray:
    """The deterministic actor's mean arm action (14,) in the env's own rollouts, after they settle."""
    obs = env.get_observations()
    total, count = np.zeros(len(ARM_JOINTS)), 0
    with torch.no_grad():
        for step in range(steps):
            obs, _, _, _ = env.step(actor(obs))
            if step >= SETTLE_STEPS:
                total += env.action[:, ARM_JOINTS].sum(axis=0)
                count += env.num_envs
    return total / max(count, 1)


def recentre_arm_actions(actor: torch.nn.Module, critic: torch.nn.Module, shift: np.ndarray) -> None:
    """Subtract ``shift`` (14,) from the actor's arm actions, keeping both networks' activations for every state."""
    shift = torch.as_tensor(np.asarray(shift, dtype=np.float64))
    if shift.shape != (len(ARM_JOINTS),):
        raise ValueError(f"arm action shift must have {len(ARM_JOINTS)} entries, not {tuple(shift.shape)}")
    with torch.no_grad():
        out = actor.mlp[-1]
        out.bias[torch.as_tensor(ARM_JOINTS)] -= shift.to(out.bias.dtype)
        for model in (actor, critic):
            columns = torch.as_tensor(policy_frame_columns(model.obs_groups, "last_action", ARM_JOINTS))
            if len(columns):
                mean = model.obs_normalizer._mean
                mean[0, columns] -= shift.repeat(len(columns) // len(ARM_JOINTS)).to(mean.dtype)
