"""Is the task's value left-right symmetric?  A checkpoint's critic against fresh returns.

    python benchmarks/critic_mirror.py training_runs/ulc_cpu_v2/checkpoint.pt

The checkpoint's actor drives the training env (its sampled commands, loads,
noise and exploration).  In every visited state the critic is asked for its
value there and in the mirrored state (``training/symmetry.py``), and both
are set against the discounted return that followed (200 steps, then the
critic's mean of the two).  If the value were the same in mirrored states,
averaging the critic over them could only bring it closer to the returns;
it does not (results item 61), because the mirrored states are not ones the
task visits: the gait clock restarts with the left foot (``controller/gait.py``)
and its 1 s period divides the 2 s goal cadence, so the phase is locked to
each goal's age.  The last line measures that lock.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ulc_teleop.controller.base import CONTROL_DT
from ulc_teleop.controller.gait import PHASE_DT
from ulc_teleop.controller.training import symmetry as S
from ulc_teleop.controller.training.trainer import Trainer, probe_trainer, saved_symmetry

GAMMA, HORIZON = 0.99, 200  # PPO's discount; γ^200 = 0.13 of the tail is the critic's


def rollout(trainer: Trainer, steps: int) -> dict[str, np.ndarray]:
    """Per step and env: the critic's values in the state and its mirror, reward, done, gait phase against goal age."""
    env, obs, critic = trainer.env, trainer.env.get_observations(), trainer.runner.alg.critic
    goal_steps = int(round(env.cfg.commands.resample_seconds / CONTROL_DT))
    out = {key: [] for key in ("value", "mirrored_value", "reward", "done", "phase_lag", "walking")}
    with torch.no_grad():
        for _ in range(steps):
            values = critic(S.augment(obs=obs)[0]).reshape(2, -1).numpy()
            out["value"].append(values[0])
            out["mirrored_value"].append(values[1])
            obs, reward, done, _ = env.step(trainer.actor(obs, stochastic_output=True))
            out["reward"].append(reward.numpy())
            out["done"].append(done.numpy())
            age = goal_steps - env._steps_to_resample
            out["phase_lag"].append(env.gait.phase[:, 0] - PHASE_DT * age)
            out["walking"].append(~env.gait.standing)
    return {key: np.array(value) for key, value in out.items()}


def return_errors(run: dict[str, np.ndarray], start: int) -> tuple[np.ndarray, np.ndarray]:
    """Errors of the critic and of its mirror average against the discounted returns of windows without a reset."""
    averaged = 0.5 * (run["value"] + run["mirrored_value"])
    discount = GAMMA ** np.arange(HORIZON)
    plain, mean = [], []
    for t0 in range(start, len(run["reward"]) - HORIZON, 5):
        whole = ~run["done"][t0:t0 + HORIZON].any(axis=0)
        ret = (discount[:, None] * run["reward"][t0:t0 + HORIZON]).sum(axis=0) + GAMMA**HORIZON * averaged[t0 + HORIZON]
        plain.append((run["value"][t0] - ret)[whole])
        mean.append((averaged[t0] - ret)[whole])
    return np.concatenate(plain), np.concatenate(mean)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=700)
    parser.add_argument("--start", type=int, default=300, help="first window's step: past the resets' bow starts")
    args = parser.parse_args()
    torch.manual_seed(0)
    with probe_trainer(args.checkpoint, args.envs, saved_symmetry(args.checkpoint)) as trainer:
        run = rollout(trainer, args.steps)
    plain, averaged = return_errors(run, args.start)
    gap = np.sqrt(np.mean((run["value"] - run["mirrored_value"]) ** 2))
    print(f"{args.checkpoint}: {trainer.state.env_steps / 1e6:.1f} M steps; {args.envs} envs x {args.steps} steps")
    print(f"critic in mirrored states: RMS difference {gap:.3f}, values' spread (std) {run['value'].std():.3f}")
    print(f"against {len(plain)} discounted returns: MSE critic {np.mean(plain**2):.3f}, mirror-averaged {np.mean(averaged**2):.3f}")
    lag = run["phase_lag"][run["walking"]]
    print(f"left foot's gait phase against the goal's age while walking: resultant length "
          f"{abs(np.mean(np.exp(1j * lag))):.3f} (1: locked, 0: independent)")


if __name__ == "__main__":
    main()
