"""Reward per second, term by term: a checkpoint's actor against other actions, one held command.

    python benchmarks/reward_breakdown.py training_runs/ulc_cpu_v2/checkpoint.pt --vx 0.5
    python benchmarks/reward_breakdown.py training_runs/ulc_cpu_v2/checkpoint.pt --vx 0 --wz 1.0
    python benchmarks/reward_breakdown.py training_runs/ulc_cpu_v2/checkpoint.pt --vx 0 --torso 0 0 0.8 \
        --against no-waist-residual

Half of the training env's envs run the checkpoint's deterministic actor, the
other half either the published holosoma locomotion policy (through the ULC
action space, as the kickstart sees it) or the same actor with its waist roll
and pitch actions held at zero (the waist then goes where the torso command and
the torso integrator put it), all under the same held command with no wrist
load.  Printed: the forward and sideways velocity, the yaw rate and the torso
roll and pitch each half reaches, the actor's waist roll and pitch residual,
and each reward term's rate over the last 8 s.  If the other half out-earns
the actor, the policy sits in a local optimum, not in what the reward asks for;
if the actor out-earns a half that tracks better, the reward asks for what the
policy does.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.training.kickstart import HolosomaTargets
from ulc_teleop.controller.training.trainer import Trainer, probe_trainer
from ulc_teleop.robots.g1.joints import WAIST_JOINTS

SECONDS, SETTLE_SECONDS, DT = 10.0, 2.0, 0.02
WAIST_ROLL_PITCH = list(WAIST_JOINTS[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--vx", type=float, default=0.5)
    parser.add_argument("--vy", type=float, default=0.0, help="sideways velocity command, m/s")
    parser.add_argument("--wz", type=float, default=0.0, help="yaw rate command, rad/s")
    parser.add_argument("--torso", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("YAW", "ROLL", "PITCH"),
                        help="torso command, rad")
    parser.add_argument("--against", choices=("holosoma", "no-waist-residual"), default="holosoma",
                        help="what the other half runs")
    parser.add_argument("--envs", type=int, default=16, help="half run the actor, half the other actions")
    args = parser.parse_args()
    with probe_trainer(args.checkpoint, args.envs) as trainer:
        breakdown(trainer, args.vx, args.vy, args.wz, args.torso, args.against)


def breakdown(trainer: Trainer, vx: float, vy: float = 0.0, wz: float = 0.0, torso=(0.0, 0.0, 0.0),
              against: str = "holosoma") -> None:
    env, n = trainer.env, trainer.env.num_envs
    half = n // 2
    env.cfg.events.heavy_load_fraction = 0.0
    env.cfg.events.wrist_mass = (0.0, 0.0)
    goals = np.tile(C.DEFAULT, (n, 1))
    goals[:, C.index("vx")] = vx
    goals[:, C.index("vy")] = vy
    goals[:, C.index("wz")] = wz
    goals[:, C.TORSO] = torso

    def hold(env_ids: np.ndarray) -> None:  # the env resamples goals on reset; this probe holds one
        env.commands.set_goal(goals[env_ids], env_ids)
        env._steps_to_resample[:] = np.iinfo(np.int64).max // 2

    env._reset_envs(np.arange(n))
    hold(np.arange(n))
    teacher = HolosomaTargets(env) if against == "holosoma" else None
    obs = env.get_observations()
    rates: dict[str, list[np.ndarray]] = {}
    velocity, lateral, yaw_rate, torso_reached, residual, falls = [], [], [], [], [], np.zeros(n)
    with torch.no_grad():
        for step in range(int(SECONDS / DT)):
            actions = trainer.actor(obs).clone()
            if teacher is not None:
                actions[half:] = torch.as_tensor(teacher()[half:], dtype=torch.float32)
            else:
                actions[half:, WAIST_ROLL_PITCH] = 0.0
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
                torso_reached.append(measured["torso"][:, 1:].copy())
                residual.append(env.action[:, WAIST_ROLL_PITCH] * env.action_scale[WAIST_ROLL_PITCH])
                for name, sums in env.episode_sums.items():
                    rate = (sums - before.get(name, 0.0)) / DT
                    rate[done] = np.nan  # a reset zeroes the sums
                    rates.setdefault(name, []).append(rate)
    v, u, w = np.mean(velocity, axis=0), np.mean(lateral, axis=0), np.mean(yaw_rate, axis=0)
    roll_pitch, waist_residual = np.mean(torso_reached, axis=0), np.mean(residual, axis=0)[:half].mean(axis=0)
    print(f"vx {vx:+.2f}, vy {vy:+.2f}, wz {wz:+.2f}, torso {torso[0]:+.2f} {torso[1]:+.2f} {torso[2]:+.2f} held "
          f"(actor / {against}): forward velocity {v[:half].mean():+.3f} / {v[half:].mean():+.3f} m/s; "
          f"sideways {u[:half].mean():+.3f} / {u[half:].mean():+.3f}; "
          f"yaw rate {w[:half].mean():+.3f} / {w[half:].mean():+.3f} rad/s; "
          f"torso roll {roll_pitch[:half, 0].mean():+.3f} / {roll_pitch[half:, 0].mean():+.3f}, "
          f"pitch {roll_pitch[:half, 1].mean():+.3f} / {roll_pitch[half:, 1].mean():+.3f} rad; "
          f"falls {int(falls[:half].sum())} / {int(falls[half:].sum())}")
    print(f"actor's waist residual (rad): roll {waist_residual[0]:+.3f}, pitch {waist_residual[1]:+.3f}")
    print(f"{'term (reward/s)':30s} {'actor':>8s} {against:>9s} {'diff':>7s}")
    totals = np.zeros(2)
    for name, series in rates.items():
        series = np.asarray(series)
        pair = np.array([np.nanmean(series[:, :half]), np.nanmean(series[:, half:])])
        totals += pair
        print(f"{name:30s} {pair[0]:8.3f} {pair[1]:9.3f} {pair[1] - pair[0]:+7.3f}")
    print(f"{'total':30s} {totals[0]:8.3f} {totals[1]:9.3f} {totals[1] - totals[0]:+7.3f}")


if __name__ == "__main__":
    main()
