"""The best E_y, E_p and E_r any controller could score on the evaluation's whole-space torso goals.

    python benchmarks/torso_reach.py [--samples 2000] [--pelvis-roll 0.15]

The torso command is measured in the pelvis heading frame, and the G1's torso
sits on a 3-DoF waist (yaw, then roll, then pitch about the pelvis's axes)
whose roll and pitch stop at ±0.52 rad.  What the waist cannot reach must come
from tilting the pelvis, and that is bounded too:

* forward pitch at most :data:`metrics.FALL_TILT` (the evaluation counts a
  pelvis tilted further as a fall), pitch and roll together included;
* no less forward pitch than the balanced squat at the commanded height needs
  (``posture.pelvis_pitch``: below ~0.53 m the ankles' dorsiflexion limit tips
  the pelvis forward), less ``--pelvis-back``;
* roll within ``--pelvis-roll`` (a standing robot rolls its pelvis only by
  bending one knee more than the other).

For each intended command (the evaluation's sampling: every field uniform over
the ULC controller's range, a new goal every ``RESAMPLE_SECONDS``, reached
through the ``INTERPOLATION_SECONDS`` quintic ramp, sampled at a uniformly
random time of the goal) the pelvis tilt and waist angles inside those bounds
that minimise |e_y| + |e_r| + |e_p| (``--weights`` weigh them) are found (a
coarse grid, then ever finer local ones around its best point), and the errors
of that pose are averaged.  The weighted sum of those means is a floor under
the same weighted sum of a policy's E_y, E_r and E_p on this robot model,
whatever it learns; one error alone can go lower only by trading the others
(a heavier weight shows how far).  ``--no-squat-floor`` drops the squat's pitch
bound, to show what it costs.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.frames import rot_x, rot_y, rot_z, wrap_angle, zxy_angles
from ulc_teleop.controller.processing import quintic_blend
from ulc_teleop.controller.training.posture import pelvis_pitch
from ulc_teleop.evaluation.harness import INTERPOLATION_SECONDS, RESAMPLE_SECONDS
from ulc_teleop.evaluation.metrics import FALL_TILT
from ulc_teleop.robots.g1.joints import G1_JOINTS, WAIST_JOINTS

WAIST_LOW, WAIST_HIGH = G1_JOINTS.lower[list(WAIST_JOINTS)], G1_JOINTS.upper[list(WAIST_JOINTS)]
TORSO = [C.index(f) for f in ("torso_yaw", "torso_roll", "torso_pitch")]


def torso_angles(pose: np.ndarray) -> np.ndarray:
    """Torso (yaw, roll, pitch) in the pelvis heading frame for poses (…, 5): pelvis roll, pelvis
    pitch, waist yaw, waist roll, waist pitch."""
    roll, pitch, wy, wr, wp = np.moveaxis(pose, -1, 0)
    return zxy_angles(rot_x(roll) @ rot_y(pitch) @ rot_z(wy) @ rot_x(wr) @ rot_y(wp))


def intended_commands(rng: np.random.Generator, n: int) -> np.ndarray:
    """n intended commands (n, DIM) as the evaluation's whole scenario produces them."""
    previous = rng.uniform(C.LOWER, C.UPPER, size=(n, C.DIM))
    goal = rng.uniform(C.LOWER, C.UPPER, size=(n, C.DIM))
    age = rng.uniform(0.0, RESAMPLE_SECONDS, size=(n, 1))
    return previous + quintic_blend(np.clip(age / INTERPOLATION_SECONDS, 0.0, 1.0)) * (goal - previous)


class Bounds:
    """The pose box for one command, and the penalty that keeps a pose inside it."""

    def __init__(self, height: float, pelvis_roll: float, pelvis_back: float, squat_floor: bool):
        low_pitch = (float(pelvis_pitch(height)) if squat_floor else 0.0) - pelvis_back
        self.low = np.concatenate([[-pelvis_roll, low_pitch], WAIST_LOW])
        self.high = np.concatenate([[pelvis_roll, FALL_TILT], WAIST_HIGH])

    def excess(self, pose: np.ndarray) -> np.ndarray:
        """How far poses (…, 5) are outside the box or past the tilt limit (0 inside)."""
        box = np.clip(self.low - pose, 0, None).sum(-1) + np.clip(pose - self.high, 0, None).sum(-1)
        tilt = np.arccos(np.clip(np.cos(pose[..., 0]) * np.cos(pose[..., 1]), -1.0, 1.0))
        return box + np.clip(tilt - FALL_TILT, 0, None)

    def grid(self, yaw_goal: float) -> np.ndarray:
        axes = [np.linspace(self.low[0], self.high[0], 5), np.linspace(self.low[1], self.high[1], 11),
                np.clip(yaw_goal + np.linspace(-0.4, 0.4, 9), self.low[2], self.high[2]),
                np.linspace(self.low[3], self.high[3], 9), np.linspace(self.low[4], self.high[4], 9)]
        poses = np.array(list(itertools.product(*axes)))
        return poses[self.excess(poses) == 0]


ZOOM_STEPS = np.linspace(-1.0, 1.0, 5)  # a local 5⁵ grid around the best pose so far
ZOOM_ROUNDS = 8  # each halves the local grid's span


def best_errors(goal: np.ndarray, bounds: Bounds, weights: np.ndarray) -> np.ndarray:
    """|e_y|, |e_r|, |e_p| of the reachable pose closest to the torso goal (yaw, roll, pitch), closeness
    being the ``weights``-weighted sum of those errors: the best of a coarse grid, then of local
    grids around it, each half the span of the one before."""
    def errors(pose):
        return np.abs(wrap_angle(torso_angles(pose) - goal))

    poses = bounds.grid(goal[0])
    best = poses[np.argmin(errors(poses) @ weights)]
    span = (bounds.high - bounds.low) / 8
    offsets = np.array(list(itertools.product(ZOOM_STEPS, repeat=5)))
    for _ in range(ZOOM_ROUNDS):
        poses = np.clip(best + offsets * span, bounds.low, bounds.high)
        poses = np.vstack([poses[bounds.excess(poses) == 0], best])
        best = poses[np.argmin(errors(poses) @ weights)]
        span = span / 2
    return errors(best)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--pelvis-roll", type=float, default=0.15, help="rad of pelvis roll allowed either way")
    parser.add_argument("--no-squat-floor", action="store_true", help="let a squat keep its pelvis upright")
    parser.add_argument("--weights", type=float, nargs=3, default=(1.0, 1.0, 1.0), metavar=("YAW", "ROLL", "PITCH"),
                        help="closeness: these weights on |e_y|, |e_r|, |e_p| (a heavier pitch trades the others for E_p)")
    parser.add_argument("--pelvis-back", type=float, default=0.0,
                        help="rad the pelvis may pitch back from the balanced squat's (standing: from upright)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    commands = intended_commands(np.random.default_rng(args.seed), args.samples)
    errors = np.array([best_errors(cmd[TORSO], Bounds(cmd[C.HEIGHT], args.pelvis_roll, args.pelvis_back, not args.no_squat_floor),
                                   np.array(args.weights))
                       for cmd in commands])
    e_y, e_r, e_p = errors.T
    pitch, yaw, squat = commands[:, TORSO[2]], np.abs(commands[:, TORSO[0]]), commands[:, C.HEIGHT] < 0.55
    print(f"{args.samples} intended whole-space commands; pelvis roll ±{args.pelvis_roll}, tilt ≤ {FALL_TILT}, "
          f"back {args.pelvis_back}, squat floor {'off' if args.no_squat_floor else 'on'}, weights {tuple(args.weights)}")
    print(f"floor: E_y {e_y.mean():.3f}  E_p {e_p.mean():.3f}  E_r {e_r.mean():.3f}  (weighted sum {np.array(args.weights) @ [e_y.mean(), e_r.mean(), e_p.mean()]:.3f})")
    for label, mask in (("pitch < 0, height < 0.55", (pitch < 0) & squat),
                        ("pitch > 0.52, |yaw| >= 0.8", (pitch > 0.52) & (yaw >= 0.8)),
                        ("pitch > 0.52, |yaw| < 0.8", (pitch > 0.52) & (yaw < 0.8))):
        print(f"  {label:28s} share {mask.mean():6.1%}  E_p {e_p[mask].mean():.3f}  E_r {e_r[mask].mean():.3f}")


if __name__ == "__main__":
    main()
