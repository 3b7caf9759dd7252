import json
import math
import shutil

import numpy as np
import pytest
import torch

from ulc_teleop.controller.training.averaging import ActorAverage, mean_of


def _state(weight: float, count: int) -> dict[str, torch.Tensor]:
    return {"mlp.0.weight": torch.full((2, 3), weight), "obs_normalizer._mean": torch.full((3,), weight),
            "obs_normalizer.count": torch.tensor(count)}


def test_the_running_average_weighs_a_state_by_how_many_steps_since_it_was_trained():
    average = ActorAverage(_state(0.0, 10), horizon_steps=1000)
    average.update(_state(1.0, 20), env_steps=round(1000 * math.log(2)))  # half-life: halfway
    torch.testing.assert_close(average.weights["mlp.0.weight"], torch.full((2, 3), 0.5), atol=1e-3, rtol=0)
    torch.testing.assert_close(average.weights["obs_normalizer._mean"], torch.full((3,), 0.5), atol=1e-3, rtol=0)
    assert int(average.weights["obs_normalizer.count"]) == 20  # a sample count is the latest's, not averaged
    for _ in range(20):
        average.update(_state(1.0, 30), env_steps=1000)
    torch.testing.assert_close(average.weights["mlp.0.weight"], torch.ones(2, 3), atol=1e-6, rtol=0)


def test_the_running_average_does_not_alias_the_actor_it_started_from():
    state = _state(0.0, 1)
    average = ActorAverage(state, horizon_steps=1000)
    state["mlp.0.weight"].fill_(5.0)  # the optimiser updates the actor in place
    assert float(average.weights["mlp.0.weight"].max()) == 0.0


def test_the_average_needs_a_positive_horizon():
    with pytest.raises(ValueError, match="positive"):
        ActorAverage(_state(0.0, 1), horizon_steps=0)


def test_a_soup_is_the_uniform_mean_and_keeps_the_last_sample_count():
    soup = mean_of([_state(0.0, 1), _state(1.0, 2), _state(5.0, 3)])
    torch.testing.assert_close(soup["mlp.0.weight"], torch.full((2, 3), 2.0))
    assert int(soup["obs_normalizer.count"]) == 3


def test_an_actor_holds_the_average_only_inside_the_block_even_when_it_raises():
    actor = torch.nn.Linear(3, 2)
    own = {k: v.clone() for k, v in actor.state_dict().items()}
    average = ActorAverage({k: torch.zeros_like(v) for k, v in own.items()}, horizon_steps=1000)
    with pytest.raises(RuntimeError), average.swapped_into(actor):
        assert float(actor.weight.detach().abs().max()) == 0.0
        raise RuntimeError("export failed")
    torch.testing.assert_close(actor.state_dict(), own)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A trainer whose actor moved away from where PPO started (no critic warm-up)."""
    from ulc_teleop.controller.training.trainer import Trainer

    trainer = Trainer(tmp_path_factory.mktemp("run"), num_envs=8, nthread=1)
    trainer.distill(1, total=2, steps_per_iteration=8)
    trainer.start_ppo()
    trainer.ppo(2, critic_warmup=0)
    return trainer


def test_training_keeps_an_average_between_where_ppo_started_and_the_last_weights(trained):
    name = "mlp.0.weight"
    last = trained.actor.state_dict()[name]
    started = trained.runner.alg.teacher.state_dict()[name]  # the distilled actor PPO started from
    average = trained.actor_average.weights[name]
    assert not torch.equal(average, last)
    # 2 iterations × 24 steps × 8 envs against a 10 M-step horizon: all but a sliver is the start
    keep = math.exp(-trained.state.env_steps / trained.actor_average.horizon_steps)
    torch.testing.assert_close(average, keep * started + (1 - keep) * last, atol=1e-6, rtol=0)


def test_the_export_is_the_average_by_default_and_the_last_weights_on_request(trained, tmp_path):
    from ulc_teleop.controller.ulc_policy import UlcController

    obs = trained.env.get_observations()
    with torch.no_grad():
        last = trained.actor(obs).numpy()
        with trained.actor_average.swapped_into(trained.actor):
            average = trained.actor(obs).numpy()
    assert np.abs(average - last).max() > 1e-4
    for weights, expected in (("average", average), ("last", last)):
        path = trained.export(tmp_path, weights, mirror_average=False, **({} if weights == "average" else {"weights": weights}))
        controller = UlcController(path)
        np.testing.assert_allclose(controller.session.run(None, {"obs": obs["policy"].numpy()})[0], expected, atol=1e-5)
        meta = json.loads(path.with_suffix(".json").read_text())
        assert meta["actor_weights"] == weights
        assert ("average_horizon_steps" in meta) == (weights == "average")
    with torch.no_grad():
        np.testing.assert_array_equal(trained.actor(obs).numpy(), last)  # the export left the actor as it was
    with pytest.raises(ValueError, match="weights"):
        trained.export(tmp_path, "other", weights="best")


def test_the_average_survives_a_resume_and_a_checkpoint_without_one_starts_it_there(trained):
    from ulc_teleop.controller.training.trainer import Trainer

    torch_state = torch.get_rng_state()
    trained.save()
    resumed = Trainer(trained.run_dir, num_envs=8, nthread=1)
    resumed.load()
    torch.testing.assert_close(resumed.actor_average.weights, trained.actor_average.weights)
    payload = torch.load(trained.checkpoint_path, weights_only=False)
    del payload["actor_average"]  # as saved before the average was kept
    torch.save(payload, trained.checkpoint_path)
    older = Trainer(trained.run_dir, num_envs=8, nthread=1)
    older.load()
    torch.testing.assert_close(older.actor_average.weights, trained.actor.state_dict())
    torch.set_rng_state(torch_state)


def test_model_policy_exports_the_weights_asked_for(trained, tmp_path):
    import subprocess
    import sys

    trained.save()
    for extra, weights, mirrored in (([], "average", True), (["--weights", "last", "--no-mirror-average"], "last", False)):
        subprocess.run([sys.executable, "-m", "ulc_teleop.cli", "model", "policy", "--run-dir", str(trained.run_dir),
                        "--out", str(tmp_path), "--name", weights, *extra], check=True, capture_output=True)
        meta = json.loads((tmp_path / f"{weights}.json").read_text())
        assert meta["actor_weights"] == weights and meta["mirror_averaged"] is mirrored


def test_a_soup_of_checkpoints_exports_their_mean_and_says_so_until_trained_on(trained, tmp_path):
    from ulc_teleop.controller.training.averaging import soup_checkpoint
    from ulc_teleop.controller.training.trainer import Trainer
    from ulc_teleop.controller.ulc_policy import UlcController

    torch_state = torch.get_rng_state()
    earlier = torch.load(trained.save(), weights_only=False)
    trained.ppo(1, critic_warmup=0)
    later = torch.load(trained.save(), weights_only=False)
    soup = soup_checkpoint([earlier, later], weights="average")
    run_dir = tmp_path / "soup"
    run_dir.mkdir()
    torch.save(soup, run_dir / "checkpoint.pt")
    souped = Trainer(run_dir, num_envs=8, nthread=1)
    souped.load()
    expected = mean_of([earlier["actor_average"]["weights"], later["actor_average"]["weights"]])
    torch.testing.assert_close(souped.actor.state_dict(), expected)
    obs = trained.env.get_observations()
    with torch.no_grad(), souped.actor_average.swapped_into(souped.actor):
        souped_actions = souped.actor(obs).numpy()
    for weights in ("average", "last"):  # the soup is both
        path = souped.export(tmp_path, weights, weights=weights, mirror_average=False)
        np.testing.assert_allclose(UlcController(path).session.run(None, {"obs": obs["policy"].numpy()})[0], souped_actions, atol=1e-5)
        meta = json.loads(path.with_suffix(".json").read_text())
        assert meta["averaged_checkpoints_steps"] == [earlier["run"]["env_steps"], later["run"]["env_steps"]]
        assert meta["steps_trained"] == later["run"]["env_steps"] and "running averages" in meta["averaged_from"]
    souped.ppo(1, critic_warmup=0)
    meta = json.loads(souped.export(tmp_path, "trained_on").with_suffix(".json").read_text())
    assert "averaged_checkpoints_steps" not in meta and torch.load(souped.save(), weights_only=False)["soup"] is None
    del earlier["actor_average"]  # as saved before the average was kept
    with pytest.raises(ValueError, match="no running average"):
        soup_checkpoint([earlier, later], weights="average")
    torch.set_rng_state(torch_state)


def test_a_resumed_run_can_go_on_from_a_soups_actor_and_logs_it(trained, tmp_path):
    from ulc_teleop.controller.training.averaging import soup_checkpoint
    from ulc_teleop.controller.training.trainer import train

    torch_state = torch.get_rng_state()
    earlier = torch.load(trained.save(), weights_only=False)
    trained.ppo(1, critic_warmup=0)
    later = torch.load(trained.save(), weights_only=False)
    soup_path = tmp_path / "soup.pt"
    torch.save(soup_checkpoint([earlier, later], weights="average"), soup_path)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    shutil.copy(trained.checkpoint_path, run_dir / "checkpoint.pt")
    with pytest.raises(ValueError, match="--resume"):
        train(run_dir, minutes=0, num_envs=8, actor_from=soup_path)
    resumed = train(run_dir, minutes=0, resume=True, num_envs=8, actor_from=soup_path, note="from the soup")
    expected = mean_of([earlier["actor_average"]["weights"], later["actor_average"]["weights"]])
    saved = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    for weights in (saved["ppo"]["actor_state_dict"], saved["actor_average"]["weights"]):
        torch.testing.assert_close(weights, expected)
    torch.testing.assert_close(saved["ppo"]["critic_state_dict"], later["ppo"]["critic_state_dict"])  # the run's own
    assert saved["run"] == later["run"] and saved["soup"]["steps"] == [earlier["run"]["env_steps"], later["run"]["env_steps"]]
    record = json.loads((run_dir / "train_log.jsonl").read_text().splitlines()[0])
    assert record["intervention"] == "from the soup" and record["actor_from"] == str(soup_path)
    assert record["actor_from_steps"] == [earlier["run"]["env_steps"], later["run"]["env_steps"]]
    resumed.env.close()
    torch.set_rng_state(torch_state)
