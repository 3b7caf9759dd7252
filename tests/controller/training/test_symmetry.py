"""Mirror symmetry: a mirrored simulator state gives the mirrored observation, and mirroring twice is the identity."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.training import symmetry as S
from ulc_teleop.controller.training.config import SymmetryCfg, TaskCfg
from ulc_teleop.controller.training.env import UlcEnv
from ulc_teleop.controller.ulc_policy import FRAME_DIM, OBS_DIM
from ulc_teleop.robots.g1.joints import G1_JOINTS


def _mirror_np(x, source, sign):
    return S.mirror(torch.as_tensor(np.array(x), dtype=torch.float64), source, sign).numpy()


def test_joint_mirror_swaps_sides_and_keeps_the_default_pose():
    names = G1_JOINTS.names
    assert names[S.JOINT_SOURCE[names.index("left_knee_joint")]] == "right_knee_joint"
    assert S.JOINT_SIGN[names.index("waist_yaw_joint")] == -1 and S.JOINT_SIGN[names.index("waist_pitch_joint")] == 1
    np.testing.assert_allclose(_mirror_np(G1_JOINTS.default, S.ACTION_SOURCE, S.ACTION_SIGN), G1_JOINTS.default)
    np.testing.assert_allclose(_mirror_np(C.DEFAULT, *S._concatenate([S._command_mirror()])), C.DEFAULT)


def test_mirroring_twice_is_the_identity():
    obs = TensorDict({"policy": torch.randn(5, OBS_DIM), "privileged": torch.randn(5, 32)}, batch_size=[5])
    actions = torch.randn(5, 29)
    once, once_actions = S.augment(obs=obs, actions=actions)
    twice, twice_actions = S.augment(obs=once[5:], actions=once_actions[5:])
    torch.testing.assert_close(twice[5:]["policy"], obs["policy"])
    torch.testing.assert_close(twice[5:]["privileged"], obs["privileged"])
    torch.testing.assert_close(twice_actions[5:], actions)


def test_mirrored_state_gives_the_mirrored_observation():
    env = UlcEnv(TaskCfg(num_envs=2), seed=0, nthread=1)
    rng = np.random.default_rng(1)
    p = env.physics
    qpos = np.tile(env._default_qpos, (2, 1))
    qvel = np.zeros((2, p.model.nv))
    q = G1_JOINTS.default + rng.uniform(-0.2, 0.2, 29)
    qpos[0, p.joint_qpos] = q
    qpos[1, p.joint_qpos] = _mirror_np(q, S.ACTION_SOURCE, S.ACTION_SIGN)
    quat = np.array([0.98, 0.1, -0.08, 0.15])
    quat /= np.linalg.norm(quat)
    qpos[0, 3:7], qpos[1, 3:7] = quat, quat * [1, -1, 1, -1]  # M R M with M = diag(1, −1, 1)
    qpos[0, 1], qpos[1, 1] = 0.05, -0.05
    dq = rng.uniform(-1, 1, 29)
    base_v, base_w = np.array([0.3, 0.2, -0.1]), np.array([0.4, -0.3, 0.5])
    qvel[0, 0:6] = np.r_[base_v, base_w]
    qvel[1, 0:6] = np.r_[base_v * [1, -1, 1], base_w * [-1, 1, -1]]
    qvel[0, p.joint_qvel], qvel[1, p.joint_qvel] = dq, _mirror_np(dq, S.ACTION_SOURCE, S.ACTION_SIGN)
    p.set_state(np.arange(2), qpos, qvel)
    command_source, command_sign = S._concatenate([S._command_mirror()])
    command = C.DEFAULT + rng.uniform(-0.1, 0.1, C.DIM)
    env.commands.reset(command, np.array([0]))
    env.commands.reset(_mirror_np(command, command_source, command_sign), np.array([1]))
    env.action[0] = rng.uniform(-1, 1, 29)
    env.action[1] = _mirror_np(env.action[0], S.ACTION_SOURCE, S.ACTION_SIGN)
    env.gait.phase[0] = (0.7, 0.7 + np.pi)
    env.gait.phase[1] = (0.7 + np.pi, 0.7)
    env.payload[:] = [[0.5, 1.5], [1.5, 0.5]]
    m = env._measure()
    frame = env._observation_frame(m, noisy=False)
    np.testing.assert_allclose(frame[1], _mirror_np(frame[0], S.POLICY_SOURCE[:FRAME_DIM], S.POLICY_SIGN[:FRAME_DIM]), atol=1e-6)
    privileged = env._privileged(m)
    expected = _mirror_np(privileged[0], S.PRIVILEGED_SOURCE, S.PRIVILEGED_SIGN)
    feet = slice(7, 9)  # contact forces: the (4-iteration) solver is not exactly mirror-symmetric
    np.testing.assert_allclose(np.delete(privileged[1], feet), np.delete(expected, feet), atol=1e-6)
    np.testing.assert_allclose(privileged[1, feet], expected[feet], rtol=0.1, atol=1e-3)
    assert abs(privileged[0, 7] - privileged[0, 8]) > 0.5  # one foot loaded, the other not: the swap is tested
    env.close()


def test_ppo_update_with_mirrored_minibatches_runs(tmp_path):
    from ulc_teleop.controller.training.trainer import Trainer

    trainer = Trainer(tmp_path, num_envs=4, nthread=1, symmetry=SymmetryCfg("augment"))
    trainer.distill(1, total=2, steps_per_iteration=4)
    trainer.start_ppo()
    trainer.ppo(1, critic_warmup=0)
    assert trainer.runner.alg.symmetry is not None and trainer.state.ppo_iterations == 1


def _mirror_gap(actor, obs: TensorDict) -> float:
    return float(torch.mean(S.mirror_gap(actor, obs)))


def test_mirror_loss_makes_the_actor_more_symmetric_and_a_resume_keeps_it(tmp_path):
    from ulc_teleop.controller.training.trainer import Trainer, saved_symmetry, train

    def gap_after_updates(symmetry: SymmetryCfg, run_dir) -> tuple[Trainer, float, float]:
        trainer = Trainer(run_dir, num_envs=8, nthread=1, symmetry=symmetry)  # same seed: the same envs and actor
        trainer.start_ppo()
        trainer.runner.alg.schedule = "fixed"  # the KL schedule would drop this lopsided actor's rate to its floor
        with torch.no_grad():  # a lopsided actor: each joint's target offset by its own amount, whatever the side
            trainer.actor.mlp[-1].bias.copy_(torch.linspace(-0.5, 0.5, 29))
        obs = trainer.env.get_observations().clone()
        before = _mirror_gap(trainer.actor, obs)
        trainer.ppo(3, critic_warmup=0)
        return trainer, before, _mirror_gap(trainer.actor, obs)

    _, before_plain, plain = gap_after_updates(SymmetryCfg(), tmp_path / "plain")
    symmetry = SymmetryCfg("mirror-loss", mirror_loss_coeff=10.0)
    trainer, before, mirrored = gap_after_updates(symmetry, tmp_path / "mirror")
    assert before == pytest.approx(before_plain) and before > 0.05
    assert mirrored < 0.5 * plain
    assert isinstance(trainer.runner.alg.symmetry, S.SampledMirrorLoss) and trainer.runner.alg.symmetry.sample_fraction == 0.25
    trainer.save()
    assert saved_symmetry(trainer.checkpoint_path) == symmetry
    resumed = train(tmp_path / "mirror", minutes=0.0, resume=True, num_envs=8)  # no symmetry given: the checkpoint's
    assert resumed.symmetry == symmetry and resumed.runner.alg.symmetry.use_mirror_loss
    assert saved_symmetry(tmp_path / "missing.pt") == SymmetryCfg()
    with pytest.raises(ValueError, match="symmetry mode"):
        SymmetryCfg("both")


def test_a_mirror_averaged_actor_trains_symmetric_resumes_from_a_plain_run_and_exports_only_averaged(tmp_path):
    """Switched on at resume, the same weights act as their mirror average; PPO keeps it exact."""
    from ulc_teleop.controller.training.trainer import Trainer, saved_symmetry, train

    plain = Trainer(tmp_path, num_envs=8, nthread=1)
    plain.start_ppo()
    with torch.no_grad():  # a lopsided network, as in the mirror-loss test
        plain.actor.mlp[-1].bias.copy_(torch.linspace(-0.5, 0.5, 29))
    obs = plain.env.get_observations().clone()
    assert _mirror_gap(plain.actor, obs) > 0.05
    plain.save()
    symmetry = SymmetryCfg("mirror-average")
    resumed = train(tmp_path, minutes=0.0, resume=True, num_envs=8, symmetry=symmetry)
    assert isinstance(resumed.actor, S.MirrorAveragedMLPModel) and resumed.runner.alg.symmetry is None
    with torch.no_grad():
        mirrored_obs, _ = S.augment(obs=obs)
        answers = plain.actor(mirrored_obs)
        expected = 0.5 * (answers[:8] + S.mirror(answers[8:], S.ACTION_SOURCE, S.ACTION_SIGN))
        torch.testing.assert_close(resumed.actor(obs), expected)
    resumed.runner.alg.schedule = "fixed"
    resumed.ppo(2, critic_warmup=0)
    assert _mirror_gap(resumed.actor, obs) < 1e-10
    resumed.save()
    assert saved_symmetry(resumed.checkpoint_path) == symmetry
    with pytest.raises(ValueError, match="exports only so"):
        resumed.export(tmp_path, "alone", weights="last", mirror_average=False)
    assert resumed.export(tmp_path, "averaged", weights="last").exists()
