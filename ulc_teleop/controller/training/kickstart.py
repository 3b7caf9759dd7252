"""PPO with a kickstarting term: stay close to the distilled walker while learning the rest.

After DAgger the actor walks like the locomotion teacher; plain PPO on 2 CPU
cores then drifts to the safer optimum of standing still (session 1: velocity
reward 0.68 → 0.50 per second over 2,000 iterations).  Kickstarting (Schmitt
et al. 2018) adds an imitation loss towards a frozen teacher whose weight
anneals to zero.  The teacher is the frozen distilled actor itself (same
observation, free to evaluate) or, with ``train --kickstart-teacher holosoma``,
the published locomotion policy's own actions in the states PPO visits
(``HolosomaTargets``; restarted on a policy that had left it, that cost
balance: docs/results.md).  Either only knows standing height,
so for a commanded height h its leg targets are shifted by the statically
balanced squat posture, ``posture(h) − posture(h_default)`` (``posture.py``):
the policy is shown how to fold its legs, PPO finds the balance.  Samples
commanded to bend or twist the torso are imitated less (σ in ``KickstartCfg``).
Only legs and waist are imitated: the locomotion teacher swings its arms,
while ULC's arms must hold (residually track) the commanded arm joints.

The term runs after each PPO update, on that rollout's observations, with an
Adam of its own whose learning rate is PPO's (adaptive) rate times the
annealed weight, so the anneal scales the steps (Adam alone would not) and
PPO's moment estimates never see the imitation gradients; ``update``
otherwise is rsl-rl's PPO unchanged.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import torch
from rsl_rl.algorithms import PPO
from tensordict import TensorDict

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.training.config import KickstartCfg
from ulc_teleop.controller.training.posture import posture
from ulc_teleop.controller.training.symmetry import SampledMirrorLoss
from ulc_teleop.controller.ulc_policy import ACTION_SCALE, FRAME_DIM, HISTORY, OBSERVATION, RESIDUAL_JOINTS
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS, LEG_JOINTS

_COMMAND_OFFSET = sum(t.size for t in OBSERVATION[: [t.name for t in OBSERVATION].index("command")])
# Height and torso commands (minus their defaults) in the newest frame of the policy observation.
HEIGHT_INDEX = (HISTORY - 1) * FRAME_DIM + _COMMAND_OFFSET + C.HEIGHT
TORSO_INDICES = (HISTORY - 1) * FRAME_DIM + _COMMAND_OFFSET + np.arange(C.TORSO.start, C.TORSO.stop)
PLANAR_VELOCITY_INDICES = (HISTORY - 1) * FRAME_DIM + _COMMAND_OFFSET + np.arange(C.VELOCITY.start, C.VELOCITY.start + 2)
RESIDUAL_INDICES = torch.as_tensor(RESIDUAL_JOINTS)
LEG_INDICES = torch.as_tensor(LEG_JOINTS)
IMITATED_JOINTS = torch.as_tensor([i for i in range(G1_JOINTS.count) if i not in set(ARM_JOINTS)])


def squat_shift(height_command_offset: torch.Tensor) -> torch.Tensor:
    """Action offsets (N, 29) that fold the legs from the default posture into the balanced squat
    for commanded heights ``C.DEFAULT[height] + offset``."""
    height = C.DEFAULT[C.HEIGHT] + height_command_offset.double().numpy()
    shift = (posture(height) - posture(np.array(C.DEFAULT[C.HEIGHT]))) / ACTION_SCALE
    return torch.as_tensor(shift, dtype=torch.float32)


class HolosomaTargets:
    """The published locomotion policy's actions for the env's current state, in the ULC action space.

    The DAgger labels, and the kickstart targets with ``--kickstart-teacher
    holosoma`` (an extra observation group stored with each rollout).  The
    policy is stepped once per env step (its gait clock and last action are
    its own) and restarted with the envs the last step reset; asked again for
    the same state (rsl-rl asks at the start of every ``learn`` call) it
    answers from a cache.  Labels are in the ULC action's terms, residual on
    the commanded arm and waist angles (``UlcEnv.joint_targets``), so with
    a torso command the waist label is holosoma's waist minus that command.
    """

    def __init__(self, env):
        from ulc_teleop.controller.holosoma_loco import BatchedHolosomaPolicy

        self.env = env
        self.policy = BatchedHolosomaPolicy(env.num_envs)
        self._step: int | None = None
        self._actions: np.ndarray | None = None

    def __call__(self, measurement: dict | None = None) -> np.ndarray:
        """Targets for the current state; ``measurement``: the env's own of that state, if it has one."""
        env = self.env
        if self._step != env.steps_taken:
            if self._step is not None:
                self.policy.reset(env.last_resets)
            m = measurement if measurement is not None else env._measure()
            command = env.commands.effective
            targets = self.policy.act(m["q"], m["dq"], m["gyro"], m["gravity"], command[:, C.VELOCITY])
            self._actions = env.actions_for(targets, command)
            self._step = env.steps_taken
        return self._actions


class KickstartPPO(PPO):
    teacher: torch.nn.Module | None = None
    kickstart = KickstartCfg()
    kickstart_iterations = 0  # PPO updates (with a trainable actor) since the teacher was set
    _imitation_optimizer: torch.optim.Optimizer | None = None

    def __init__(self, *args, symmetry_cfg: dict | None = None, residual_std_max: float | None = None,
                 leg_std_max: float | None = None, **kwargs):
        """rsl-rl's PPO; a mirror loss is the sampled one (``symmetry.SampledMirrorLoss``, its share in
        ``mirror_loss_fraction``); ``residual_std_max`` and ``leg_std_max`` cap the action noise of the
        residual joints and of the legs (``cap_exploration``; None: no ceiling)."""
        self.residual_std_max = residual_std_max
        self.leg_std_max = leg_std_max
        symmetry_cfg = dict(symmetry_cfg) if symmetry_cfg else None
        fraction = symmetry_cfg.pop("mirror_loss_fraction", 1.0) if symmetry_cfg else 1.0
        super().__init__(*args, symmetry_cfg=symmetry_cfg, **kwargs)
        if symmetry_cfg and symmetry_cfg.get("use_mirror_loss"):
            self.symmetry = SampledMirrorLoss(**symmetry_cfg, sample_fraction=fraction)

    def set_teacher(self, actor: torch.nn.Module) -> None:
        self.teacher = copy.deepcopy(actor).eval()
        for parameter in self.teacher.parameters():
            parameter.requires_grad_(False)
        self.kickstart_iterations = 0
        self._imitation_optimizer = torch.optim.Adam(self.actor.parameters(), lr=self.learning_rate)

    def weight(self) -> float:
        return self.kickstart.weight * max(0.0, 1.0 - self.kickstart_iterations / self.kickstart.decay_iterations)

    def update(self) -> dict[str, float]:
        actor_frozen = not any(p.requires_grad for p in self.actor.parameters())  # critic warm-up
        weight = self.weight() if self.teacher is not None and not actor_frozen else 0.0
        obs = self.storage.observations.flatten(0, 1).clone() if weight > 0 else None
        losses = super().update()
        self.cap_exploration()
        if obs is not None:
            losses["kickstart"] = self._imitate(obs, weight)
        if not actor_frozen:
            self.kickstart_iterations += 1
        return losses

    def cap_exploration(self) -> None:
        """Hold the residual joints' (arms', waist's) action noise at or under ``residual_std_max``
        and the legs' at or under ``leg_std_max``.

        The entropy bonus pushes every joint's noise up.  On joints whose
        actions are residual on a commanded angle the noise is tracking error
        that the curriculum gates read (``config.CPU_RESIDUAL_STD_MAX``); on
        the legs it drowns the turning signal (``config.CPU_LEG_STD_MAX``).
        """
        log_std = self.actor.distribution.log_std_param
        for indices, ceiling in ((RESIDUAL_INDICES, self.residual_std_max), (LEG_INDICES, self.leg_std_max)):
            if ceiling is not None:
                with torch.no_grad():
                    log_std[indices] = log_std[indices].clamp(max=float(np.log(ceiling)))

    def _imitate(self, obs: TensorDict, weight: float) -> float:
        with torch.no_grad():
            teacher = obs["teacher"] if "teacher" in obs else self.teacher(obs)  # holosoma's, or the distilled actor's
            target = (teacher + squat_shift(obs["policy"][:, HEIGHT_INDEX]))[:, IMITATED_JOINTS]
            sample_weight = self.sample_weights(obs["policy"])
        optimizer = self._imitation_optimizer
        for group in optimizer.param_groups:
            group["lr"] = self.learning_rate * weight
        total = 0.0
        for idx in torch.randperm(len(target)).chunk(self.num_mini_batches):
            prediction = self.actor(obs[idx])[:, IMITATED_JOINTS]
            loss = torch.mean(sample_weight[idx, None] * (prediction - target[idx]) ** 2)
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            optimizer.step()
            total += loss.item() / self.num_mini_batches
        return total

    def sample_weights(self, policy_obs: torch.Tensor) -> torch.Tensor:
        """How much each sample is imitated (0–1), from the commands in its newest frame."""
        cfg = self.kickstart
        torso_command = policy_obs[:, TORSO_INDICES]
        weight = torch.exp(-torch.sum(torso_command**2, dim=-1) / cfg.torso_sigma**2)
        if cfg.height_sigma is not None:
            weight = weight * torch.exp(-policy_obs[:, HEIGHT_INDEX] ** 2 / cfg.height_sigma**2)
        if cfg.min_speed > 0.0:
            speed = torch.linalg.vector_norm(policy_obs[:, PLANAR_VELOCITY_INDICES], dim=-1)
            weight = weight * (speed >= cfg.min_speed)
        return weight

    def kickstart_state(self) -> dict | None:
        if self.teacher is None:
            return None
        return {"teacher": self.teacher.state_dict(), "iterations": self.kickstart_iterations,
                "optimizer": self._imitation_optimizer.state_dict(), "cfg": dataclasses.asdict(self.kickstart)}

    def load_kickstart_state(self, state: dict | None) -> None:
        if state is None:
            self.teacher = None
            return
        self.set_teacher(self.actor)
        self.teacher.load_state_dict(state["teacher"])
        self.kickstart_iterations = state["iterations"]
        if "cfg" in state:  # the term's settings travel with it (older checkpoints: the defaults)
            self.kickstart = KickstartCfg(**state["cfg"])
        if "optimizer" in state:
            self._imitation_optimizer.load_state_dict(state["optimizer"])
