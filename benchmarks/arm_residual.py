"""The residual arm actions of a checkpoint, joint by joint, and how often the arm integrator saturates.

    python benchmarks/arm_residual.py training_runs/ulc_cpu_v2/checkpoint.pt [--no-load]

The checkpoint's deterministic actor runs in the training env under the
training's own command sampling and wrist loads (``--no-load``: none) for 10 s
on 64 envs; the last 8 s are measured.  Printed: the arm kernel, the RMS arm
error against the intended command, and per joint the mean and spread of the
arm action, the residual it adds (×0.25 rad) and the share of steps on which
the integrator's offset sits at its limit, where it can correct nothing.  A
residual with a large steady mean is the integrator's to cancel: the reward
has no gradient against it until the integrator runs out of range.

Then where the arm error is: the kernel by the wrist loads (both wrists
together) and by the time since the arm goal last changed (a perfect
follower of the interpolated command scores about 1.0 from 0.5 s on), and
per joint the RMS error from 1.5 s after a change.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import CONTROL_DT
from ulc_teleop.controller.integral_action import ARM_INTEGRAL_LIMIT
from ulc_teleop.controller.training.recentre import SETTLE_STEPS
from ulc_teleop.controller.training.trainer import probe_trainer
from ulc_teleop.controller.ulc_policy import ACTION_SCALE
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS

SECONDS, ENVS = 10.0, 64


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--no-load", action="store_true", help="no wrist loads")
    args = parser.parse_args()
    with probe_trainer(args.checkpoint, ENVS) as trainer:
        env = trainer.env
        if args.no_load:
            env.cfg.events.heavy_load_fraction = 0.0
            env.cfg.events.wrist_mass = (0.0, 0.0)
        env._reset_envs(np.arange(env.num_envs))
        obs = env.get_observations()
        kernel, error, actions, saturated, load, since = [], [], [], [], [], []
        previous_goal, seconds_since_change = env.commands.intended[:, C.ARMS].copy(), np.zeros(env.num_envs)
        with torch.no_grad():
            for step in range(int(SECONDS / CONTROL_DT)):
                obs, _, _, _ = env.step(trainer.actor(obs))
                goal = env.commands.intended[:, C.ARMS]
                seconds_since_change = np.where(np.any(goal != previous_goal, axis=-1), 0.0, seconds_since_change + CONTROL_DT)
                previous_goal = goal.copy()
                if step < SETTLE_STEPS:  # the same settling the re-centring measures after
                    continue
                arms = env._joint_pos()[:, ARM_JOINTS]
                intended = C.commanded_joint_angles(env.commands.intended, ARM_JOINTS)
                kernel.append(env.last_kernels["upper"])
                error.append(arms - intended)
                actions.append(env.action[:, ARM_JOINTS].copy())
                saturated.append(np.abs(env.arm_integrator.offset) >= ARM_INTEGRAL_LIMIT - 1e-6)
                load.append(env.payload.sum(axis=-1))
                since.append(seconds_since_change)
    kernel, error, load, since = map(np.asarray, (kernel, error, load, since))
    actions = np.asarray(actions)
    mean, spread = actions.mean(axis=(0, 1)), actions.std(axis=(0, 1))
    share = np.asarray(saturated).mean(axis=(0, 1))
    print(f"{args.checkpoint} at alpha3 {env.curriculum.alpha3:.2f}{', no wrist loads' if args.no_load else ''}: "
          f"arm kernel {np.mean(kernel):.3f}, RMS arm error {np.sqrt(np.mean(error ** 2, axis=-1)).mean():.3f} rad, "
          f"|residual| {np.linalg.norm(ACTION_SCALE * actions, axis=-1).mean():.2f} rad over the 14 joints")
    for label, rows in [("both wrists < 1 kg", load < 1.0), ("1-3 kg", (load >= 1.0) & (load <= 3.0)), ("> 3 kg", load > 3.0)]:
        print(f"  {label:18s} {rows.mean():4.0%} of steps: arm kernel {kernel[rows].mean():.3f}")
    for start, end in [(0.0, 0.5), (0.5, 1.5), (1.5, 3.0), (3.0, np.inf)]:
        rows = (since >= start) & (since < end)
        print(f"  {start:.1f}-{end:.1f} s since the arm goal changed, {rows.mean():4.0%} of steps: arm kernel {kernel[rows].mean():.3f}")
    settled_rms = np.sqrt(np.mean(error[since >= 1.5] ** 2, axis=0))
    print(f"{'joint':28s} {'action':>7s} {'spread':>7s} {'residual':>9s} {'saturated':>10s} {'RMS error from 1.5 s':>21s}")
    for joint, m, s, sat, rms in zip(ARM_JOINTS, mean, spread, share, settled_rms, strict=True):
        print(f"{G1_JOINTS.names[joint]:28s} {m:+7.2f} {s:7.2f} {ACTION_SCALE * m:+9.2f} {sat:10.2f} {rms:21.3f}")


if __name__ == "__main__":
    main()
