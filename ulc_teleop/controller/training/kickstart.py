"""PPO with a kickstarting term: stay close to the distilled walker while learning the rest.

After DAgger the actor walks like the locomotion teacher; plain PPO on 2 CPU
cores then drifts to the safer optimum of standing still (session 1: velocity
reward 0.68 → 0.50 per second over 2,000 iterations).  Kickstarting (Schmitt
et al. 2018) adds an imitation loss towards a frozen teacher whose weight
anneals to zero.  The teacher here is the frozen distilled actor itself: same
observation, batched, and free to evaluate.  It only knows standing height,
so for a commanded height h its leg targets are shifted by the statically
balanced squat posture, ``posture(h) − posture(h_default)`` (``posture.py``):
the policy is shown how to fold its legs, PPO finds the balance.  Samples
commanded to bend or twist the torso are imitated less (σ in ``KickstartCfg``).
Only legs and waist are imitated: the locomotion teacher swings its arms,
while ULC's arms must hold (residually track) the commanded arm joints.

Once stage T3 opens, a second term guides the waist alone towards the
posture the torso command implies (``waist_posture``), annealed over
``TorsoGuidanceCfg``: the torso rewards (weights 0.25–0.5) are too faint a
signal for 2 cores' batches (at α3 = 0.1 the torso kernel stayed at 0.77, an
untracked command's).

Both terms run after each PPO update, on that rollout's observations, with an
Adam of its own whose learning rate is PPO's (adaptive) rate times the
annealed weight, so the anneal scales the steps (Adam alone would not) and
PPO's moment estimates never see the imitation gradients; ``update``
otherwise is rsl-rl's PPO unchanged.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from rsl_rl.algorithms import PPO
from tensordict import TensorDict

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.training.config import KickstartCfg, TorsoGuidanceCfg
from ulc_teleop.controller.training.posture import pelvis_pitch, posture
from ulc_teleop.controller.ulc_policy import ACTION_SCALE, FRAME_DIM, HISTORY, OBSERVATION
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS, WAIST_JOINTS

_COMMAND_OFFSET = sum(t.size for t in OBSERVATION[: [t.name for t in OBSERVATION].index("command")])
# Height and torso commands (minus their defaults) in the newest frame of the policy observation.
HEIGHT_INDEX = (HISTORY - 1) * FRAME_DIM + _COMMAND_OFFSET + C.HEIGHT
TORSO_INDICES = (HISTORY - 1) * FRAME_DIM + _COMMAND_OFFSET + np.arange(C.TORSO.start, C.TORSO.stop)
IMITATED_JOINTS = torch.as_tensor([i for i in range(G1_JOINTS.count) if i not in set(ARM_JOINTS)])


def squat_shift(height_command_offset: torch.Tensor) -> torch.Tensor:
    """Action offsets (N, 29) that fold the legs from the default posture into the balanced squat
    for commanded heights ``C.DEFAULT[height] + offset``."""
    height = C.DEFAULT[C.HEIGHT] + height_command_offset.double().numpy()
    shift = (posture(height) - posture(np.array(C.DEFAULT[C.HEIGHT]))) / ACTION_SCALE
    return torch.as_tensor(shift, dtype=torch.float32)


_WAIST = torch.as_tensor(WAIST_JOINTS)
_WAIST_LOW = torch.as_tensor(G1_JOINTS.lower[WAIST_JOINTS], dtype=torch.float32)
_WAIST_HIGH = torch.as_tensor(G1_JOINTS.upper[WAIST_JOINTS], dtype=torch.float32)


def waist_posture(policy_obs: torch.Tensor) -> torch.Tensor:
    """Waist actions (N, 3: yaw, roll, pitch) that put the torso where the newest frame's command asks.

    The torso command is relative to the pelvis heading frame, so with a level
    pelvis the waist joints take it directly; in a squat the pelvis pitches
    forward (``posture.pelvis_pitch``) and the waist pitches back by as much.
    Beyond the waist's range the target stays at the limit: the rest of a deep
    bend is the hips', which PPO finds.
    """
    torso = policy_obs[:, TORSO_INDICES]  # command − default; the default torso command is 0
    height = C.DEFAULT[C.HEIGHT] + policy_obs[:, HEIGHT_INDEX].double().numpy()
    pitch_back = torch.as_tensor(pelvis_pitch(height), dtype=torso.dtype)
    waist = torch.stack([torso[:, 0], torso[:, 1], torso[:, 2] - pitch_back], dim=-1)
    waist = torch.clamp(waist, _WAIST_LOW, _WAIST_HIGH)
    return (waist - torch.as_tensor(G1_JOINTS.default[WAIST_JOINTS], dtype=waist.dtype)) / ACTION_SCALE


class KickstartPPO(PPO):
    teacher: torch.nn.Module | None = None
    kickstart = KickstartCfg()
    kickstart_iterations = 0  # PPO updates (with a trainable actor) since the teacher was set
    torso_guidance = TorsoGuidanceCfg()
    torso_guidance_iterations: int | None = None  # None until stage T3 opens (``start_torso_guidance``)
    _imitation_optimizer: torch.optim.Optimizer | None = None

    def set_teacher(self, actor: torch.nn.Module) -> None:
        self.teacher = copy.deepcopy(actor).eval()
        for parameter in self.teacher.parameters():
            parameter.requires_grad_(False)
        self.kickstart_iterations = 0
        self._imitation_optimizer = torch.optim.Adam(self.actor.parameters(), lr=self.learning_rate)

    def weight(self) -> float:
        return self.kickstart.weight * max(0.0, 1.0 - self.kickstart_iterations / self.kickstart.decay_iterations)

    def start_torso_guidance(self) -> None:
        if self.torso_guidance_iterations is None:
            self.torso_guidance_iterations = 0

    def guidance_weight(self) -> float:
        if self.torso_guidance_iterations is None or self._imitation_optimizer is None:
            return 0.0
        cfg = self.torso_guidance
        return cfg.weight * max(0.0, 1.0 - self.torso_guidance_iterations / cfg.decay_iterations)

    def update(self) -> dict[str, float]:
        actor_frozen = not any(p.requires_grad for p in self.actor.parameters())  # critic warm-up
        weight = self.weight() if self.teacher is not None and not actor_frozen else 0.0
        guidance = 0.0 if actor_frozen else self.guidance_weight()
        obs = self.storage.observations.flatten(0, 1).clone() if weight > 0 or guidance > 0 else None
        losses = super().update()
        if weight > 0:
            losses["kickstart"] = self._imitate(obs, weight)
        if guidance > 0:
            losses["torso_guidance"] = self._guide_waist(obs, guidance)
        if not actor_frozen:
            self.kickstart_iterations += 1
            if self.torso_guidance_iterations is not None:
                self.torso_guidance_iterations += 1
        return losses

    def _guide_waist(self, obs: TensorDict, weight: float) -> float:
        """Supervised steps of the waist outputs towards ``waist_posture`` (the torso reward alone
        is weighted 0.25–0.5 and too faint a signal for 2 cores' batches)."""
        with torch.no_grad():
            target = waist_posture(obs["policy"])
        return self._fit(obs, target, _WAIST, None, weight)

    def _imitate(self, obs: TensorDict, weight: float) -> float:
        with torch.no_grad():
            target = (self.teacher(obs) + squat_shift(obs["policy"][:, HEIGHT_INDEX]))[:, IMITATED_JOINTS]
            torso_command = obs["policy"][:, TORSO_INDICES]
            sample_weight = torch.exp(-torch.sum(torso_command**2, dim=-1) / self.kickstart.torso_sigma**2)
        return self._fit(obs, target, IMITATED_JOINTS, sample_weight, weight)

    def _fit(self, obs: TensorDict, target: torch.Tensor, joints: torch.Tensor, sample_weight: torch.Tensor | None,
             weight: float) -> float:
        """Mini-batch regression of the actor's ``joints`` outputs on ``target``, lr = PPO's × ``weight``."""
        optimizer = self._imitation_optimizer
        for group in optimizer.param_groups:
            group["lr"] = self.learning_rate * weight
        total = 0.0
        for idx in torch.randperm(len(target)).chunk(self.num_mini_batches):
            error = (self.actor(obs[idx])[:, joints] - target[idx]) ** 2
            loss = torch.mean(error if sample_weight is None else sample_weight[idx, None] * error)
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            optimizer.step()
            total += loss.item() / self.num_mini_batches
        return total

    def kickstart_state(self) -> dict | None:
        if self.teacher is None:
            return None
        return {"teacher": self.teacher.state_dict(), "iterations": self.kickstart_iterations,
                "optimizer": self._imitation_optimizer.state_dict(), "torso_guidance_iterations": self.torso_guidance_iterations}

    def load_kickstart_state(self, state: dict | None) -> None:
        if state is None:
            self.teacher = None
            return
        self.set_teacher(self.actor)
        self.teacher.load_state_dict(state["teacher"])
        self.kickstart_iterations = state["iterations"]
        self.torso_guidance_iterations = state.get("torso_guidance_iterations")
        if "optimizer" in state:
            self._imitation_optimizer.load_state_dict(state["optimizer"])
