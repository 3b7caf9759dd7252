"""Where the evaluation's E_y, E_p and E_r come from: which torso goals, and how much is the curriculum's cap.

    python benchmarks/torso_breakdown.py --controller ulc [--policy PATH] [--seeds 4]

Runs the quick evaluation's ``whole`` scenario (its goals, seeds 0, 1, …) and
sorts every upright step's torso errors by the intended goal:

* E_y by |yaw|, E_r by |roll|, E_p by pitch (the waist pitches ±0.52 rad; a
  deeper bend must come from the hips), and E_p / E_r on deep bends with the
  torso twisted or not (twisted, a hip pitch tilts the torso sideways), and
  squatting or not (E_p, E_r are measured in the pelvis heading frame, so a
  squat's forward pelvis tilt is the waist's to undo).
* ``cap``: what a robot that tracks perfectly the command the runtime gives the
  policy (``shape_command``: clamped into the ranges it was trained on, the
  torso pitch raised to the squat's floor) would score on the same steps.  The
  rest of each error is tracking.
* ``share``: the bin's share of the upright steps.
* ``pelvis`` / ``waist``: the mean pelvis pitch (roll, on E_r rows) in its
  heading frame, and the mean waist pitch (roll) joint angle; on E_r rows
  both are signed towards the side the goal rolls to.  With the torso
  untwisted, torso pitch ≈ pelvis pitch + waist pitch, so a pelvis held forward
  leaves a backward lean to a waist that stops at its limit.
"""

from __future__ import annotations

import argparse
import functools

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.frames import torso_yaw_roll_pitch
from ulc_teleop.evaluation.harness import PROFILES, SCENARIOS, VectorEnv, run_seed
from ulc_teleop.evaluation.metrics import Measurement, step_errors
from ulc_teleop.robots.g1.joints import WAIST_JOINTS
from ulc_teleop.sim_runner import make_controller

YAW, ROLL, PITCH = (C.index(f) for f in ("torso_yaw", "torso_roll", "torso_pitch"))
WAIST_PITCH_LIMIT = 0.52  # rad: beyond it the bend is the hips' (G1 waist pitch range)
TWISTED = 0.8  # rad of |yaw| that counts as twisted
SQUAT_HEIGHT = 0.55  # m of commanded pelvis height below which the goal counts as a squat (the pelvis tips forward)


def perfect_on_shaped(intended: np.ndarray, shape_command) -> Measurement:
    """Robots that reach exactly the command the runtime gives the policy, ``shape_command(intended)``."""
    reached = shape_command(intended)
    n = len(intended)
    return Measurement(velocity_xy=reached[:, 0:2], yaw_rate=reached[:, 2], height=reached[:, C.HEIGHT],
                       torso=reached[:, [YAW, ROLL, PITCH]], arms=reached[:, C.ARMS], tilt=np.zeros(n))


class Recorder:
    """Collects, for the upright envs of ``env``, per-step torso errors, the capped tracker's,
    the goals, and the pelvis and waist angles (yaw, roll, pitch columns)."""

    def __init__(self, env: VectorEnv, shape_command):
        self.env, self.shape_command = env, shape_command
        self.goals, self.errors, self.capped, self.pelvis, self.waist = [], [], [], [], []

    def __call__(self, intended, measurement, upright) -> None:
        achieved = step_errors(measurement, intended)
        capped = step_errors(perfect_on_shaped(intended, self.shape_command), intended)
        pelvis = np.array([robot.data.qpos[3:7] for robot in self.env.robots])
        self.goals.append(intended[upright])
        self.errors.append(np.column_stack([achieved[m][upright] for m in ("E_y", "E_p", "E_r")]))
        self.capped.append(np.column_stack([capped[m][upright] for m in ("E_y", "E_p", "E_r")]))
        self.pelvis.append(torso_yaw_roll_pitch(pelvis, pelvis)[upright])  # its own roll and pitch in its heading frame
        self.waist.append(np.array([loop.state.q[list(WAIST_JOINTS)] for loop in self.env.loops])[upright])

    def arrays(self):
        return tuple(np.concatenate(x) for x in (self.goals, self.errors, self.capped, self.pelvis, self.waist))


def bins(goals: np.ndarray, cap_high: np.ndarray):
    """(metric column, label, mask) rows of the breakdown."""
    yaw, roll, pitch = np.abs(goals[:, YAW]), np.abs(goals[:, ROLL]), goals[:, PITCH]
    yaw_cap, roll_cap, pitch_cap = cap_high[YAW], cap_high[ROLL], cap_high[PITCH]
    deep = pitch > WAIST_PITCH_LIMIT
    squat = goals[:, C.HEIGHT] < SQUAT_HEIGHT
    return [
        (0, "all", np.ones(len(goals), dtype=bool)),
        (0, "|yaw| < 0.5", yaw < 0.5),
        (0, "|yaw| 0.5-1.5", (yaw >= 0.5) & (yaw < 1.5)),
        (0, f"|yaw| 1.5-{yaw_cap:.2f}", (yaw >= 1.5) & (yaw <= yaw_cap)),
        (0, f"|yaw| > {yaw_cap:.2f} (cap)", yaw > yaw_cap),
        (1, "all", np.ones(len(goals), dtype=bool)),
        (1, "pitch < 0", pitch < 0),
        (1, f"pitch 0-{WAIST_PITCH_LIMIT}", (pitch >= 0) & ~deep),
        (1, f"pitch {WAIST_PITCH_LIMIT}-{pitch_cap:.2f}", deep & (pitch <= pitch_cap)),
        (1, f"pitch > {pitch_cap:.2f} (cap)", pitch > pitch_cap),
        (1, f"deep, |yaw| < {TWISTED}", deep & (yaw < TWISTED)),
        (1, f"deep, |yaw| >= {TWISTED}", deep & (yaw >= TWISTED)),
        (1, f"pitch < 0, height < {SQUAT_HEIGHT}", (pitch < 0) & squat),
        (1, f"pitch < 0, height >= {SQUAT_HEIGHT}", (pitch < 0) & ~squat),
        (1, f"pitch 0-{WAIST_PITCH_LIMIT}, h < {SQUAT_HEIGHT}", (pitch >= 0) & ~deep & squat),
        (1, f"pitch 0-{WAIST_PITCH_LIMIT}, h >= {SQUAT_HEIGHT}", (pitch >= 0) & ~deep & ~squat),
        (2, "all", np.ones(len(goals), dtype=bool)),
        (2, "|roll| < 0.2", roll < 0.2),
        (2, f"|roll| 0.2-{roll_cap:.2f}", (roll >= 0.2) & (roll <= roll_cap)),
        (2, f"|roll| > {roll_cap:.2f} (cap)", roll > roll_cap),
        (2, f"deep, |yaw| < {TWISTED}", deep & (yaw < TWISTED)),
        (2, f"deep, |yaw| >= {TWISTED}", deep & (yaw >= TWISTED)),
        (2, f"height < {SQUAT_HEIGHT}", squat),
        (2, f"height >= {SQUAT_HEIGHT}", ~squat),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", choices=("ulc", "baseline"), default="ulc")
    parser.add_argument("--policy", default=None, help="ULC: an exported ONNX (default: the newest shipped policy)")
    parser.add_argument("--seeds", type=int, default=4)
    args = parser.parse_args()
    profile = PROFILES["quick"]
    env = VectorEnv(functools.partial(make_controller, args.controller, args.policy), profile.envs)
    try:
        controller = env.controllers[0]
        high = getattr(controller, "trained_high", C.UPPER)
        shape_command = getattr(controller, "shape_command", lambda command: np.clip(command, C.LOWER, C.UPPER))
        recorder = Recorder(env, shape_command)
        for seed in range(args.seeds):
            run_seed(env, SCENARIOS["whole"], profile.steps, profile.episode_steps, seed, observe=recorder)
    finally:
        env.close()
    goals, errors, capped, pelvis, waist = recorder.arrays()
    print(f"controller {args.controller}{f' ({args.policy})' if args.policy else ''}, whole scenario, "
          f"{args.seeds} seeds, {len(goals)} upright steps")
    print(f"{'metric':6s} {'goals':24s} {'share':>6s} {'error':>6s} {'cap':>6s} {'rest':>6s} {'pelvis':>7s} {'waist':>6s}")
    for column, label, mask in bins(goals, high):
        if not mask.any():
            continue
        error, cap = errors[mask, column].mean(), capped[mask, column].mean()
        metric = ("E_y", "E_p", "E_r")[column]
        angles = ""
        if column == 1:  # pitch
            angles = f" {pelvis[mask, 2].mean():+7.3f} {waist[mask, 2].mean():+6.3f}"
        elif column == 2:  # roll, towards the side the goal rolls to
            side = np.sign(goals[mask, ROLL])
            angles = f" {(side * pelvis[mask, 1]).mean():+7.3f} {(side * waist[mask, 1]).mean():+6.3f}"
        print(f"{metric:6s} {label:24s} {mask.mean():6.1%} {error:6.3f} {cap:6.3f} {error - cap:6.3f}{angles}")


if __name__ == "__main__":
    main()
