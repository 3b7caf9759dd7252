"""Where the evaluation's E_v and E_ω come from: which other commands spoil walking and turning, and how much.

    python benchmarks/velocity_breakdown.py --controller ulc [--policy PATH]

Part 1 runs the quick evaluation's whole-space goals (a new goal every 2 s,
quintic-interpolated over 1 s, 4 envs × 1000 steps) five ways: velocity goals
with every other field at its default, then with the height, the torso or the
arm goals added, then all of them (the ``whole`` scenario).  Beside each E_v
and E_ω: what a robot standing still scores under the same goals.

Beside them, E_v and E_ω by the goal's age (0–0.5, 0.5–1, 1–1.5 and 1.5–2 s
after it was set): the first second is its quintic ramp, so a policy that lags
the ramp scores worst in the second half-second and recovers after it.

Part 2 settles at one height for 2 s, then holds a random velocity goal for 3 s
(the last 2 s measured), six goals per height: E_v against height, and the
share of it that is a steady bias rather than the gait's own sway.
"""

from __future__ import annotations

import argparse
import functools

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.processing import CommandProcessor
from ulc_teleop.evaluation.harness import CONTROL_DT, INTERPOLATION_SECONDS, RESAMPLE_SECONDS, CommandSampler, VectorEnv
from ulc_teleop.evaluation.metrics import fallen, standing_still, step_errors
from ulc_teleop.sim_runner import make_controller

ENVS, STEPS = 4, 1000
HEIGHTS = (0.75, 0.65, 0.55, 0.45, 0.35)
GOALS_PER_HEIGHT = 6
ADDED_FIELDS = {"velocity only": (), "+ height": (C.HEIGHT,), "+ torso": tuple(range(C.DIM))[C.TORSO],
                "+ arms": tuple(range(C.DIM))[C.ARMS], "whole": tuple(range(C.HEIGHT, C.DIM))}


def goals_with(sampler: CommandSampler, fields: tuple[int, ...]):
    """Whole-space goals with every field but the velocity ones and ``fields`` at its default."""
    kept = np.zeros(C.DIM, dtype=bool)
    kept[C.VELOCITY] = True
    kept[list(fields)] = True

    def sample(n: int) -> np.ndarray:
        goals = sampler.sample(n)
        goals[:, ~kept] = C.DEFAULT[~kept]
        return goals
    return sample


PLANAR_METRICS = ("E_v", "E_w")
AGE_BINS = 4  # quarters of a goal's 2 s: the ramp's two halves, then the two halves of the hold


def planar_errors(env: VectorEnv, sample, seed: int) -> tuple[dict[str, tuple[float, float]], dict[str, list[float]]]:
    """E_v and E_ω over the evaluation's goal schedule, without the delay.

    Returns each with a standing robot's, and each by the goal's age (``AGE_BINS`` bins).
    """
    processor = CommandProcessor(env.num_envs, C.DIM, interval=INTERPOLATION_SECONDS, dt=CONTROL_DT,
                                 rng=np.random.default_rng(seed), delay_enabled=False)
    every = int(round(RESAMPLE_SECONDS / CONTROL_DT))
    still_pose = standing_still(env.num_envs)
    errors = {m: [[] for _ in range(AGE_BINS)] for m in PLANAR_METRICS}
    still = {m: [] for m in PLANAR_METRICS}
    env.reset()
    for step in range(STEPS):
        if step % every == 0:
            processor.set_goal(sample(env.num_envs), np.ones(env.num_envs, dtype=bool))
        intended, effective = processor.step()
        measurement = env.step(effective)
        upright = ~fallen(measurement)
        achieved, standing = step_errors(measurement, intended), step_errors(still_pose, intended)
        age = (step % every) * AGE_BINS // every
        for m in PLANAR_METRICS:
            errors[m][age].append(achieved[m][upright])
            still[m].append(standing[m][upright])
        if not upright.all():
            env.reset(~upright)
            processor.reset(C.DEFAULT, ~upright)
    by_age = {m: [np.concatenate(b) for b in errors[m]] for m in PLANAR_METRICS}
    overall = {m: (float(np.concatenate(by_age[m]).mean()), float(np.concatenate(still[m]).mean())) for m in PLANAR_METRICS}
    return overall, {m: [float(b.mean()) for b in by_age[m]] for m in PLANAR_METRICS}


def held_at_height(env: VectorEnv, height: float, rng: np.random.Generator) -> tuple[float, float, float]:
    """(E_v, standing E_v, steady bias) for velocity goals held at one commanded height."""
    settle, hold, measured_from = (int(round(s / CONTROL_DT)) for s in (2.0, 3.0, 1.0))
    errors, still, bias = [], [], []
    env.reset()
    for _ in range(GOALS_PER_HEIGHT):
        command = np.tile(C.DEFAULT, (env.num_envs, 1))
        command[:, C.HEIGHT] = height
        for _ in range(settle):
            env.step(command)
        goal = np.column_stack([rng.uniform(C.LOWER[0], C.UPPER[0], env.num_envs), rng.uniform(C.LOWER[1], C.UPPER[1], env.num_envs)])
        command[:, 0:2] = goal
        velocities = [env.step(command).velocity_xy for _ in range(hold)][measured_from:]
        velocities = np.array(velocities)
        errors.append(np.linalg.norm(velocities - goal, axis=-1).mean())
        still.append(np.linalg.norm(goal, axis=-1).mean())
        bias.append(np.linalg.norm(velocities.mean(axis=0) - goal, axis=-1).mean())
        down = fallen(env.measure())
        if down.any():
            env.reset(down)
    return float(np.mean(errors)), float(np.mean(still)), float(np.mean(bias))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", choices=("ulc", "baseline"), default="ulc")
    parser.add_argument("--policy", default=None, help="ULC: an exported ONNX (default: the newest shipped policy)")
    args = parser.parse_args()
    env = VectorEnv(functools.partial(make_controller, args.controller, args.policy), ENVS)
    try:
        sampler = CommandSampler(env.controllers[0], "whole", np.random.default_rng(0))
        print(f"controller {args.controller}{f' ({args.policy})' if args.policy else ''}")
        ages = "/".join(f"{RESAMPLE_SECONDS * (i + 1) / AGE_BINS:g}" for i in range(AGE_BINS))
        print(f"{'goals':14s} {'E_v':>6s} {'still':>6s} {'E_w':>6s} {'still':>6s}   E_v, E_w by goal age (to {ages} s)")
        for name, fields in ADDED_FIELDS.items():
            errors, by_age = planar_errors(env, goals_with(sampler, fields), seed=1)
            print(f"{name:14s} " + " ".join(f"{error:6.3f} {still:6.3f}" for error, still in errors.values())
                  + "   " + "   ".join(" ".join(f"{e:.3f}" for e in by_age[m]) for m in PLANAR_METRICS))
        print(f"\n{'height (m)':14s} {'E_v':>6s} {'still':>6s} {'bias':>6s}")
        rng = np.random.default_rng(2)
        for height in HEIGHTS:
            error, still, bias = held_at_height(env, height, rng)
            print(f"{height:<14.2f} {error:6.3f} {still:6.3f} {bias:6.3f}")
    finally:
        env.close()


if __name__ == "__main__":
    main()
