"""Left-right mirror symmetry of the G1 task, for PPO's symmetry augmentation.

The G1 is mirror-symmetric about its sagittal (x-z) plane: mirroring swaps
the left and right joints and negates every roll and yaw joint (both sides'
roll/yaw axes point the same way, so a mirrored motion turns them the other
way); vectors flip their y component, angular velocities their x and z.
Everything here is derived from ``G1_JOINTS`` names and the observation
layout, so a new term that is not mirrored fails loudly at import.

``augment`` has the signature rsl-rl's ``Symmetry`` extension expects: it
returns the originals followed by their mirror images.
"""

from __future__ import annotations

import numpy as np
import torch
from rsl_rl.extensions import Symmetry
from rsl_rl.models import MLPModel

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.training.env import PRIVILEGED
from ulc_teleop.controller.ulc_policy import HISTORY, OBSERVATION
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS


def _joint_mirror() -> tuple[np.ndarray, np.ndarray]:
    """(source index, sign) per joint: mirrored[i] = sign[i] · original[source[i]]."""
    names = G1_JOINTS.names
    swap = {"left_": "right_", "right_": "left_"}
    source, sign = [], []
    for name in names:
        side = next((s for s in swap if name.startswith(s)), None)
        twin = swap[side] + name[len(side):] if side else name
        source.append(names.index(twin))
        sign.append(-1.0 if ("roll" in name or "yaw" in name) else 1.0)
    return np.array(source), np.array(sign)


JOINT_SOURCE, JOINT_SIGN = _joint_mirror()


def _command_mirror() -> tuple[np.ndarray, np.ndarray]:
    base = {"vx": 1, "vy": -1, "wz": -1, "height": 1, "torso_yaw": -1, "torso_roll": -1, "torso_pitch": 1}
    arm_position = {joint: k for k, joint in enumerate(ARM_JOINTS)}
    source = [C.index(f) for f in C.BASE_FIELDS] + [C.ARMS.start + arm_position[JOINT_SOURCE[j]] for j in ARM_JOINTS]
    sign = [base[f] for f in C.BASE_FIELDS] + list(JOINT_SIGN[ARM_JOINTS])
    return np.array(source), np.array(sign, dtype=float)


_TERM_MIRRORS = {
    "joint_pos": (JOINT_SOURCE, JOINT_SIGN),
    "joint_vel": (JOINT_SOURCE, JOINT_SIGN),
    "last_action": (JOINT_SOURCE, JOINT_SIGN),
    "base_ang_vel": (np.array([0, 1, 2]), np.array([-1.0, 1.0, -1.0])),
    "gravity": (np.array([0, 1, 2]), np.array([1.0, -1.0, 1.0])),
    "command": _command_mirror(),
    # sin(left), sin(right), cos(left), cos(right): the feet swap clocks
    "gait_phase": (np.array([1, 0, 3, 2]), np.ones(4)),
}


def _concatenate(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor]:
    sources, signs, offset = [], [], 0
    for source, sign in parts:
        sources.append(source + offset)
        signs.append(sign)
        offset += len(source)
    return torch.as_tensor(np.concatenate(sources)), torch.as_tensor(np.concatenate(signs), dtype=torch.float32)


def _checked(mirror: tuple[np.ndarray, np.ndarray], name: str, size: int) -> tuple[np.ndarray, np.ndarray]:
    source, sign = mirror
    if len(source) != size or len(sign) != size or set(source) != set(range(size)):
        raise ValueError(f"mirror of {name!r} is not a signed permutation of its {size} values")
    return mirror


def _frame_mirror() -> list[tuple[np.ndarray, np.ndarray]]:
    return [_checked(_TERM_MIRRORS[t.name], t.name, t.size) for t in OBSERVATION]


# Scales are per term and mirroring stays inside a term, so scaled values mirror like raw ones.
POLICY_SOURCE, POLICY_SIGN = _concatenate(_frame_mirror() * HISTORY)
_PRIVILEGED_MIRRORS = {
    "base_velocity": (np.array([0, 1, 2]), np.array([1.0, -1.0, 1.0])),
    "height": (np.array([0]), np.ones(1)),
    "torso": (np.array([0, 1, 2]), np.array([-1.0, -1.0, 1.0])),  # yaw, roll, pitch
    "feet_force": (np.array([1, 0]), np.ones(2)),
    "payload": (np.array([1, 0]), np.ones(2)),
    "intended_command": _command_mirror(),
}
PRIVILEGED_SOURCE, PRIVILEGED_SIGN = _concatenate([_checked(_PRIVILEGED_MIRRORS[n], n, size) for n, size in PRIVILEGED])
ACTION_SOURCE, ACTION_SIGN = torch.as_tensor(JOINT_SOURCE), torch.as_tensor(JOINT_SIGN, dtype=torch.float32)


def mirror(x: torch.Tensor, source: torch.Tensor, sign: torch.Tensor) -> torch.Tensor:
    return x[..., source.to(x.device)] * sign.to(device=x.device, dtype=x.dtype)


def augment(env=None, obs=None, actions=None):
    """rsl-rl data augmentation: (obs, actions) → (originals + mirrored, originals + mirrored)."""
    out_obs = out_actions = None
    if obs is not None:
        mirrored = obs.clone()
        mirrored["policy"] = mirror(obs["policy"], POLICY_SOURCE, POLICY_SIGN)
        if "privileged" in obs:
            mirrored["privileged"] = mirror(obs["privileged"], PRIVILEGED_SOURCE, PRIVILEGED_SIGN)
        out_obs = torch.cat([obs, mirrored], dim=0)
    if actions is not None:
        out_actions = torch.cat([actions, mirror(actions, ACTION_SOURCE, ACTION_SIGN)], dim=0)
    return out_obs, out_actions


def mirror_gap(actor, obs) -> torch.Tensor:
    """Per joint, the mean squared difference between the actor's actions in the mirrored states and
    the mirror of its actions (0 for a mirror-symmetric actor); what the mirror loss drives down."""
    n = obs.batch_size[0]
    with torch.no_grad():
        mirrored_obs, _ = augment(obs=obs)
        actions = actor(mirrored_obs)
        _, mirrored_actions = augment(actions=actions[:n])
    return torch.mean((actions[n:] - mirrored_actions[n:]) ** 2, dim=0)


class SampledMirrorLoss(Symmetry):
    """rsl-rl's mirror loss, on a random ``sample_fraction`` of each mini-batch.

    rsl-rl runs the actor with gradients on the whole mini-batch and its
    mirror image; on 2 cores that tripled the update (1.1 → 3.3 s per
    iteration at 256 envs).  Here the mirrored states get one pass with
    gradients and the targets (the mirrored actions in the original states)
    one without, on a quarter of the samples by default: the loss is a
    regulariser, and a few hundred samples per mini-batch estimate it.
    """

    def __init__(self, *args, sample_fraction: float = 0.25, **kwargs):
        super().__init__(*args, **kwargs)
        if not 0.0 < sample_fraction <= 1.0:
            raise ValueError(f"mirror loss sample fraction must be in (0, 1], not {sample_fraction}")
        self.sample_fraction = sample_fraction

    def compute_loss(self, actor, batch, original_batch_size: int) -> torch.Tensor:
        count = max(1, int(round(self.sample_fraction * original_batch_size)))
        sample = batch.observations[torch.randperm(original_batch_size)[:count]]
        with torch.no_grad():
            target = mirror(actor(sample), ACTION_SOURCE, ACTION_SIGN)
        mirrored, _ = augment(obs=sample)
        loss = torch.nn.functional.mse_loss(actor(mirrored[count:]), target)
        return loss if self.use_mirror_loss else loss.detach()


def mirror_averaged(actor, obs: torch.Tensor) -> torch.Tensor:
    """½(actor(obs) + M·actor(M·obs)) for raw policy observations: the answer mirrored states share."""
    mirrored = actor(mirror(obs, POLICY_SOURCE, POLICY_SIGN))
    return 0.5 * (actor(obs) + mirror(mirrored, ACTION_SOURCE, ACTION_SIGN))


class MirrorAveragedActor(torch.nn.Module):
    """An actor averaged with its own mirror image, ½(π(o) + M·π(M·o)): exactly left-right symmetric.

    The mirror loss only pulls the trained actor towards symmetry (RMS gap 0.44
    action units against RMS actions of 1.7 at 671 M steps, ``benchmarks/mirror_gap.py``),
    and what is left shows: held, the 671 M actor stepped left at 0.10 m/s and
    right at 0.38 under the same 0.45 m/s command.  Averaged with its mirror,
    the exported actor answers a mirrored state with the mirrored action by
    construction (results item 60).  ``inner`` maps raw observations to
    actions, normaliser included, as ``as_onnx`` gives it.
    """

    def __init__(self, inner: torch.nn.Module):
        super().__init__()
        self.inner = inner

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return mirror_averaged(self.inner, obs)

    def get_dummy_inputs(self):
        return self.inner.get_dummy_inputs()


class MirrorAveragedMLPModel(MLPModel):
    """rsl-rl's MLP actor with its mean averaged with its mirror image (``train --symmetry mirror-average``).

    What ships is ``MirrorAveragedActor``; trained so, PPO improves that symmetric
    actor itself, and the rollouts are the gait it deploys rather than the
    asymmetric one the mirror loss only pulls towards it.  The same weights and
    state dict as ``MLPModel``, so a run switches either way on resume.
    """

    def __init__(self, obs, obs_groups, obs_set, output_dim, **kwargs):
        super().__init__(obs, obs_groups, obs_set, output_dim, **kwargs)
        if self.obs_dim != len(POLICY_SOURCE) or output_dim != len(ACTION_SOURCE) or (
                self.distribution is not None and self.distribution.input_dim != output_dim):
            raise ValueError("the mirror-averaged actor needs the policy observation in and one mean per joint out")

    def forward(self, obs, masks=None, hidden_state=None, stochastic_output: bool = False) -> torch.Tensor:
        raw = torch.cat([obs[group] for group in self.obs_groups], dim=-1)
        mean = mirror_averaged(lambda x: self.mlp(self.obs_normalizer(x)), raw)
        if self.distribution is None:
            return mean
        if stochastic_output:
            self.distribution.update(mean)
            return self.distribution.sample()
        return self.distribution.deterministic_output(mean)
