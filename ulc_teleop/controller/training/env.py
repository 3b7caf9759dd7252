"""The ULC training environment: batched G1, procedural commands, rewards, curriculum.

Everything per step is vectorised over envs (numpy); only resets touch envs
one by one (placing a state, randomising one env's model).  The observation is
exactly the runtime's (``ulc_policy.OBSERVATION``, history 6), so a trained
actor runs unchanged in ``UlcController``.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import CONTROL_DT
from ulc_teleop.controller.frames import projected_gravity, torso_yaw_roll_pitch, world_to_heading, wrap_angle
from ulc_teleop.controller.gait import GaitClock
from ulc_teleop.controller.integral_action import ArmIntegrator, TorsoIntegrator
from ulc_teleop.controller.processing import CommandProcessor
from ulc_teleop.controller.safety import SafetyConfig, TargetClamp
from ulc_teleop.controller.training import rewards as R
from ulc_teleop.controller.training.config import TaskCfg
from ulc_teleop.controller.training.physics import FEET, BatchedPhysics
from ulc_teleop.controller.training.posture import (
    BOW_WAIST_PITCH,
    WAIST_REACH,
    bow_leg_allowance,
    bow_posture,
    bow_tilt_limit,
    bow_torso_yaw,
    commanded_bow,
    pelvis_quat,
    pelvis_tilt_allowance,
    squat_torso_reach_table,
)
from ulc_teleop.controller.training.posture import pelvis_pitch as squat_pelvis_pitch
from ulc_teleop.controller.ulc_policy import (
    ACTION_CLIP,
    FRAME_DIM,
    HISTORY,
    NUM_ACTIONS,
    action_scales,
    joint_targets,
    lean_for_squat,
    observation_frame,
)
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS, LEG_JOINTS, WAIST_JOINTS

_HIP_YAW_ANKLE_ROLL = G1_JOINTS.select(lambda n: "hip_yaw" in n or "ankle_roll" in n)
_HIP_ROLL = G1_JOINTS.select(lambda n: "hip_roll" in n)
_SOFT_LOWER = G1_JOINTS.lower + 0.05 * (G1_JOINTS.upper - G1_JOINTS.lower)
_SOFT_UPPER = G1_JOINTS.upper - 0.05 * (G1_JOINTS.upper - G1_JOINTS.lower)
_TORSO_PITCH = C.index("torso_pitch")
_TORSO_YAW = C.index("torso_yaw")


# The critic's privileged observation: (term, size), in order.
PRIVILEGED: tuple[tuple[str, int], ...] = (
    ("base_velocity", 3), ("height", 1), ("torso", 3), ("feet_force", 2), ("payload", 2), ("intended_command", C.DIM),
)


class Curriculum:
    """Sequential skill acquisition: α2 (height) then α3 (torso + arms), gated on running rewards.

    The gates read the mean tracking kernels over the env steps since the last
    check (``every_updates`` PPO updates), so the averages restart after each
    advance, as the paper asks, and after each failed check too.  A check
    needs a full window: a window cut short by a resume is not judged.
    """

    TRACKED = ("velocity", "height", "hip", "upper", "torso")

    def __init__(self, cfg):
        self.cfg = cfg
        self.alpha2 = 0.0
        self.alpha3 = 0.0
        self.updates = 0
        self.history: list[tuple[int, float, float]] = []
        self.judged: dict[str, float] = {}  # the averages the last check judged
        self._settle_until = 0
        self.reset_tracking()

    def reset_tracking(self) -> None:
        self._sums = dict.fromkeys(self.TRACKED, 0.0)
        self._count = 0
        self._window_updates = 0

    def record(self, kernels: dict[str, np.ndarray]) -> None:
        if self.updates < self._settle_until:
            return
        for name in self.TRACKED:
            self._sums[name] += float(np.mean(kernels[name]))
        self._count += 1

    def averages(self) -> dict[str, float]:
        return {k: v / max(self._count, 1) for k, v in self._sums.items()}

    def update(self) -> bool:
        """Called once per PPO update; returns True when an α advanced."""
        self.updates += 1
        if self._count:
            self._window_updates += 1
        if self.updates % self.cfg.every_updates or self._window_updates < self.cfg.every_updates:
            return False
        avg, cfg = self.averages(), self.cfg
        self.judged = avg
        # Each check judges the last ``every_updates`` updates only: an early
        # stretch of poor tracking must not hold a skill back forever.
        self.reset_tracking()
        moving = avg["velocity"] >= cfg.velocity and avg["hip"] >= cfg.hip
        c2 = moving and avg["height"] >= cfg.height
        t2_done = self.alpha2 >= cfg.alpha2_cap
        # C3: upper body tracked and still walking; once T2 is done, C2 must hold too
        # (the paper's order, where T3 waits for the α2 cap).  A profile that opens T3
        # earlier (``t3_after_alpha2``) lets T2's own gate decide α2 meanwhile.
        c3 = (moving and avg["upper"] >= cfg.upper and avg["torso"] >= cfg.torso
              and self.alpha2 >= cfg.t3_after_alpha2 and (c2 or not t2_done))
        advanced = False
        if c2 and not t2_done:
            self.alpha2 = min(self.alpha2 + cfg.step, cfg.alpha2_cap)
            advanced = True
        if c3 and self.alpha3 < cfg.alpha3_cap:
            self.alpha3 = min(self.alpha3 + cfg.step, cfg.alpha3_cap)
            advanced = True
        if advanced:
            self.history.append((self.updates, self.alpha2, self.alpha3))
        return advanced

    def state_dict(self) -> dict:
        return {"alpha2": self.alpha2, "alpha3": self.alpha3, "updates": self.updates, "history": self.history,
                "sums": self._sums, "count": self._count}

    def load_state_dict(self, state: dict) -> None:
        self.alpha2, self.alpha3, self.updates = state["alpha2"], state["alpha3"], state["updates"]
        self.history = [tuple(h) for h in state["history"]]
        # A resumed run restarts every env at once, standing and with no fall
        # pending: that stretch looks better than the policy is (after one resume
        # the first check judged velocity 0.615, arms 0.631, torso 0.852 against a
        # steady 0.55, 0.50, 0.59, and opened α3 a step).  The saved partial window
        # is dropped, one window's worth of updates is not recorded, and the
        # first check after that judges a full window.
        self.reset_tracking()
        self._settle_until = self.updates + self.cfg.every_updates


def sample_goals(rng: np.random.Generator, n: int, alpha2: float, alpha3: float, standing_fraction: float,
                 extreme_fraction: float = 0.0, locomotion_fraction: float = 0.0) -> np.ndarray:
    """Command goals: velocity over the full range (T1), height and torso/arms scaled from the default by α.

    In ``extreme_fraction`` of the goals each height, torso and arm field is, with
    probability 1/2, at one end (either) of its range: the faces and corners of the box.
    In ``locomotion_fraction`` of them height, torso and arms stay at their defaults.
    """
    lower, upper, default = C.LOWER, C.UPPER, C.DEFAULT
    goals = rng.uniform(lower, upper, size=(n, C.DIM))
    goals[rng.random(n) < standing_fraction, C.VELOCITY] = 0.0
    staged = slice(C.HEIGHT, C.DIM)  # height, torso, arms: the fields the curriculum scales
    at_end = (rng.random(n) < extreme_fraction)[:, None] & (rng.random((n, C.DIM - C.HEIGHT)) < 0.5)
    ends = np.where(rng.random((n, C.DIM - C.HEIGHT)) < 0.5, lower[staged], upper[staged])
    goals[:, staged] = np.where(at_end, ends, goals[:, staged])
    scale = np.zeros(C.DIM)
    scale[C.HEIGHT] = alpha2
    scale[C.TORSO] = alpha3
    scale[C.ARMS] = alpha3
    scale[C.VELOCITY] = 1.0
    goals = default + scale * (goals - default)
    goals[rng.random(n) < locomotion_fraction, staged] = default[staged]
    return goals


class UlcEnv:
    """rsl-rl VecEnv for the ULC task."""

    def __init__(self, cfg: TaskCfg | None = None, seed: int = 0, nthread: int = 2):
        self.cfg = cfg or TaskCfg()
        self.num_envs = self.cfg.num_envs
        self.num_actions = NUM_ACTIONS
        self.device = "cpu"
        self.max_episode_length = int(round(self.cfg.terminations.episode_seconds / CONTROL_DT))
        self.rng = np.random.default_rng(seed)
        self.physics = BatchedPhysics(self.num_envs, self.cfg.decimation, nthread)
        self.curriculum = Curriculum(self.cfg.curriculum)
        self.commands = CommandProcessor(self.num_envs, C.DIM, self.cfg.commands.interval, CONTROL_DT,
                                         self.cfg.commands.delay_p, self.rng, delay_enabled=True)
        model = self.physics.model
        self._default_qpos = model.key("default").qpos.copy()
        self._base = model.body(self.cfg.events.base_mass_body).id
        self._base_mass = model.body_mass[self._base]
        if not self._base_mass + self.cfg.events.base_mass[0] > 0.0:
            raise ValueError(f"base_mass {self.cfg.events.base_mass} kg would take {self.cfg.events.base_mass_body} "
                             f"({self._base_mass:.2f} kg) to a mass of zero or less")
        self._wrists = [model.body(b).id for b in ("left_wrist_yaw_link", "right_wrist_yaw_link")]
        self._wrist_mass = model.body_mass[self._wrists].copy()
        self._floor = model.geom("floor").id
        self.payload = np.zeros((self.num_envs, 2))
        self.gait = GaitClock(self.num_envs)
        self.arm_integrator = ArmIntegrator(self.num_envs, self.cfg.actions.arm_integral_gain)
        self.torso_integrator = TorsoIntegrator(self.num_envs, self.cfg.actions.torso_integral_gain, self.cfg.actions.torso_integral_limit)
        self.action_scale = action_scales(self.cfg.actions.waist_action_scale)
        # The safety layer's clamp, as every target is clamped at run time (since 655.8 M steps of the cpu run)
        self.clamp_targets = TargetClamp(SafetyConfig().limit_margin)
        self.squat_torso_reach = squat_torso_reach_table(self.cfg.terminations.max_tilt) if self.cfg.commands.lean_for_squat else None
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long)
        self._steps_to_resample = np.zeros(self.num_envs, dtype=np.int64)
        self.action = np.zeros((self.num_envs, NUM_ACTIONS))
        self.previous_action = np.zeros_like(self.action)
        self.history = np.zeros((self.num_envs, HISTORY, FRAME_DIM))
        self.air_time = np.zeros((self.num_envs, 2))
        self.previous_contact = np.zeros((self.num_envs, 2), dtype=bool)
        self.previous_joint_vel = np.zeros((self.num_envs, NUM_ACTIONS))
        self.episode_sums: dict[str, np.ndarray] = {}
        self.last_kernels: dict[str, np.ndarray] = {}
        self.last_time_outs = np.zeros(self.num_envs, dtype=bool)
        self.last_resets = np.zeros(self.num_envs, dtype=bool)  # envs the last step restarted
        self.steps_taken = 0
        # Extra observation groups (name -> provider of an (N, k) array for the current
        # state, given its measurement), stored with the rollout but read by no network: kickstart targets.
        self.extra_observations: dict[str, object] = {}
        self._reset_envs(np.arange(self.num_envs))

    # ---- state views -------------------------------------------------------------------------
    def _joint_pos(self):
        return self.physics.qpos[:, self.physics.joint_qpos]

    def _joint_vel(self):
        return self.physics.qvel[:, self.physics.joint_qvel]

    def joint_targets(self, actions: np.ndarray, command: np.ndarray) -> np.ndarray:
        """PD targets (num_envs, 29) for ``actions`` under ``command``: the configured action
        scales, on the waist angles that undo the pelvis's tilt where the task compensates it."""
        pelvis_quat = self.physics.qpos[:, 3:7] if self.cfg.actions.compensate_pelvis_tilt else None
        return joint_targets(actions, command, scale=self.action_scale, pelvis_quat=pelvis_quat)

    def actions_for(self, targets: np.ndarray, command: np.ndarray) -> np.ndarray:
        """The actions (num_envs, 29) whose PD targets under ``command`` are ``targets`` (0 on unscaled joints)."""
        residual = targets - self.joint_targets(np.zeros((self.num_envs, NUM_ACTIONS)), command)
        scale = self.action_scale
        return np.divide(residual, scale, out=np.zeros_like(residual), where=scale > 0)

    def _torso_angles(self):
        return torso_yaw_roll_pitch(self.physics.qpos[:, 3:7], self.physics.sensor("torso_quat"))

    def _measure(self) -> dict[str, np.ndarray]:
        p = self.physics
        pelvis_quat = p.qpos[:, 3:7]
        in_contact = np.stack([p.sensor(f"{f}_touch")[:, 0] > 1.0 for f in FEET], axis=-1)
        return {
            "q": self._joint_pos(),
            "dq": self._joint_vel(),
            "pelvis_quat": pelvis_quat,
            "gyro": p.sensor("pelvis_gyro"),
            "gravity": projected_gravity(pelvis_quat),
            "v_heading": world_to_heading(p.qvel[:, 0:3], pelvis_quat),
            "height": p.qpos[:, 2],
            "torso": self._torso_angles(),
            "com": p.sensor("com"),
            "feet_pos": np.stack([p.sensor(f"{f}_pos") for f in FEET], axis=1),
            "feet_vel": np.stack([p.sensor(f"{f}_linvel") for f in FEET], axis=1),
            "feet_quat": np.stack([p.sensor(f"{f}_quat") for f in FEET], axis=1),
            "feet_force_z": np.stack([p.sensor(f"{f}_touch")[:, 0] for f in FEET], axis=-1),
            "in_contact": in_contact,
            "torque": np.concatenate([p.sensor(f"{n}_torque") for n in G1_JOINTS.names], axis=-1),
        }

    # ---- observations ------------------------------------------------------------------------
    def _observation_frame(self, m: dict, noisy: bool = True) -> np.ndarray:
        o = self.cfg.observations
        n = self.num_envs
        noise = (lambda width, size: self.rng.uniform(-width, width, (n, size))) if noisy else (lambda width, size: 0.0)
        return observation_frame(
            m["q"] + noise(o.joint_pos_noise, NUM_ACTIONS),
            m["dq"] + noise(o.joint_vel_noise, NUM_ACTIONS),
            m["gyro"] + noise(o.ang_vel_noise, 3),
            m["gravity"] + noise(o.gravity_noise, 3),
            self.action,
            self.commands.effective,
            self.gait.features(),
        )

    def _privileged(self, m: dict) -> np.ndarray:
        """The critic's extra terms, in ``PRIVILEGED`` order."""
        terms = {
            "base_velocity": m["v_heading"], "height": m["height"][:, None], "torso": m["torso"],
            "feet_force": m["feet_force_z"] / 400.0, "payload": self.payload, "intended_command": self.commands.intended - C.DEFAULT,
        }
        return np.concatenate([terms[name] for name, _ in PRIVILEGED], axis=-1)

    def _observations(self, m: dict) -> TensorDict:
        policy = self.history.reshape(self.num_envs, -1)
        groups = {
            "policy": torch.as_tensor(policy, dtype=torch.float32),
            "privileged": torch.as_tensor(self._privileged(m), dtype=torch.float32),
        }
        for name, provider in self.extra_observations.items():
            groups[name] = torch.as_tensor(provider(m), dtype=torch.float32)
        return TensorDict(groups, batch_size=[self.num_envs])

    def get_observations(self) -> TensorDict:
        return self._observations(self._measure())

    # ---- commands ----------------------------------------------------------------------------
    def _resample(self, env_ids: np.ndarray) -> None:
        if len(env_ids) == 0:
            return
        goals = sample_goals(self.rng, len(env_ids), self.curriculum.alpha2, self.curriculum.alpha3,
                             self.cfg.commands.standing_fraction, self.cfg.commands.extreme_fraction,
                             self.cfg.commands.locomotion_fraction)
        if self.squat_torso_reach is not None:
            goals = lean_for_squat(goals, self.squat_torso_reach)
        self.commands.set_goal(goals, env_ids)
        self._steps_to_resample[env_ids] = int(round(self.cfg.commands.resample_seconds / CONTROL_DT))

    # ---- resets and randomisation --------------------------------------------------------------
    def _randomise(self, env: int) -> None:
        ev = self.cfg.events
        model = self.physics.models[env]
        model.geom_friction[self._floor, 0] = self.rng.uniform(*ev.static_friction)
        model.body_mass[self._base] = self._base_mass + self.rng.uniform(*ev.base_mass)
        heavy = self.rng.random() < ev.heavy_load_fraction
        self.payload[env] = ev.wrist_mass[1] if heavy else self.rng.uniform(*ev.wrist_mass, size=2)
        model.body_mass[self._wrists] = self._wrist_mass + self.payload[env]
        self.physics.masses_changed(env)

    def _reset_envs(self, env_ids: np.ndarray) -> dict | None:
        """Reset the given envs; returns the fresh measurement of all envs (None when nothing was reset)."""
        if len(env_ids) == 0:
            return None
        for env in env_ids:
            self._randomise(env)
        k = len(env_ids)
        qpos = np.tile(self._default_qpos, (k, 1))
        joints = np.tile(G1_JOINTS.default, (k, 1))
        joint_noise = self.rng.uniform(-1, 1, (k, NUM_ACTIONS)) * self.cfg.events.reset_joint_noise
        yaw = self.rng.uniform(-np.pi, np.pi, k)
        bowed, bow_goal, twist = self._bow_starts(k)
        tilt = np.where(bowed, bow_goal[:, _TORSO_PITCH] - BOW_WAIST_PITCH, 0.0)
        twist = np.where(bowed, twist, 0.0)
        if bowed.any():
            joints[bowed] = bow_posture(tilt[bowed], twist[bowed])
            qpos[bowed, 2] = C.DEFAULT[C.HEIGHT]  # the bow's soles are on the floor at the commanded height
        qpos[:, self.physics.joint_qpos] = joints + joint_noise
        qpos[:, 3:7] = pelvis_quat(tilt, yaw, twist)
        self.physics.set_state(env_ids, qpos, np.zeros((k, self.physics.model.nv)))
        self.commands.reset(C.DEFAULT, env_ids)
        self.gait.reset(env_ids)
        self.arm_integrator.reset(env_ids)
        self.torso_integrator.reset(env_ids)
        self._resample(env_ids)
        if bowed.any():
            self.commands.reset(bow_goal[bowed], env_ids[bowed])  # the bow is the first goal, already reached
        # The last action seen is the one that holds the start's posture (zero for a standing start).
        self.action[env_ids] = 0.0
        if bowed.any():
            held = np.tile(G1_JOINTS.default, (self.num_envs, 1))
            held[env_ids[bowed]] = joints[bowed]
            self.action[env_ids[bowed]] = self.actions_for(held, self.commands.effective)[env_ids[bowed]]
        self.previous_action[env_ids] = self.action[env_ids]
        self.air_time[env_ids] = 0.0
        self.previous_contact[env_ids] = True
        self.previous_joint_vel[env_ids] = 0.0
        self.episode_length_buf[torch.as_tensor(env_ids)] = 0
        m = self._measure()
        frame = self._observation_frame(m)
        self.history[env_ids] = frame[env_ids, None, :]
        return m

    def _bow_starts(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Which of ``k`` resets start bowed (``EventsCfg.bow_start_fraction``), and their goals (k, C.DIM):
        the default command with the torso twisted anywhere in α3's range and pitched past the waist's
        reach, within α3's range and as deep as the twisted bow stands balanced (``bow_tilt_limit``;
        twisted sideways the pelvis rolls, and the hip roll's range stops it first), with the start's
        pelvis (the bow less the waist's share) 0.1 rad inside the fall tilt: a start past it would end
        on its first step.  Also each start's waist twist: the goal's torso yaw is the twist less the
        heading the tilted pelvis turns to (``bow_torso_yaw``), what the start's torso has (kept inside the
        command's range, which a deep bow at the waist's last degrees of twist would leave by < 0.1 rad)."""
        alpha3 = self.curriculum.alpha3
        deepest = C.DEFAULT[_TORSO_PITCH] + alpha3 * (C.UPPER[_TORSO_PITCH] - C.DEFAULT[_TORSO_PITCH])
        deepest = min(deepest, BOW_WAIST_PITCH + self.cfg.terminations.max_tilt - 0.1)
        goals = np.tile(C.DEFAULT, (k, 1))
        if self.cfg.events.bow_start_fraction <= 0.0 or deepest <= WAIST_REACH:
            return np.zeros(k, dtype=bool), goals, np.zeros(k)
        twist = goals[:, _TORSO_YAW] + alpha3 * self.rng.uniform(C.LOWER[_TORSO_YAW], C.UPPER[_TORSO_YAW], k)
        deepest = np.clip(BOW_WAIST_PITCH + bow_tilt_limit(twist), WAIST_REACH, deepest)
        goals[:, _TORSO_PITCH] = self.rng.uniform(WAIST_REACH, deepest)
        goals[:, _TORSO_YAW] = np.clip(bow_torso_yaw(goals[:, _TORSO_PITCH] - BOW_WAIST_PITCH, twist), C.LOWER[_TORSO_YAW], C.UPPER[_TORSO_YAW])
        return self.rng.random(k) < self.cfg.events.bow_start_fraction, goals, twist

    # ---- step ----------------------------------------------------------------------------------
    def step(self, actions: torch.Tensor):
        self.previous_action[:] = self.action
        self.action[:] = np.clip(actions.detach().cpu().numpy().astype(np.float64), -ACTION_CLIP, ACTION_CLIP)
        self._steps_to_resample -= 1
        self._resample(np.flatnonzero(self._steps_to_resample <= 0))
        intended, effective = self.commands.step()
        self.gait.step(effective[:, C.VELOCITY])
        targets = self.joint_targets(self.action, effective)
        q = self._joint_pos()
        targets[:, ARM_JOINTS] += self.arm_integrator(q[:, ARM_JOINTS], C.commanded_joint_angles(effective, ARM_JOINTS))
        targets[:, WAIST_JOINTS] += self.torso_integrator(self._torso_angles(), effective[:, C.TORSO])
        self.physics.step(self.clamp_targets(targets, q))
        self.episode_length_buf += 1
        m = self._measure()
        reward, kernels = self._rewards(m, intended)
        terminated = self._terminated(m)
        time_out = self.episode_length_buf.numpy() >= self.max_episode_length
        reward += self.cfg.rewards.termination * terminated * CONTROL_DT
        self.curriculum.record(kernels)
        self.last_kernels, self.last_time_outs = kernels, time_out
        self.previous_joint_vel[:] = m["dq"]
        self.history[:, :-1] = self.history[:, 1:]
        self.history[:, -1] = self._observation_frame(m)
        done = terminated | time_out
        self.last_resets, self.steps_taken = done, self.steps_taken + 1
        extras = {"time_outs": torch.as_tensor(time_out), "log": self._log(done)}
        after_reset = self._reset_envs(np.flatnonzero(done))
        obs = self._observations(m if after_reset is None else after_reset)
        return obs, torch.as_tensor(reward, dtype=torch.float32), torch.as_tensor(done), extras

    def _terminated(self, m: dict) -> np.ndarray:
        t = self.cfg.terminations
        tilt = np.arccos(np.clip(-m["gravity"][:, 2], -1.0, 1.0))
        return (m["height"] < t.min_pelvis_height) | (tilt > t.max_tilt) | ~np.isfinite(m["height"])

    def _rewards(self, m: dict, intended: np.ndarray) -> tuple[np.ndarray, dict]:
        w = self.cfg.rewards
        cmd = intended
        torso_err = wrap_angle(m["torso"] - cmd[:, C.TORSO])
        kernels = {
            "velocity": R.track_velocity(m["v_heading"][:, :2], cmd[:, 0:2], w.track_velocity[1]),
            "velocity_fine": R.track_velocity(m["v_heading"][:, :2], cmd[:, 0:2], w.track_velocity_fine[1]),
            "yaw_rate": R.track_scalar(m["gyro"][:, 2], cmd[:, 2], w.track_yaw_rate[1]),
            "yaw_rate_fine": R.track_scalar(m["gyro"][:, 2], cmd[:, 2], w.track_yaw_rate_fine[1]),
            "height": R.track_scalar(m["height"], cmd[:, C.HEIGHT], w.track_height[1]),
            "upper": R.track_joints(m["q"][:, ARM_JOINTS], cmd[:, C.ARMS], w.track_arms[1]),
            "torso_yaw": R.exp_kernel(torso_err[:, 0] ** 2, w.track_torso_yaw[1]),
            "torso_roll": R.exp_kernel(torso_err[:, 1] ** 2, w.track_torso_roll[1]),
            "torso_pitch": R.exp_kernel(torso_err[:, 2] ** 2, w.track_torso_pitch[1]),
            "torso_coarse": R.exp_kernel(np.sum(torso_err**2, axis=-1), w.track_torso_coarse[1]),
            "com": R.com_over_feet(m["com"][:, :2], m["feet_pos"][:, 0, :2], m["feet_pos"][:, 1, :2], w.com_over_feet[1]),
        }
        kernels["torso"] = (kernels["torso_yaw"] + kernels["torso_roll"] + kernels["torso_pitch"]) / 3.0
        # The curriculum's R_hip stays the paper's, from the default: a bow turned aside scores about
        # 0.4 there, over C2's 0.2, and the gates keep meaning what they meant.
        kernels["hip"] = np.exp(-R.joint_deviation(m["q"][:, _HIP_ROLL], G1_JOINTS.default[_HIP_ROLL]))
        moving = np.linalg.norm(cmd[:, 0:3], axis=-1) > 0.1
        first_contact = m["in_contact"] & ~self.previous_contact
        self.air_time += CONTROL_DT
        air_reward = R.feet_air_time(first_contact, self.air_time, moving)
        self.air_time[m["in_contact"]] = 0.0
        self.previous_contact = m["in_contact"]
        pelvis_rpy_roll = np.arctan2(m["gravity"][:, 1], -m["gravity"][:, 2])
        # Forward pelvis pitch up to the balanced squat's for the commanded height is
        # masked off, as the paper masks commanded torso rotation (0 at and above
        # 0.6 m, ~0.6 rad at 0.45 m): charged from upright, a deep squat cost ≈ −1.5
        # per second and the policy would not go below ~0.6 m.  Allowed, not asked
        # for: an upright pelvis is not charged either.
        # With ``pelvis_tilt_by_need`` the allowance also covers a torso bend past the waist's
        # reach, tilting the pelvis about the twisted torso's pitch axis (pitch and roll), and
        # pelvis pitch is charged whatever the torso command.
        forward_pitch = np.arctan2(m["gravity"][:, 0], -m["gravity"][:, 2])
        torso_pitch_cmd = cmd[:, _TORSO_PITCH]
        bow = commanded_bow(cmd[:, _TORSO_YAW], torso_pitch_cmd) if w.pelvis_tilt_by_need or w.leg_deviation_by_need else None
        if w.pelvis_tilt_by_need:
            pitch_low, pitch_high, roll_low, roll_high = pelvis_tilt_allowance(cmd[:, C.HEIGHT], bow)
            pitch_mask = np.ones(self.num_envs)
        else:
            pitch_low, pitch_high, roll_low, roll_high = 0.0, squat_pelvis_pitch(cmd[:, C.HEIGHT]), 0.0, 0.0
            pitch_mask = (np.abs(torso_pitch_cmd) < 0.05).astype(float)
        pelvis_pitch = forward_pitch - np.clip(forward_pitch, pitch_low, pitch_high)
        pelvis_roll = pelvis_rpy_roll - np.clip(pelvis_rpy_roll, roll_low, roll_high)
        feet_gravity = projected_gravity(m["feet_quat"])[..., :2]
        allowed = G1_JOINTS.default  # the leg joints the deviation terms charge from
        if w.leg_deviation_by_need:
            allowed = np.tile(G1_JOINTS.default, (self.num_envs, 1))
            bowed = bow_leg_allowance(bow)
            if w.leg_allowance_standing_only:
                bowed = np.where(moving[:, None], G1_JOINTS.default[LEG_JOINTS], bowed)
            allowed[:, LEG_JOINTS] = bowed
        terms = {
            "track_velocity": w.track_velocity[0] * kernels["velocity"],
            "track_velocity_fine": w.track_velocity_fine[0] * kernels["velocity_fine"],
            "track_yaw_rate": w.track_yaw_rate[0] * kernels["yaw_rate"],
            "track_yaw_rate_fine": w.track_yaw_rate_fine[0] * kernels["yaw_rate_fine"],
            "track_height": w.track_height[0] * kernels["height"],
            "track_arms": w.track_arms[0] * kernels["upper"],
            "track_torso_yaw": w.track_torso_yaw[0] * kernels["torso_yaw"],
            "track_torso_roll": w.track_torso_roll[0] * kernels["torso_roll"],
            "track_torso_pitch": w.track_torso_pitch[0] * kernels["torso_pitch"],
            "track_torso_coarse": w.track_torso_coarse[0] * kernels["torso_coarse"],
            "com_over_feet": w.com_over_feet[0] * (kernels["com"] if w.com_while_walking else np.where(moving, 1.0, kernels["com"])),
            "lin_vel_z": w.lin_vel_z * R.lin_vel_z(m["v_heading"][:, 2]),
            "power": w.power * R.power(m["torque"], m["dq"]),
            "joint_acc": w.joint_acc * R.joint_acc(m["dq"], self.previous_joint_vel, CONTROL_DT),
            "action_rate": w.action_rate * R.action_rate(self.action, self.previous_action),
            "arm_action": w.arm_action * R.action_magnitude(self.action[:, ARM_JOINTS]),
            "base_orientation": w.base_orientation * R.base_orientation(
                pelvis_roll, pelvis_pitch,
                (np.abs(cmd[:, C.TORSO.start + 1]) < 0.05).astype(float), pitch_mask),
            "joint_limits": w.joint_limits * R.soft_limit_excess(m["q"], _SOFT_LOWER, _SOFT_UPPER),
            "waist_torque_limits": w.waist_torque_limits * R.torque_limit_excess(m["torque"][:, WAIST_JOINTS], G1_JOINTS.effort[WAIST_JOINTS]),
            "hip_yaw_ankle_roll_deviation": w.hip_yaw_ankle_roll_deviation * R.joint_deviation(
                m["q"][:, _HIP_YAW_ANKLE_ROLL], G1_JOINTS.default[_HIP_YAW_ANKLE_ROLL], allowed[..., _HIP_YAW_ANKLE_ROLL]),
            "hip_roll_deviation": w.hip_roll_deviation * R.joint_deviation(
                m["q"][:, _HIP_ROLL], G1_JOINTS.default[_HIP_ROLL], allowed[..., _HIP_ROLL]),
            "feet_air_time": w.feet_air_time * air_reward,
            "feet_slip": w.feet_slip * R.feet_slip(m["feet_vel"][..., :2], m["in_contact"]),
            "feet_force": w.feet_force * R.feet_force(m["feet_force_z"]),
            "both_feet_air": w.both_feet_air * R.both_feet_air(m["in_contact"]),
            "feet_orientation": w.feet_orientation * R.feet_orientation(feet_gravity),
        }
        for name, value in terms.items():
            self.episode_sums.setdefault(name, np.zeros(self.num_envs))
            self.episode_sums[name] += value * CONTROL_DT
        return sum(terms.values()) * CONTROL_DT, kernels

    def _log(self, done: np.ndarray) -> dict:
        log = {"curriculum/alpha2": self.curriculum.alpha2, "curriculum/alpha3": self.curriculum.alpha3}
        if done.any():
            for name, sums in self.episode_sums.items():
                log[f"episode_reward/{name}"] = float(np.mean(sums[done]) / self.cfg.terminations.episode_seconds)
                sums[done] = 0.0
        return log

    def close(self) -> None:
        self.physics.close()
