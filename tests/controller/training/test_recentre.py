"""Re-centring the residual arm actions keeps what the actor and critic compute."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ulc_teleop.controller.training.normalization import policy_frame_columns
from ulc_teleop.controller.training.recentre import SETTLE_STEPS, mean_arm_action, recentre_arm_actions
from ulc_teleop.controller.training.trainer import Trainer
from ulc_teleop.controller.ulc_policy import NUM_ACTIONS
from ulc_teleop.robots.g1.joints import ARM_JOINTS


@pytest.fixture
def trainer(tmp_path):
    trainer = Trainer(tmp_path, num_envs=2, nthread=1)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for model in (trainer.actor, trainer.runner.alg.critic):  # normalisers as after training
            normalizer = model.obs_normalizer
            normalizer._mean.normal_(generator=generator)
            normalizer._std.uniform_(0.5, 2.0, generator=generator)
    yield trainer
    trainer.env.close()


def test_recentring_moves_only_the_arm_actions_and_keeps_the_critics_value(trainer):
    actor, critic = trainer.actor, trainer.runner.alg.critic
    obs = trainer.env.get_observations()
    obs["policy"] += torch.randn(obs["policy"].shape, generator=torch.Generator().manual_seed(1))
    shift = np.linspace(-2.0, 2.0, len(ARM_JOINTS))
    with torch.no_grad():
        actions, value = actor(obs).clone(), critic(obs).clone()
        recentre_arm_actions(actor, critic, shift)
        seen = obs.clone()  # the same state, reached with the recentred actions
        columns = policy_frame_columns(["policy"], "last_action", ARM_JOINTS)
        seen["policy"][:, columns] -= torch.as_tensor(np.tile(shift, len(columns) // len(ARM_JOINTS)), dtype=torch.float32)
        expected = actions.clone()
        expected[:, ARM_JOINTS] -= torch.as_tensor(shift, dtype=torch.float32)
        torch.testing.assert_close(actor(seen), expected, atol=1e-4, rtol=1e-5)
        torch.testing.assert_close(critic(seen), value, atol=1e-4, rtol=1e-5)
    assert len(columns) == 6 * len(ARM_JOINTS)


def test_a_shift_of_the_wrong_size_is_refused(trainer):
    with pytest.raises(ValueError, match="14 entries"):
        recentre_arm_actions(trainer.actor, trainer.runner.alg.critic, np.zeros(3))


def test_mean_arm_action_averages_the_settled_rollout(trainer):
    arms = torch.zeros(NUM_ACTIONS)
    arms[ARM_JOINTS] = torch.linspace(-0.3, 0.3, len(ARM_JOINTS))

    def constant(obs):
        return arms.expand(obs.batch_size[0], NUM_ACTIONS)

    np.testing.assert_allclose(mean_arm_action(trainer.env, constant, steps=SETTLE_STEPS + 5), arms[ARM_JOINTS].numpy(), atol=1e-6)


def test_train_recentres_on_resume_and_logs_the_shift(tmp_path):
    import json

    from ulc_teleop.controller.training.trainer import train

    Trainer(tmp_path, num_envs=2, nthread=1).save()
    before = torch.load(tmp_path / "checkpoint.pt", weights_only=False)["ppo"]["actor_state_dict"]
    train(tmp_path, minutes=0, resume=True, num_envs=2, recentre_arms=True, note="recentre")
    after = torch.load(tmp_path / "checkpoint.pt", weights_only=False)["ppo"]["actor_state_dict"]
    record = json.loads((tmp_path / "train_log.jsonl").read_text().splitlines()[0])
    shift = np.asarray(record["arm_action_shift"])
    assert record["intervention"] == "recentre" and shift.shape == (len(ARM_JOINTS),)
    bias = [k for k in after if k.startswith("mlp.") and k.endswith(".bias")][-1]
    np.testing.assert_allclose((before[bias] - after[bias]).numpy()[ARM_JOINTS], shift, atol=1e-4)
