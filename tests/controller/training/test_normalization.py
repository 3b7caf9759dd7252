"""Pinned command normalisation: fixed statistics for the curriculum's commands, same outputs after conversion."""

from __future__ import annotations

import numpy as np
import torch
from rsl_rl.modules import EmpiricalNormalization
from tensordict import TensorDict

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.training import normalization
from ulc_teleop.controller.training.kickstart import HEIGHT_INDEX, TORSO_INDICES
from ulc_teleop.controller.ulc_policy import OBS_DIM


def test_pinned_columns_are_the_commands_of_every_frame_and_the_critics_intended_command():
    columns, std = normalization.pinned_columns(["policy"])
    assert len(columns) == 6 * (C.DIM - C.HEIGHT)
    assert HEIGHT_INDEX in columns and set(TORSO_INDICES) <= set(columns)
    assert std[columns.tolist().index(HEIGHT_INDEX)] == np.float64((C.UPPER[C.HEIGHT] - C.LOWER[C.HEIGHT]) / np.sqrt(12))
    critic_columns, _ = normalization.pinned_columns(["policy", "privileged"])
    assert len(critic_columns) == len(columns) + C.DIM - C.HEIGHT and critic_columns.min() >= 0
    assert set(critic_columns[len(columns):]) <= set(range(OBS_DIM, OBS_DIM + 100))


def test_converting_a_trained_model_keeps_its_outputs_and_pins_the_commands(tmp_path):
    from ulc_teleop.controller.training.trainer import Trainer

    trainer = Trainer(tmp_path, num_envs=4, nthread=1)
    actor = trainer.actor
    columns, std = normalization.pinned_columns(actor.obs_groups)
    # As after a run at α3 = 0: height columns varied, torso and arm columns never did.
    plain = EmpiricalNormalization(OBS_DIM)
    with torch.no_grad():
        plain._mean.normal_(0.0, 0.3)
        plain._std.uniform_(0.05, 1.0)
        height_columns = columns[np.isin(columns, columns[::C.DIM - C.HEIGHT])]
        still = np.setdiff1d(columns, height_columns)
        plain._mean[0, height_columns] = -0.09
        plain._std[0, height_columns] = 0.084
        plain._mean[0, still] = 0.0
        plain._std[0, still] = 0.0
        plain._var.copy_(plain._std**2)
        plain.count.fill_(1000)
    actor.obs_normalizer = plain
    obs = TensorDict({"policy": torch.randn(64, OBS_DIM)}, batch_size=[64])
    obs["policy"][:, still] = 0.0  # torso and arm commands at their defaults, as that model always saw them
    with torch.no_grad():
        before = actor(obs).clone()
    normalization.install(actor)
    with torch.no_grad():
        after = actor(obs)
    torch.testing.assert_close(after, before, atol=1e-5, rtol=1e-5)
    normalizer = actor.obs_normalizer
    np.testing.assert_allclose(normalizer._std[0, columns].numpy(), std, rtol=1e-6)
    assert torch.all(normalizer(torch.zeros(1, OBS_DIM))[0, columns] == 0.0)  # the default command reads as 0
    normalizer.train()
    normalizer.update(torch.randn(256, OBS_DIM) * 3.0)  # wide commands arrive: the pinned columns stay
    np.testing.assert_allclose(normalizer._std[0, columns].numpy(), std, rtol=1e-6)
    assert not np.allclose(normalizer._std[0, :50].numpy(), plain._std[0, :50].numpy())  # the others still learn
    with torch.no_grad():
        current = actor(obs).clone()
    normalization.install(actor)  # idempotent
    with torch.no_grad():
        np.testing.assert_allclose(actor(obs).numpy(), current.numpy(), atol=1e-6)
    trainer.env.close()
