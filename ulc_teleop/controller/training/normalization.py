"""Observation normalisation with fixed statistics for the commands the curriculum widens.

rsl-rl normalises every observation column by its running mean and std over
all samples so far.  The height, torso and arm commands start at their
defaults (α2 = α3 = 0), so their running std is 0 and the normaliser divides
them by its eps (0.01): when stage T3 opened at α3 = 0.05 a 0.1 rad arm
command reached the network as 10, and within 100 updates the velocity
kernel fell from 0.63 to 0.58 and the arm kernel from 0.72 to 0.66.  The
running statistics would take tens of millions of samples to catch up.

Here those columns (every history frame of the policy observation, and the
critic's intended command) are pinned to mean 0 (the default command) and the
std of their full command range, uniform: (upper − lower)/√12.  Installing
this on a trained model rescales its first layer so its outputs are unchanged
where a column had varied (height); columns that never varied carry their
initial weights (their gradient was always 0) and keep them.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from rsl_rl.modules import EmpiricalNormalization

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.training.env import PRIVILEGED
from ulc_teleop.controller.ulc_policy import FRAME_DIM, HISTORY, OBS_DIM, OBSERVATION

CURRICULUM_FIELDS = np.arange(C.HEIGHT, C.DIM)  # height, torso, arms
FULL_RANGE_STD = ((C.UPPER - C.LOWER) / math.sqrt(12.0))[CURRICULUM_FIELDS]
_COMMAND_IN_PRIVILEGED = sum(size for name, size in PRIVILEGED[: [n for n, _ in PRIVILEGED].index("intended_command")])


GROUP_SIZES = {"policy": OBS_DIM, "privileged": sum(size for _, size in PRIVILEGED)}


def group_offsets(obs_groups: list[str]) -> dict[str, int]:
    """Where each observation group starts in a model's concatenated input."""
    offsets, offset = {}, 0
    for group in obs_groups:
        if group not in GROUP_SIZES:
            raise ValueError(f"unknown observation group {group!r}")
        offsets[group] = offset
        offset += GROUP_SIZES[group]
    return offsets


def policy_frame_columns(obs_groups: list[str], term: str, fields: np.ndarray) -> np.ndarray:
    """Columns of ``fields`` of observation term ``term`` in every history frame of the policy group (none without it)."""
    offsets = group_offsets(obs_groups)
    if "policy" not in offsets:
        return np.zeros(0, dtype=np.int64)
    start = sum(t.size for t in OBSERVATION[: [t.name for t in OBSERVATION].index(term)])
    return np.concatenate([offsets["policy"] + frame * FRAME_DIM + start + np.asarray(fields) for frame in range(HISTORY)])


def pinned_columns(obs_groups: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Columns of the concatenated observation groups that hold curriculum commands, and their std."""
    columns = [policy_frame_columns(obs_groups, "command", CURRICULUM_FIELDS)]
    if "privileged" in obs_groups:
        columns.append(group_offsets(obs_groups)["privileged"] + _COMMAND_IN_PRIVILEGED + CURRICULUM_FIELDS)
    columns = np.concatenate(columns)
    return columns, np.resize(FULL_RANGE_STD, len(columns))


class PinnedCommandNormalization(EmpiricalNormalization):
    """rsl-rl's running normaliser, except for the pinned columns (same state-dict keys)."""

    def __init__(self, source: EmpiricalNormalization, columns: np.ndarray, std: np.ndarray):
        super().__init__(source._mean.shape[1], eps=source.eps, until=source.until)
        self.load_state_dict(source.state_dict())
        self.columns = torch.as_tensor(columns, dtype=torch.long)
        self.pinned_std = torch.as_tensor(std, dtype=self._std.dtype)
        self.pin()

    def pin(self) -> None:
        with torch.no_grad():
            self._mean[0, self.columns] = 0.0
            self._var[0, self.columns] = self.pinned_std**2
            self._std[0, self.columns] = self.pinned_std

    def update(self, x: torch.Tensor) -> None:
        super().update(x)
        self.pin()


def install(model: torch.nn.Module) -> None:
    """Pin ``model``'s command columns, keeping what the model computes (idempotent)."""
    normalizer = model.obs_normalizer
    if not isinstance(normalizer, EmpiricalNormalization):
        return  # a model without observation normalisation
    columns, std = pinned_columns(model.obs_groups)
    if normalizer.count > 0:
        old_mean = normalizer._mean[0, columns].detach().clone()
        old_std = normalizer._std[0, columns].detach().clone()
        varied = old_std > 1e-6
        scale_old = old_std + normalizer.eps
        scale_new = torch.as_tensor(std, dtype=old_std.dtype) + normalizer.eps
        first = model.mlp[0]
        with torch.no_grad():
            weight = first.weight[:, columns].clone()
            # W·(x − m)/s  =  W·(s'/s)·(x − 0)/s'  −  W·m/s
            first.bias -= (weight[:, varied] * (old_mean / scale_old)[varied]).sum(dim=1)
            weight[:, varied] *= (scale_new / scale_old)[varied]
            first.weight[:, columns] = weight
    if isinstance(normalizer, PinnedCommandNormalization):
        normalizer.pin()
    else:
        model.obs_normalizer = PinnedCommandNormalization(normalizer, columns, std)
