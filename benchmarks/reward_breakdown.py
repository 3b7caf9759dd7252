"""Reward per second, term by term: a checkpoint's actor against holosoma's actions, one held command.

    python benchmarks/reward_breakdown.py training_runs/ulc_cpu_v2/checkpoint.pt --vx 0.5
    python benchmarks/reward_breakdown.py training_runs/ulc_cpu_v2/checkpoint.pt --vx 0 --wz 1.0

Half of the training env's envs run the checkpoint's deterministic actor, the
other half the published holosoma locomotion policy (through the ULC action
space, as the kickstart sees it), all under the same held command with no
wrist load.  Printed: the forward and sideways velocity and the yaw rate each half reaches and each reward
term's rate over the last 8 s.  If the teacher's walking out-earns the policy's
standing, the policy sits in a local optimum, not in what the reward asks for.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.training.kickstart import HolosomaTargets
from ulc_teleop.controller.training.trainer import Trainer

SECONDS, SETTLE_SECONDS, DT = 10.0, 2.0, 0.02


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--vx", type=float, default=0.5)
    parser.add_argument("--vy", type=float, default=0.0, help="sideways velocity command, m/s")
    parser.add_argument("--wz", type=float, default=0.0, help="yaw rate command, rad/s")
    parser.add_argument("--envs", type=int, default=16, help="half run the actor, half holosoma")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as run_dir:
        shutil.copy(args.checkpoint, Path(run_dir) / "checkpoint.pt")
        trainer = Trainer(Path(run_dir), "cpu", num_envs=args.envs, nthread=2)
        trainer.load()
        breakdown(trainer, args.vx, args.vy, args.wz)


def breakdown(trainer: Trainer, vx: float, vy: float = 0.0, wz: float = 0.0) -> None:
    env, n = trainer.env, trainer.env.num_envs
    half = n // 2
    env.cfg.events.heavy_load_fraction = 0.0
    env.cfg.events.wrist_mass = (0.0, 0.0)
    goals = np.tile(C.DEFAULT, (n, 1))
    goals[:, C.index("vx")] = vx
    goals[:, C.index("vy")] = vy
    goals[:, C.index("wz")] = wz

    def hold(env_ids: np.ndarray) -> None:  # the env resamples goals on reset; this probe holds one
        env.commands.set_goal(goals[env_ids], env_ids)
        env._steps_to_resample[:] = np.iinfo(np.int64).max // 2

    env._reset_envs(np.arange(n))
    hold(np.arange(n))
    teacher = HolosomaTargets(env)
    obs = env.get_observations()
    rates: dict[str, list[np.ndarray]] = {}
    velocity, lateral, yaw_rate, falls = [], [], [], np.zeros(n)
    with torch.no_grad():
        for step in range(int(SECONDS / DT)):
            actions = trainer.actor(obs).clone()
            actions[half:] = torch.as_tensor(teacher()[half:], dtype=torch.float32)
            before = {name: sums.copy() for name, sums in env.episode_sums.items()}
            obs, _, done, _ = env.step(actions)
            done = done.numpy()
            falls += done
            if done.any():
                hold(np.flatnonzero(done))
            if step * DT >= SETTLE_SECONDS:
                measured = env._measure()
                velocity.append(measured["v_heading"][:, 0].copy())
                lateral.append(measured["v_heading"][:, 1].copy())
                yaw_rate.append(measured["gyro"][:, 2].copy())
                for name, sums in env.episode_sums.items():
                    rate = (sums - before.get(name, 0.0)) / DT
                    rate[done] = np.nan  # a reset zeroes the sums
                    rates.setdefault(name, []).append(rate)
    v, u, w = np.mean(velocity, axis=0), np.mean(lateral, axis=0), np.mean(yaw_rate, axis=0)
    print(f"vx {vx:+.2f}, vy {vy:+.2f}, wz {wz:+.2f} held: forward velocity actor {v[:half].mean():+.3f} m/s, "
          f"holosoma {v[half:].mean():+.3f}; sideways actor {u[:half].mean():+.3f}, holosoma {u[half:].mean():+.3f}; "
          f"yaw rate actor {w[:half].mean():+.3f} rad/s, holosoma {w[half:].mean():+.3f}; "
          f"falls {int(falls[:half].sum())} / {int(falls[half:].sum())}")
    print(f"{'term (reward/s)':30s} {'actor':>8s} {'holosoma':>9s} {'diff':>7s}")
    totals = np.zeros(2)
    for name, series in rates.items():
        series = np.asarray(series)
        pair = np.array([np.nanmean(series[:, :half]), np.nanmean(series[:, half:])])
        totals += pair
        print(f"{name:30s} {pair[0]:8.3f} {pair[1]:9.3f} {pair[1] - pair[0]:+7.3f}")
    print(f"{'total':30s} {totals[0]:8.3f} {totals[1]:9.3f} {totals[1] - totals[0]:+7.3f}")


if __name__ == "__main__":
    main()
