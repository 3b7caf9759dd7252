"""How far a checkpoint's actor is from left-right mirror symmetry, joint group by joint group.

    python benchmarks/mirror_gap.py training_runs/ulc_cpu_v2/checkpoint.pt

The actor drives the training env (its own sampled commands, loads and
noise); in each visited state it is also asked in the mirrored state
(``training/symmetry.py``).  A mirror-symmetric actor answers there with the
mirror of its action, so the printed gap, the RMS of
``actor(mirror(obs)) - mirror(actor(obs))`` in action units, is 0; it is set
beside the RMS action itself.  What ``train --symmetry mirror-loss`` drives
down.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ulc_teleop.controller.training import symmetry as S
from ulc_teleop.controller.training.trainer import Trainer, probe_trainer
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS, WAIST_JOINTS

SETTLE_STEPS, MEASURED_STEPS = 50, 250


def mirror_gap(trainer: Trainer) -> tuple[np.ndarray, np.ndarray]:
    """Per joint: RMS gap and RMS action over the rollout, action units."""
    env, obs = trainer.env, trainer.env.get_observations()
    gaps, actions = [], []
    with torch.no_grad():
        for step in range(SETTLE_STEPS + MEASURED_STEPS):
            action = trainer.actor(obs)
            if step >= SETTLE_STEPS:
                gaps.append(S.mirror_gap(trainer.actor, obs).numpy())
                actions.append((action**2).mean(0).numpy())
            obs, *_ = env.step(action)
    return np.sqrt(np.mean(gaps, axis=0)), np.sqrt(np.mean(actions, axis=0))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--envs", type=int, default=32)
    args = parser.parse_args()
    with probe_trainer(args.checkpoint, args.envs) as trainer:
        gap, action = mirror_gap(trainer)
    legs = [i for i in range(G1_JOINTS.count) if i not in set(ARM_JOINTS) | set(WAIST_JOINTS)]
    print(f"{args.checkpoint}: {trainer.state.env_steps / 1e6:.1f} M steps; RMS over {MEASURED_STEPS} steps of {args.envs} envs, action units")
    print(f"{'joints':8s} {'gap':>6s} {'action':>7s}")
    for name, joints in (("legs", legs), ("waist", list(WAIST_JOINTS)), ("arms", list(ARM_JOINTS)), ("all", list(range(G1_JOINTS.count)))):
        print(f"{name:8s} {np.sqrt(np.mean(gap[joints] ** 2)):6.3f} {np.sqrt(np.mean(action[joints] ** 2)):7.3f}")


if __name__ == "__main__":
    main()
