"""Start the training env in deep bows and print how much of each bow an exported policy keeps.

    python benchmarks/bow_starts.py --policy PATH [--envs 32] [--alpha3 0.8]

Every env starts in the balanced bow of its goal (``EventsCfg.bow_start_fraction``
= 1: the torso twisted and pitched past the waist's reach, standing still, arms down) and
holds that goal for 2 s in the cpu task's training env, domain randomisation on.
Printed per env, by goal (torso yaw and pitch): the torso pitch over the second second and whether it
fell; then the fall rate and the mean error of those that did not.  A policy that
holds the bow keeps its goal; one that stands up drifts to what it reaches from
standing (``hold_commands.py``).
"""

from __future__ import annotations

import argparse

import numpy as np
import onnxruntime as ort
import torch

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import CONTROL_DT
from ulc_teleop.controller.training.config import task_cfg
from ulc_teleop.controller.training.env import UlcEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="exported ULC policy (.onnx)")
    parser.add_argument("--envs", type=int, default=32)
    parser.add_argument("--alpha3", type=float, default=0.8, help="curriculum α3: the deepest bow goal it allows")
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()

    cfg = task_cfg("cpu", num_envs=args.envs)
    cfg.events.bow_start_fraction = 1.0
    env = UlcEnv(cfg, seed=args.seed, nthread=2)
    env.curriculum.alpha2, env.curriculum.alpha3 = cfg.curriculum.alpha2_cap, args.alpha3
    env._reset_envs(np.arange(args.envs))
    env._steps_to_resample[:] = np.iinfo(np.int64).max // 2  # the bow stays the goal
    goal = env.commands.effective[:, C.index("torso_pitch")].copy()
    yaw = env.commands.effective[:, C.index("torso_yaw")].copy()
    session = ort.InferenceSession(args.policy)
    name = session.get_inputs()[0].name
    fell = np.zeros(args.envs, dtype=bool)
    pitch = []
    for step in range(int(round(2.0 / CONTROL_DT))):
        action = session.run(None, {name: env.history.reshape(args.envs, -1).astype(np.float32)})[0]
        _, _, done, _ = env.step(torch.as_tensor(action))
        fell |= done.numpy()
        if step * CONTROL_DT >= 1.0:
            pitch.append(env._measure()["torso"][:, 2])
    env.close()
    reached = np.mean(pitch, axis=0)
    for i in np.argsort(goal):
        print(f"goal yaw {yaw[i]:+.2f} pitch {goal[i]:.2f} rad  torso pitch {reached[i]:.2f}  {'fell' if fell[i] else ''}")
    standing = ~fell
    print(f"falls {fell.mean():.1%}  mean |error| {np.abs(reached - goal)[standing].mean():.3f} rad over {standing.sum()} envs")


if __name__ == "__main__":
    main()
