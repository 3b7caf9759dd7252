"""Hold constant commands and print what the robot reaches: the shape behind the mean errors.

    python benchmarks/hold_commands.py --controller ulc [--policy PATH] [--probes velocity] [--ramp]
    python benchmarks/hold_commands.py --controller baseline

Every probe starts from the standing pose and holds one command for 5 s in
the evaluation's MuJoCo G1 (full collision model), one env per probe; the
command is a step, or with ``--ramp`` reached at ``commands.MAX_RATE`` as the
robot node's rate limiter sends it (a step into a deep squat with a deep bow
throws v11 over; ramped it holds).
Printed: the mean pelvis velocity and yaw rate over the last 3 s (walking
probes; on the others, the drift), the pelvis height after 1, 2, 3 and 5 s, and
the torso yaw, roll and pitch and the pelvis roll and pitch (as the
base-orientation reward measures them) at 5 s; for a ULC policy also, at 5 s,
what its waist residual and its torso integrator add to the waist's yaw, roll and pitch targets (a residual
of the other sign than a torso command works against it).  ``--probes
velocity`` holds a sweep of walking and turning speeds instead, small to the
command space's largest on each axis, and prints each reached speed beside its
command: the steady response an operator feels, deadband included; ``--probes
twist`` holds torso twists, standing and walking, to show the pelvis turning under them; ``--probes
bow`` deep bows twisted up to 2.2 rad, to show the pelvis rolling (or not) under them; ``--probes
squat-bow`` bows in a squat, the posture a box on the floor asks for.  Beside
them the evaluation's errors over the same 3 s (E_v = mean ‖v_xy − v*_xy‖,
E_ω = mean |ω − ω*|, instantaneous, so the gait's sway counts), and what
standing still would score (the command's size): at small speeds a swaying
gait can score worse than not stepping.  A ULC policy sees
its commands clamped into the ranges it was trained on, as at run time.
"""

from __future__ import annotations

import argparse

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.frames import projected_gravity
from ulc_teleop.controller.processing import RateLimiter
from ulc_teleop.evaluation.harness import CONTROL_DT, VectorEnv
from ulc_teleop.robots.g1.joints import WAIST_JOINTS
from ulc_teleop.sim_runner import make_controller

PROBES: dict[str, dict[str, float]] = {
    "stand": {},
    "vx +0.5": {"vx": 0.5}, "vx +0.3": {"vx": 0.3}, "vx -0.4": {"vx": -0.4},
    "vy +0.4": {"vy": 0.4}, "vy -0.4": {"vy": -0.4}, "wz +1.0": {"wz": 1.0}, "wz -1.0": {"wz": -1.0},
    "height 0.70": {"height": 0.70}, "height 0.62": {"height": 0.62},
    "height 0.55": {"height": 0.55}, "height 0.45": {"height": 0.45},
    "torso yaw +0.3": {"torso_yaw": 0.3}, "torso pitch +0.3": {"torso_pitch": 0.3}, "torso roll +0.2": {"torso_roll": 0.2},
    # Large rotations, inside α3 = 0.7's box: where a policy's waist residual can work against the command.
    "torso yaw +1.5": {"torso_yaw": 1.5}, "torso pitch +0.8": {"torso_pitch": 0.8}, "torso roll +0.3": {"torso_roll": 0.3},
    # Both arms raised forward, standing still: push_box's reach (a policy that steps back here
    # walks away from the table; the drift is the vx column).
    "arms fwd -0.6": {f"{side}_{joint}": value for side in ("left", "right")
                      for joint, value in (("shoulder_pitch_joint", -0.6), ("elbow_joint", 0.6))},
    "arms fwd -1.0": {f"{side}_{joint}": value for side in ("left", "right")
                      for joint, value in (("shoulder_pitch_joint", -1.0), ("elbow_joint", 0.9))},
}
# From the smallest speeds an operator asks for to the command space's ends, on one axis at a time.
VELOCITY_SWEEP: dict[str, dict[str, float]] = {
    f"{axis} {value:+.2f}": {axis: value}
    for axis, values in (("vx", (-0.45, -0.25, -0.15, -0.08, 0.08, 0.15, 0.25, 0.4, 0.55)),
                         ("vy", (-0.45, -0.25, -0.15, -0.08, 0.08, 0.15, 0.25, 0.35, 0.45)),
                         ("wz", (-1.2, -0.3, -0.15, 0.15, 0.3, 1.2)))
    for value in values
}
# A held torso twist, standing and walking: whether the pelvis turns under it (the wz column is E_ω's share).
TWIST_SWEEP: dict[str, dict[str, float]] = {
    f"yaw {yaw:+.1f}{' vx+.3' if vx else ''}": {"torso_yaw": yaw, "vx": vx}
    for vx in (0.0, 0.3) for yaw in (-1.5, -1.0, -0.5, 0.5, 1.0, 1.5)
}
# Deep bows past the waist's reach, twisted: turned aside a bow needs the pelvis rolled, not pitched
# (``posture.pelvis_tilt_allowance``), which the pelvis roll/pitch columns show.
BOW_SWEEP: dict[str, dict[str, float]] = {
    f"bow {pitch:.1f} yaw {yaw:+.1f}": {"torso_yaw": yaw, "torso_pitch": pitch}
    for pitch in (0.9, 1.2) for yaw in (0.0, 0.8, 1.6, -1.6, 2.2)
}
# Bows in a squat, untwisted: how low floor_lift's posture (the IK asks for 0.33 m and 1.41 rad) really gets.
SQUAT_BOW_SWEEP: dict[str, dict[str, float]] = {
    f"squat {height:.2f} bow {pitch:.1f}": {"height": height, "torso_pitch": pitch}
    for height in (0.33, 0.40, 0.50) for pitch in (0.3, 0.6, 0.9, 1.2, 1.41)
}
PROBE_SETS = {"default": PROBES, "velocity": {"stand": {}, **VELOCITY_SWEEP}, "twist": {"stand": {}, **TWIST_SWEEP},
              "bow": {"stand": {}, **BOW_SWEEP}, "squat-bow": {"stand": {}, **SQUAT_BOW_SWEEP}}
SECONDS = 5.0
HEIGHT_SAMPLES = (1.0, 2.0, 3.0, 5.0)


def run(controller: str, policy: str | None, probes: dict[str, dict[str, float]], ramp: bool = False) -> None:
    names = list(probes)
    commands = np.tile(C.DEFAULT, (len(names), 1))
    for row, name in enumerate(names):
        for field, value in probes[name].items():
            commands[row, C.index(field)] = value
    limiter = RateLimiter(initial=np.tile(C.DEFAULT, (len(names), 1))) if ramp else None
    env = VectorEnv(lambda: make_controller(controller, policy), len(names))
    steps = int(round(SECONDS / CONTROL_DT))
    averaged_from = steps - int(round(3.0 / CONTROL_DT))
    velocity, heights = [], {}
    try:
        env.reset()
        for step in range(1, steps + 1):
            measurement = env.step(commands if limiter is None else limiter.step(commands))
            if step > averaged_from:
                velocity.append(np.column_stack([measurement.velocity_xy, measurement.yaw_rate]))
            for t in HEIGHT_SAMPLES:
                if step == int(round(t / CONTROL_DT)):
                    heights[t] = measurement.height.copy()
        torso = measurement.torso
        gravity = projected_gravity(np.array([robot.data.qpos[3:7] for robot in env.robots]))
        pelvis_tilt = np.column_stack([np.arctan2(gravity[:, 1], -gravity[:, 2]), np.arctan2(gravity[:, 0], -gravity[:, 2])])
        waist = [(c.last_residual[list(WAIST_JOINTS)], c.torso_integrator.offset[0]) if hasattr(c, "last_residual") else None
                 for c in env.controllers]
    finally:
        env.close()
    mean_velocity = np.mean(velocity, axis=0)
    print(f"controller {controller}{f' ({policy})' if policy else ''}: {SECONDS:.0f} s per probe from standing")
    if probes is PROBE_SETS["velocity"]:
        print_velocity_response(names, commands, np.stack(velocity, axis=1))
        return
    print(f"{'probe':18s} {'vx':>6s} {'vy':>6s} {'wz':>6s}   height at " + "/".join(f"{t:g}" for t in HEIGHT_SAMPLES)
          + " s      torso yaw/roll/pitch, pelvis roll/pitch at 5 s"
          + ("   waist residual / integrator y/r/p" if waist[0] is not None else ""))
    for row, name in enumerate(names):
        vx, vy, wz = mean_velocity[row]
        print(f"{name:18s} {vx:+6.2f} {vy:+6.2f} {wz:+6.2f}   " + " ".join(f"{heights[t][row]:.3f}" for t in HEIGHT_SAMPLES)
              + "   " + " ".join(f"{a:+.2f}" for a in torso[row]) + ",  " + " ".join(f"{a:+.2f}" for a in pelvis_tilt[row])
              + ("" if waist[row] is None else "   " + " / ".join(" ".join(f"{a:+.2f}" for a in part) for part in waist[row])))


def print_velocity_response(names: list[str], commands: np.ndarray, velocity: np.ndarray) -> None:
    """Each probe's commanded speed on its axis, the speed reached there, their ratio, its E_v and
    E_ω against standing still's, and the other two axes' drift; ``velocity`` (probes, steps, 3):
    vx, vy, ωz per measured step."""
    axes = ("vx", "vy", "wz")
    wanted = commands[:, [C.index(axis) for axis in axes]]
    error_v = np.linalg.norm(velocity[..., :2] - wanted[:, None, :2], axis=-1).mean(axis=1)
    error_w = np.abs(velocity[..., 2] - wanted[:, None, 2]).mean(axis=1)
    standing_v, standing_w = np.linalg.norm(wanted[:, :2], axis=-1), np.abs(wanted[:, 2])
    mean_velocity = velocity.mean(axis=1)
    print(f"{'probe':12s} {'reached':>8s} {'ratio':>6s}   E_v (standing)  E_w (standing)   drift vx/vy/wz")
    for row, name in enumerate(names):
        axis = name.split()[0]
        errors = f"{error_v[row]:.3f} ({standing_v[row]:.3f})   {error_w[row]:.3f} ({standing_w[row]:.3f})"
        if axis not in axes:
            print(f"{name:12s} {'':8s} {'':6s}   {errors}   " + " ".join(f"{v:+.3f}" for v in mean_velocity[row]))
            continue
        i = axes.index(axis)
        reached = mean_velocity[row, i]
        others = " ".join("   .  " if j == i else f"{mean_velocity[row, j]:+.3f}" for j in range(3))
        print(f"{name:12s} {reached:+8.3f} {reached / wanted[row, i]:6.2f}   {errors}   {others}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="ulc", choices=("ulc", "baseline"))
    parser.add_argument("--policy", default=None, help="ULC: an exported ONNX (default: the newest shipped policy)")
    parser.add_argument("--probes", default="default", choices=tuple(PROBE_SETS),
                        help="default: walking, squatting, torso and arm probes; velocity: the speed sweep; "
                        "twist: held torso twists; bow: twisted deep bows; squat-bow: bows in a squat")
    parser.add_argument("--ramp", action="store_true",
                        help="ramp each command from standing at commands.MAX_RATE, as the robot node does, "
                        "instead of stepping to it (earlier results held steps)")
    args = parser.parse_args()
    run(args.controller, args.policy, PROBE_SETS[args.probes], ramp=args.ramp)


if __name__ == "__main__":
    main()
