"""Benchmark the whole-body palm retargeter (placo IK): solve time per tick and reach accuracy.

    python benchmarks/bench_retarget.py [--ticks 1000] [--targets 30]

Prints, for the dual-arm + torso (whole-body, floating base) problem at the
default 3 QP iterations per 20 ms tick:

* time per tick (Retargeter.solve: rate limiting, QP iterations, outputs) and
  per QP solve (placo's solver.solve), p50 / p99 / max, while tracking a
  smooth two-hand operator motion;
* the same QP solve time with only the arms free (base, legs and waist
  masked), as a reference for the whole-body cost;
* reach accuracy on random targets near the default hands (±0.15 m, ±20°):
  error after convergence and ticks until within 1 cm / 3°;
* a floor reach (both palms on the floor 0.35 m in front): error, pelvis
  height, torso pitch, ticks until within 1 cm.

Timings are wall-clock on whatever CPU runs this; the numbers are only
comparable on the same machine and load.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from ulc_teleop.retarget import Retargeter
from ulc_teleop.robots.g1.joints import G1_JOINTS, LEG_JOINTS, WAIST_JOINTS


class _TimedSolver:
    """Wraps placo's KinematicsSolver to time each QP solve."""

    def __init__(self, inner):
        self._inner = inner
        self.seconds: list[float] = []

    def solve(self, apply):
        start = time.perf_counter()
        out = self._inner.solve(apply)
        self.seconds.append(time.perf_counter() - start)
        return out

    def __getattr__(self, name):
        return getattr(self._inner, name)


def _stats_us(seconds) -> str:
    us = np.asarray(seconds) * 1e6
    return f"p50 {np.percentile(us, 50):7.0f} us   p99 {np.percentile(us, 99):7.0f} us   max {us.max():7.0f} us   (n={len(us)})"


def _rotation(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0.0, max_angle)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * k @ k


def _rot_axis(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _tracking(retargeter: Retargeter, ticks: int) -> tuple[list[float], list[float]]:
    """Smooth two-hand motion around the default hands (what an operator does most of the time)."""
    timed = _TimedSolver(retargeter.solver)
    retargeter.solver = timed
    try:
        home = retargeter.engage()
        tick_seconds = []
        for k in range(ticks):
            t = k * retargeter.dt
            targets = []
            for i, pose in enumerate(home):
                target = pose.copy()
                phase = 0.7 * i
                target[:3, 3] += (
                    0.12 * np.sin(1.1 * t + phase),
                    0.10 * np.sin(0.7 * t + 2 * phase),
                    0.20 * np.sin(0.5 * t + phase) - 0.05,
                )
                target[:3, :3] = _rot_axis(1, 0.3 * np.sin(0.9 * t)) @ _rot_axis(2, 0.3 * np.sin(0.6 * t + phase)) @ pose[:3, :3]
                targets.append(target)
            tick_seconds.append(retargeter.solve(*targets).solve_seconds)
        return tick_seconds, timed.seconds
    finally:
        retargeter.solver = timed._inner


def _arms_only_solves(ticks: int) -> list[float]:
    """Reference: the smallest placo problem, fixed base, legs and waist masked, two palm frame tasks."""
    import tempfile

    import placo

    from ulc_teleop.robots.g1.urdf import build_urdf

    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "g1.urdf")
        with open(path, "w") as handle:
            handle.write(build_urdf())
        robot = placo.RobotWrapper(path, placo.Flags.ignore_collisions)
    for name, value in zip(G1_JOINTS.names, G1_JOINTS.default):
        robot.set_joint(name, float(value))
    robot.update_kinematics()
    solver = placo.KinematicsSolver(robot)
    solver.mask_fbase(True)
    for i in (*LEG_JOINTS, *WAIST_JOINTS):
        solver.mask_dof(G1_JOINTS.names[i])
    solver.enable_joint_limits(True)
    solver.enable_velocity_limits(True)
    solver.dt = 0.02 / 3
    homes, tasks = [], []
    for frame in ("left_palm", "right_palm"):
        homes.append(robot.get_T_world_frame(frame))
        tasks.append(solver.add_frame_task(frame, homes[-1]))
        tasks[-1].configure(frame, "soft", 1.0, 0.1)
    solver.add_regularization_task(1e-4)
    seconds = []
    for k in range(ticks):
        t = k * 0.02
        for task, home in zip(tasks, homes):
            target = home.copy()
            target[:3, 3] += (0.08 * np.sin(1.1 * t), 0.08 * np.sin(0.7 * t), 0.08 * np.sin(0.5 * t))
            task.T_world_frame = target
        for _ in range(3):
            robot.update_kinematics()
            start = time.perf_counter()
            solver.solve(True)
            seconds.append(time.perf_counter() - start)
    return seconds


def _reach(retargeter: Retargeter, count: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    home = retargeter.engage()
    position, rotation, ticks_to_reach = [], [], []
    for _ in range(count):
        retargeter.engage()
        targets = []
        for pose in home:
            target = pose.copy()
            target[:3, 3] += rng.uniform(-0.15, 0.15, 3)
            target[:3, :3] = _rotation(rng, np.deg2rad(20.0)) @ pose[:3, :3]
            targets.append(target)
        reached = None
        for k in range(60):
            result = retargeter.solve(*targets)
            if reached is None and result.position_error.max() < 0.01 and result.rotation_error.max() < np.deg2rad(3.0):
                reached = k + 1
        position.append(result.position_error.max())
        rotation.append(np.rad2deg(result.rotation_error.max()))
        ticks_to_reach.append(reached if reached is not None else np.inf)
    position, rotation, ticks_to_reach = np.array(position) * 1000, np.array(rotation), np.array(ticks_to_reach)
    for label, values, unit in (("position", position, "mm "), ("rotation", rotation, "deg")):
        p50, p95 = np.percentile(values, [50, 95])
        print(f"  {label} error after 60 ticks  p50 {p50:5.2f} {unit}  p95 {p95:5.2f} {unit}  max {values.max():5.2f} {unit}")
    finite = ticks_to_reach[np.isfinite(ticks_to_reach)]
    print(f"  reached (1 cm / 3 deg): {len(finite)}/{count}, ticks p50 {np.median(finite):.0f}  max {finite.max():.0f}")


def _floor(retargeter: Retargeter) -> None:
    left, right = retargeter.engage()
    targets = []
    for pose, y in ((left, 0.12), (right, -0.12)):
        target = pose.copy()
        target[:3, 3] = (0.35, y, 0.0)
        targets.append(target)
    reached = None
    for k in range(150):
        result = retargeter.solve(*targets)
        if reached is None and result.position_error.max() < 0.01:
            reached = k + 1
    print(
        f"  palms on the floor 0.35 m ahead: error {result.position_error.max() * 1000:.1f} mm / "
        f"{np.rad2deg(result.rotation_error.max()):.2f} deg, height {result.height:.3f} m, "
        f"torso pitch {result.torso[2]:.2f} rad, within 1 cm after {reached} ticks"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ticks", type=int, default=1000, help="ticks of tracking to time")
    parser.add_argument("--targets", type=int, default=30, help="random reach targets")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from importlib.metadata import version as package_version

    version = package_version("placo")
    print(f"retarget benchmark: placo {version}, python {platform.python_version()}, {platform.machine()}, {os.cpu_count()} CPUs")
    retargeter = Retargeter()
    iterations, tick_ms = retargeter.iterations_per_tick, retargeter.dt * 1000
    print(f"whole-body (floating base, 2 palms + 2 soles + CoM + torso), {iterations} QP iterations per {tick_ms:.0f} ms tick")
    _tracking(retargeter, 50)  # warm up
    tick_seconds, solve_seconds = _tracking(retargeter, args.ticks)
    print(f"  per tick      {_stats_us(tick_seconds)}")
    print(f"  per QP solve  {_stats_us(solve_seconds)}")
    per_tick = len(solve_seconds) / len(tick_seconds)
    print(f"  QP solves per tick: {per_tick:.2f} (an extra one redoes a step when a command-range bound switches on)")
    print("reference: arms-only placo problem (fixed base, legs and waist masked, 2 palm frame tasks)")
    print(f"  per QP solve  {_stats_us(_arms_only_solves(min(args.ticks, 300)))}")
    print(f"reach accuracy, {args.targets} random targets near the default hands (±0.15 m, ±20 deg)")
    _reach(retargeter, args.targets, args.seed)
    print("floor reach")
    _floor(retargeter)


if __name__ == "__main__":
    main()
