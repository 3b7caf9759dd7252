"""The evaluation harness: parallel simulated G1s under a controller, procedural commands.

One evaluation run of a scenario, per seed::

    N independent MujocoG1 (collision="training") instances, stepped in one process
    every 2 s of episode time, each env draws a new goal (CommandSampler)
      → quintic interpolation to it over 1 s            = the *intended* command
      → stochastic delayed release (mutation only)      = the *effective* command
      → ControlLoop.submit(effective); ControlLoop.tick()
      → measure the sim; errors of the measurement against the *intended* command
    an env that falls (pelvis below metrics.FALL_HEIGHT, 0.25 m, or tilted past
    metrics.FALL_TILT, 1 rad) ends its episode (a fall)
    and restarts from the standing keyframe; so does one whose episode times out.

Measured from the sim: velocity = base linear velocity (world) rotated into
the pelvis heading frame, yaw rate = pelvis gyro z, height = base position z
(flat floor), torso = ``torso_link`` body orientation relative to the pelvis
heading frame, arms = arm joint positions.

Scenarios (:data:`SCENARIOS`)::

    whole     goals uniform over the controller's operational range
    edge      as whole, but the torso fields drawn at 80–100 % of an extreme
    loaded    as whole, with 2 kg on each wrist
    mutation  as whole, with stochastic delayed release on (p = 0.5)

Operational range (:func:`operational_range`): ``controller.command_range``
intersected with the command space; a capability's field absent from
``command_range`` uses the full command-space range; arms are kept moderate,
uniform within 50 % of the way from the default to each joint limit; a field
whose capability the controller lacks is held at its default.

The reachable-range table (:func:`reachable_range`) steps height and each
torso axis outward from the default over the whole command space, one env per
candidate value (ramp 1 s, settle 0.5 s, then tracked within tolerance for
2 s without a fall) and reports the furthest value on each side reached
without a gap.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import CONTROL_DT, Controller
from ulc_teleop.controller.frames import wrap_angle
from ulc_teleop.controller.loop import ControlLoop
from ulc_teleop.controller.processing import CommandProcessor
from ulc_teleop.controller.safety import SafetyLayer
from ulc_teleop.evaluation.metrics import (
    METRICS,
    Measurement,
    TrackingAccumulator,
    capability_mask,
    fallen,
    measure,
    standing_still,
    step_errors,
    summarize_seeds,
)
from ulc_teleop.robots.g1.joints import ARM_JOINTS
from ulc_teleop.robots.mujoco_backend import MujocoG1

ControllerFactory = Callable[[], Controller]

RESAMPLE_SECONDS = 2.0  # a new goal every 2 s of episode time
INTERPOLATION_SECONDS = 1.0  # quintic interpolation time T
DELAY_P = 0.5  # mutation: Bernoulli p of withholding an increment
PAYLOAD_KG = 2.0  # loaded: extra mass on each wrist
ARM_FRACTION = 0.5  # arms sampled within this fraction of the way from default to each limit
EDGE_FRACTION = (0.8, 1.0)  # edge: torso fields at this fraction of the extreme
EDGE_FIELDS = ("torso_yaw", "torso_roll", "torso_pitch")

REACH_AXES = ("height", "torso_yaw", "torso_pitch", "torso_roll")
REACH_TOLERANCE = {"height": 0.05, "torso_yaw": 0.1, "torso_pitch": 0.1, "torso_roll": 0.1}
REACH_RAMP_SECONDS = 1.0
REACH_SETTLE_SECONDS = 0.5
REACH_HOLD_SECONDS = 2.0

TORSO_BODY = "torso_link"


@dataclass(frozen=True)
class Profile:
    name: str
    envs: int  # parallel envs per seed
    steps: int  # control steps per env per seed
    seeds: int
    episode_steps: int  # an episode times out after this many steps (capped at ``steps``)
    reach_points: int  # candidate values per side and axis for the reachable range


PROFILES: dict[str, Profile] = {
    # ≈1 min for the baseline on 2 CPU cores (all scenarios + reachable range).
    "quick": Profile("quick", envs=4, steps=1000, seeds=5, episode_steps=500, reach_points=6),
    # < 10 min on 2 cores.
    "default": Profile("default", envs=8, steps=2000, seeds=5, episode_steps=500, reach_points=12),
    # The paper's scale: for big machines.
    "paper": Profile("paper", envs=1024, steps=50_000, seeds=5, episode_steps=500, reach_points=32),
}


@dataclass(frozen=True)
class Scenario:
    name: str
    sampling: str = "whole"  # "whole" or "edge"
    payload_kg: float = 0.0  # on each wrist
    delay: bool = False  # stochastic delayed release


SCENARIOS: dict[str, Scenario] = {
    "whole": Scenario("whole"),
    "edge": Scenario("edge", sampling="edge"),
    "loaded": Scenario("loaded", payload_kg=PAYLOAD_KG),
    "mutation": Scenario("mutation", delay=True),
}


# --------------------------------------------------------------------------
# Command sampling
# --------------------------------------------------------------------------


def operational_range(controller: Controller) -> tuple[np.ndarray, np.ndarray]:
    """Per-field (low, high), shape (DIM,) each, that goals are sampled from (see module doc)."""
    low, high = C.LOWER.copy(), C.UPPER.copy()
    d = C.DEFAULT
    low[C.ARMS] = d[C.ARMS] - ARM_FRACTION * (d[C.ARMS] - C.LOWER[C.ARMS])
    high[C.ARMS] = d[C.ARMS] + ARM_FRACTION * (C.UPPER[C.ARMS] - d[C.ARMS])
    for name, (lo, hi) in (controller.command_range or {}).items():
        if name not in C.FIELDS:
            continue
        i = C.index(name)
        low[i], high[i] = max(low[i], float(lo)), min(high[i], float(hi))
        if low[i] > high[i]:
            raise ValueError(f"{controller.name}: command_range[{name!r}] = {(lo, hi)} does not overlap the command space")
    active = capability_mask(controller.capabilities)
    low[~active] = d[~active]
    high[~active] = d[~active]
    return low, high


class CommandSampler:
    """Draws goals for the ``whole`` or ``edge`` sampling over a controller's operational range."""

    def __init__(self, controller: Controller, sampling: str, rng: np.random.Generator):
        if sampling not in ("whole", "edge"):
            raise ValueError(f"unknown sampling {sampling!r}")
        self.sampling = sampling
        self.rng = rng
        self.low, self.high = operational_range(controller)
        active = capability_mask(controller.capabilities)
        self.edge_fields = [C.index(f) for f in EDGE_FIELDS if active[C.index(f)]]

    def sample(self, n: int) -> np.ndarray:
        goals = self.rng.uniform(self.low, self.high, size=(n, C.DIM))
        if self.sampling == "edge":
            d = C.DEFAULT
            for i in self.edge_fields:
                below, above = d[i] - self.low[i], self.high[i] - d[i]
                # either extreme, equally likely, where the default lies inside the range
                up = self.rng.random(n) < 0.5 if below > 0 and above > 0 else np.full(n, above > 0)
                extreme = np.where(up, self.high[i], self.low[i])
                fraction = self.rng.uniform(*EDGE_FRACTION, size=n)
                goals[:, i] = d[i] + fraction * (extreme - d[i])
        return goals


# --------------------------------------------------------------------------
# Parallel envs
# --------------------------------------------------------------------------


class VectorEnv:
    """N independent simulated G1s, each with its own controller and control loop."""

    def __init__(self, controller_factory: ControllerFactory, num_envs: int, payload_kg: float = 0.0, collision: str = "training"):
        self.num_envs = int(num_envs)
        self.robots: list[MujocoG1] = []
        self.controllers: list[Controller] = []
        for _ in range(self.num_envs):
            robot = MujocoG1(collision=collision)
            robot.connect()
            if payload_kg:
                robot.sim.set_wrist_payload(payload_kg, payload_kg)
            self.robots.append(robot)
            self.controllers.append(controller_factory())
        self._torso = [r.model.body(TORSO_BODY).id for r in self.robots]
        self.loops: list[ControlLoop] = [None] * self.num_envs  # type: ignore[list-item]
        self.reset()

    def reset(self, mask=None) -> None:
        """Put the selected envs (all when None) back at the standing keyframe with a fresh loop."""
        indices = range(self.num_envs) if mask is None else np.flatnonzero(mask)
        for i in indices:
            self.robots[i].reset(self.robots[i].pose)
            self.loops[i] = ControlLoop(self.robots[i], self.controllers[i], SafetyLayer())

    def step(self, commands: np.ndarray) -> Measurement:
        """Submit each env's command (N, 21), run one control tick each, measure."""
        for loop, command in zip(self.loops, commands):
            loop.submit(command)
            loop.tick()
        return self.measure()

    def measure(self) -> Measurement:
        pos, quat, vel, gyro, torso, arms = [], [], [], [], [], []
        for robot, loop, torso_id in zip(self.robots, self.loops, self._torso):
            data, state = robot.data, loop.state
            pos.append(data.qpos[0:3])
            quat.append(data.qpos[3:7])
            vel.append(data.qvel[0:3])
            gyro.append(state.pelvis_imu.gyroscope)
            torso.append(data.xquat[torso_id])
            arms.append(state.q[ARM_JOINTS])
        return measure(np.array(pos), np.array(quat), np.array(vel), np.array(gyro), np.array(torso), np.array(arms))

    def close(self) -> None:
        for robot in self.robots:
            robot.disconnect()


# --------------------------------------------------------------------------
# Scenario runs
# --------------------------------------------------------------------------


def run_seed(env: VectorEnv, scenario: Scenario, steps: int, episode_steps: int, seed: int, observe=None) -> dict:
    """One seed of one scenario on an existing :class:`VectorEnv`; the accumulator's result.

    ``observe(intended, measurement, upright)``, if given, sees every control step: what a
    diagnosis needs (errors broken down by command) on exactly the evaluation's goals.
    """
    n = env.num_envs
    controller = env.controllers[0]
    goal_seed, delay_seed = np.random.SeedSequence(seed).spawn(2)
    sampler = CommandSampler(controller, scenario.sampling, np.random.default_rng(goal_seed))
    processor = CommandProcessor(n, C.DIM, interval=INTERPOLATION_SECONDS, dt=CONTROL_DT, delay_p=DELAY_P,
                                 rng=np.random.default_rng(delay_seed), delay_enabled=scenario.delay)
    acc = TrackingAccumulator(tuple(controller.capabilities))
    still = TrackingAccumulator(tuple(controller.capabilities))  # the same commands, a robot that never moves
    still_pose = standing_still(n)
    resample_every = int(round(RESAMPLE_SECONDS / CONTROL_DT))
    episode_steps = max(1, min(int(episode_steps), int(steps)))
    episode_step = np.zeros(n, dtype=np.int64)
    # Only episodes that can run their full length before the run ends count for the
    # fall statistics (a late restart would only ever be seen to fall: survivor bias);
    # every step still counts for the tracking errors.
    counted = np.ones(n, dtype=bool)
    env.reset()
    for t in range(int(steps)):
        due = episode_step % resample_every == 0
        if due.any():
            processor.set_goal(sampler.sample(int(due.sum())), due)
        intended, effective = processor.step()
        measurement = env.step(effective)
        fell = fallen(measurement)
        if observe is not None:
            observe(intended, measurement, ~fell)
        acc.add(step_errors(measurement, intended), ~fell)
        still.add(step_errors(still_pose, intended), ~fell)
        episode_step += 1
        timeout = (episode_step >= episode_steps) & ~fell
        for i in np.flatnonzero(fell & counted):
            acc.end_episode(True, episode_step[i] * CONTROL_DT)
        for _ in np.flatnonzero(timeout & counted):
            acc.end_episode(False)
        done = fell | timeout
        if done.any() and t + 1 < steps:
            env.reset(done)
            processor.reset(C.DEFAULT, done)
            episode_step[done] = 0
            counted[done] = t + 1 + episode_steps <= steps
    return {**acc.result(), "still": {m: v for m, v in still.result().items() if m in METRICS}}


def _aggregate(per_seed: list[dict], profile: Profile) -> dict:
    mean, std = summarize_seeds(per_seed)
    still, _ = summarize_seeds([r["still"] for r in per_seed])
    return {
        **mean,
        "still": {m: still[m] for m in METRICS},
        "envs": profile.envs,
        "steps": profile.steps,
        "seeds": len(per_seed),
        "episode_s": min(profile.episode_steps, profile.steps) * CONTROL_DT,
        "episodes": sum(r["episodes"] for r in per_seed),
        "falls": sum(r["falls"] for r in per_seed),
        "std": std,
    }


def evaluate_scenario(controller_factory: ControllerFactory, scenario: Scenario | str, profile: Profile, log=None) -> dict:
    """Mean (and ``std``) over ``profile.seeds`` seeds of one scenario, in this process."""
    scenario = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    env = VectorEnv(controller_factory, profile.envs, payload_kg=scenario.payload_kg)
    per_seed = []
    try:
        for seed in range(profile.seeds):
            start = time.perf_counter()
            per_seed.append(run_seed(env, scenario, profile.steps, profile.episode_steps, seed))
            if log:
                log(f"  {scenario.name} seed {seed}: {time.perf_counter() - start:.1f} s, "
                    f"falls {per_seed[-1]['falls']}/{per_seed[-1]['episodes']}")
    finally:
        env.close()
    return _aggregate(per_seed, profile)


def _seed_job(controller_factory: ControllerFactory, scenario_name: str, profile: Profile, seed: int) -> dict:
    """One (scenario, seed) in a worker process: the same numbers as in-process."""
    scenario = SCENARIOS[scenario_name]
    env = VectorEnv(controller_factory, profile.envs, payload_kg=scenario.payload_kg)
    try:
        return run_seed(env, scenario, profile.steps, profile.episode_steps, seed)
    finally:
        env.close()


# --------------------------------------------------------------------------
# Reachable range
# --------------------------------------------------------------------------


def _reach_candidates(axes, points: int) -> list[tuple[str, int, float]]:
    """(axis, side, value) for every candidate: side −1 / +1, values stepping out from the default."""
    out = []
    for axis in axes:
        i = C.index(axis)
        d = C.DEFAULT[i]
        for side, end in ((-1, C.LOWER[i]), (+1, C.UPPER[i])):
            if abs(end - d) < 1e-9:
                continue
            out.extend((axis, side, float(d + (end - d) * k / points)) for k in range(1, points + 1))
    return out


def reachable_range(controller_factory: ControllerFactory, points: int, capabilities=None) -> dict:
    """Axis -> [min, max] the controller holds within tolerance (None without the capability)."""
    if capabilities is None:
        capabilities = controller_factory().capabilities
    axes = [a for a in REACH_AXES if a in capabilities]
    result: dict = {axis: None for axis in REACH_AXES}
    candidates = _reach_candidates(axes, max(1, int(points)))
    for axis in axes:
        d = float(C.DEFAULT[C.index(axis)])
        result[axis] = [d, d]
    if not candidates:
        return result
    n = len(candidates)
    goals = np.tile(C.DEFAULT, (n, 1))
    for k, (axis, _, value) in enumerate(candidates):
        goals[k, C.index(axis)] = value
    env = VectorEnv(controller_factory, n)
    try:
        processor = CommandProcessor(n, C.DIM, interval=REACH_RAMP_SECONDS, dt=CONTROL_DT, delay_enabled=False)
        processor.set_goal(goals)
        ramp = int(round((REACH_RAMP_SECONDS + REACH_SETTLE_SECONDS) / CONTROL_DT))
        hold = int(round(REACH_HOLD_SECONDS / CONTROL_DT))
        ok = np.ones(n, dtype=bool)
        axis_of = np.array([C.index(a) for a, _, _ in candidates])
        target = np.array([v for _, _, v in candidates])
        for t in range(ramp + hold):
            _, effective = processor.step()
            m = env.step(effective)
            ok &= ~fallen(m)
            if t >= ramp:
                achieved = np.where(axis_of == C.HEIGHT, m.height, 0.0)
                for col, name in enumerate(("torso_yaw", "torso_roll", "torso_pitch")):
                    achieved = np.where(axis_of == C.index(name), m.torso[:, col], achieved)
                error = np.where(axis_of == C.HEIGHT, np.abs(achieved - target), np.abs(wrap_angle(achieved - target)))
                tol = np.array([REACH_TOLERANCE[a] for a, _, _ in candidates])
                ok &= error <= tol
    finally:
        env.close()
    for axis in axes:
        for side in (-1, +1):
            reached = result[axis][0 if side < 0 else 1]
            for k, (a, s, value) in enumerate(candidates):  # candidates are ordered outward
                if a != axis or s != side:
                    continue
                if not ok[k]:
                    break
                reached = value
            result[axis][0 if side < 0 else 1] = round(reached, 4)
    return result


# --------------------------------------------------------------------------
# Whole evaluation
# --------------------------------------------------------------------------


def resolve_scenarios(scenario: str | list[str]) -> list[str]:
    if isinstance(scenario, str):
        if scenario == "all":
            return list(SCENARIOS)
        scenario = [scenario]
    unknown = [s for s in scenario if s not in SCENARIOS]
    if unknown:
        raise ValueError(f"unknown scenarios {unknown}; expected {list(SCENARIOS)} or 'all'")
    return list(scenario)


def evaluate(controller_factory: ControllerFactory, scenario: str | list[str] = "all", profile: Profile | str = "quick",
             reach: bool = True, log=None, workers: int = 1, **overrides) -> dict:
    """The full evaluation report as a JSON-ready dict.

    ``overrides`` replace profile fields (``envs``, ``steps``, ``seeds``,
    ``episode_steps``, ``reach_points``).  ``log`` is a ``print``-like callable
    for progress lines (None: quiet).  ``workers`` > 1 runs the (scenario,
    seed) jobs in that many processes (same numbers; for big machines).
    """
    profile = PROFILES[profile] if isinstance(profile, str) else profile
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if overrides:
        profile = replace(profile, **overrides)
    probe = controller_factory()
    start = time.perf_counter()
    result = {
        "controller": probe.name,
        "policy": probe.policy_version,
        "profile": profile.name,
        "reference": "intended",  # errors against the interpolated, undelayed command
        "capabilities": list(probe.capabilities),
        "scenarios": {},
        "reachable": {axis: None for axis in REACH_AXES},
    }
    names = resolve_scenarios(scenario)
    if workers > 1:
        # (scenario, seed) jobs in worker processes; the factory must be picklable
        # (e.g. functools.partial(make_controller, "baseline"), not a lambda).
        from concurrent.futures import ProcessPoolExecutor
        from multiprocessing import get_context

        t0 = time.perf_counter()
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            jobs = {(name, seed): pool.submit(_seed_job, controller_factory, name, profile, seed)
                    for name in names for seed in range(profile.seeds)}
            for name in names:
                per_seed = [jobs[name, seed].result() for seed in range(profile.seeds)]
                result["scenarios"][name] = _aggregate(per_seed, profile)
                if log:
                    log(f"{name}: done after {time.perf_counter() - t0:.1f} s ({workers} workers)")
    else:
        for name in names:
            t0 = time.perf_counter()
            result["scenarios"][name] = evaluate_scenario(controller_factory, name, profile, log=log)
            result["scenarios"][name]["wall_s"] = round(time.perf_counter() - t0, 2)
            if log:
                log(f"{name}: done in {time.perf_counter() - t0:.1f} s")
    if reach:
        t0 = time.perf_counter()
        result["reachable"] = reachable_range(controller_factory, profile.reach_points, probe.capabilities)
        if log:
            log(f"reachable range: done in {time.perf_counter() - t0:.1f} s")
    result["wall_s"] = round(time.perf_counter() - start, 2)
    return result


def stderr_log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
