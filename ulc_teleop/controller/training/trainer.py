"""Train ULC: DAgger warm start from the published locomotion policy, then PPO.

Compute is 2 CPU cores, so T1 (velocity) is not learned from scratch: the
holosoma G1 locomotion policy drives the env while the ULC actor (ULC
observation layout) learns its leg and waist actions by DAgger; PPO then
continues through the height (α2) and torso/arm (α3) curriculum.

A run lives in one directory: ``checkpoint.pt`` (written atomically every few
minutes: actor, critic, optimiser, normalisers, curriculum, RNG, counters, and a
running average of the actor that exports by default: ``averaging.ActorAverage``),
``train_log.jsonl`` (one line per chunk) and TensorBoard files.  Stop it at any
moment; ``--resume`` continues from the checkpoint.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.training import normalization, recentre
from ulc_teleop.controller.training.averaging import ActorAverage, checkpoint_actors
from ulc_teleop.controller.training.config import (
    ACTOR_AVERAGE_HORIZON_STEPS,
    ACTOR_WEIGHTS,
    NO_SYMMETRY,
    SymmetryCfg,
    ppo_cfg,
    task_cfg,
)
from ulc_teleop.controller.training.env import UlcEnv
from ulc_teleop.controller.training.kickstart import HolosomaTargets
from ulc_teleop.controller.training.symmetry import MirrorAveragedActor
from ulc_teleop.controller.ulc_policy import NUM_ACTIONS, POLICY_DIR, metadata_for_export
from ulc_teleop.robots.g1.joints import ARM_JOINTS


@dataclass
class RunState:
    phase: str = "distill"  # distill -> ppo
    distill_iterations: int = 0
    ppo_iterations: int = 0
    env_steps: int = 0
    wall_seconds: float = 0.0


class Trainer:
    def __init__(self, run_dir: Path, profile: str = "cpu", num_envs: int | None = None, seed: int = 0, nthread: int = 2,
                 symmetry: SymmetryCfg = NO_SYMMETRY, kickstart_teacher: str = "distilled"):
        from rsl_rl.runners import OnPolicyRunner

        torch.manual_seed(seed)
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.profile = profile
        self.env = UlcEnv(task_cfg(profile, num_envs), seed=seed, nthread=nthread)
        self.symmetry = symmetry
        self.cfg = ppo_cfg(profile, symmetry)
        if kickstart_teacher == "holosoma":  # before the runner: the rollout storage takes its groups from the first observation
            self.env.extra_observations["teacher"] = HolosomaTargets(self.env)
        elif kickstart_teacher != "distilled":
            raise ValueError(f"kickstart teacher must be 'distilled' or 'holosoma', not {kickstart_teacher!r}")
        self.runner = OnPolicyRunner(self.env, self.cfg, log_dir=str(self.run_dir / "tb"), device="cpu")
        self._pin_command_normalization()
        self.state = RunState()
        self._mark_trained()
        self._student_opt = torch.optim.Adam(self.actor.parameters(), lr=1e-3)
        self.actor_average = ActorAverage(self.actor.state_dict(), ACTOR_AVERAGE_HORIZON_STEPS)

    def _mark_trained(self) -> None:
        """Record the action space the weights are now trained under, which the config may later change;
        weights trained on from a policy soup are no longer the soup."""
        self.trained_action_scale = self.env.action_scale.copy()
        self.trained_tilt_compensation = self.env.cfg.actions.compensate_pelvis_tilt
        self.soup_of: dict | None = None  # ``averaging.soup_checkpoint``'s record, while the actor is one

    @property
    def actor(self):
        return self.runner.alg.actor

    def _pin_command_normalization(self) -> None:
        for model in (self.runner.alg.actor, self.runner.alg.critic):
            normalization.install(model)

    # ---- checkpoints -------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoint.pt"

    def save(self) -> Path:
        payload = {
            "ppo": self.runner.alg.save(),
            "student_optimizer": self._student_opt.state_dict(),
            "curriculum": self.env.curriculum.state_dict(),
            "kickstart": self.runner.alg.kickstart_state(),
            "run": self.state.__dict__,
            "env_rng": self.env.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "profile": self.profile,
            "num_envs": self.env.num_envs,
            "symmetry": asdict(self.symmetry),  # a resume keeps it unless told otherwise
            "action_scale": self.trained_action_scale.tolist(),
            "compensate_pelvis_tilt": self.trained_tilt_compensation,
            "actor_average": self.actor_average.state_dict(),
            "soup": self.soup_of,
        }
        writer = _WRITERS.get(str(self.run_dir / "tb"))
        if writer is not None:
            writer.flush()  # the curves on disk match the checkpoint
        tmp = self.checkpoint_path.with_suffix(".tmp")
        torch.save(payload, tmp)
        os.replace(tmp, self.checkpoint_path)
        return self.checkpoint_path

    def load(self) -> None:
        payload = torch.load(self.checkpoint_path, weights_only=False)
        self.runner.alg.load(payload["ppo"], None, strict=True)
        self._pin_command_normalization()  # a checkpoint from before pinning is converted here
        self._student_opt.load_state_dict(payload["student_optimizer"])
        self.env.curriculum.load_state_dict(payload["curriculum"])
        self.runner.alg.load_kickstart_state(payload.get("kickstart"))
        self.runner.alg.cap_exploration()  # a checkpoint saved under a higher ceiling, or none, rolls out under this one
        saved_average = payload.get("actor_average")  # a checkpoint saved before it was kept: it starts here
        self.actor_average = (ActorAverage.from_state_dict(saved_average) if saved_average
                              else ActorAverage(self.actor.state_dict(), ACTOR_AVERAGE_HORIZON_STEPS))
        self.state = RunState(**payload["run"])
        self.soup_of = payload.get("soup")
        self.env.rng.bit_generator.state = payload["env_rng"]
        torch.set_rng_state(payload["torch_rng"])
        self.runner.current_learning_iteration = self.state.ppo_iterations
        # the scale these weights were last trained under, which the config may since have changed
        # (a checkpoint saved before it was kept: the config's, the best guess there is)
        self.trained_action_scale = np.asarray(payload.get("action_scale", self.env.action_scale), dtype=np.float64)
        self.trained_tilt_compensation = bool(payload.get("compensate_pelvis_tilt", False))  # older: trained before it existed

    def log(self, **fields) -> None:
        record = {"time": time.time(), **self.state.__dict__, "alpha2": self.env.curriculum.alpha2,
                  "alpha3": self.env.curriculum.alpha3, **fields}
        with open(self.run_dir / "train_log.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in record.items() if k != "time"), flush=True)

    # ---- DAgger warm start -------------------------------------------------------------------
    def distill(self, iterations: int, total: int, steps_per_iteration: int = 24, epochs: int = 4, batch: int = 512,
                teacher_fraction: float = 0.4) -> None:
        """``iterations`` more DAgger iterations of a ``total``-iteration schedule.

        β (the share of envs the teacher drives) decays to 0 over the first
        ``teacher_fraction`` of the schedule; the rest is pure DAgger: the
        student drives and learns the teacher's answer in the states its own
        mistakes lead to, which is what keeps it on its feet without the teacher.
        """
        env = self.env
        teacher = env.extra_observations.get("teacher") or HolosomaTargets(env)
        buffer_obs, buffer_act = [], []
        obs = env.get_observations()
        for _ in range(iterations):
            start = time.perf_counter()
            velocity_kernel, falls = 0.0, 0
            beta = max(0.0, 1.0 - self.state.distill_iterations / max(total * teacher_fraction, 1))
            for _ in range(steps_per_iteration):
                teacher_action = teacher()
                with torch.no_grad():
                    student_action = self.actor(obs).numpy()
                use_teacher = env.rng.random(env.num_envs) < beta
                executed = np.where(use_teacher[:, None], teacher_action, student_action)
                buffer_obs.append(obs["policy"].clone())
                buffer_act.append(torch.as_tensor(teacher_action, dtype=torch.float32))
                obs, _, done, _ = env.step(torch.as_tensor(executed, dtype=torch.float32))
                velocity_kernel += float(np.mean(env.last_kernels["velocity"])) / steps_per_iteration
                falls += int(np.sum(done.numpy() & ~env.last_time_outs))
                self.state.env_steps += env.num_envs
            buffer_obs, buffer_act = buffer_obs[-400:], buffer_act[-400:]
            loss = self._fit_student(torch.cat(buffer_obs), torch.cat(buffer_act), epochs, batch)
            self.state.distill_iterations += 1
            self._mark_trained()
            self.state.wall_seconds += time.perf_counter() - start
            if self.state.distill_iterations % 10 == 0:
                self.log(distill_loss=loss, beta=beta, kernel_velocity=round(velocity_kernel, 3),
                         falls_per_1k_env_steps=round(1000 * falls / (steps_per_iteration * env.num_envs), 2))

    def _fit_student(self, obs: torch.Tensor, actions: torch.Tensor, epochs: int, batch: int) -> float:
        from tensordict import TensorDict

        self.actor.train()
        self.actor.update_normalization(TensorDict({"policy": obs}, batch_size=[len(obs)]))
        total = 0.0
        for _ in range(epochs):
            order = torch.randperm(len(obs))
            for k in range(0, len(obs), batch):
                idx = order[k:k + batch]
                prediction = self.actor(TensorDict({"policy": obs[idx]}, batch_size=[len(idx)]))
                loss = torch.mean((prediction - actions[idx]) ** 2)
                self._student_opt.zero_grad()
                loss.backward()
                self._student_opt.step()
                total = loss.item()
        return total

    def start_ppo(self, initial_std: float = 0.25, arm_std: float = 0.1) -> None:
        """Hand the distilled actor to PPO with a small exploration noise."""
        self.set_exploration(initial_std, arm_std)
        self.env.curriculum.reset_tracking()  # the gates judge the PPO policy, not the teacher
        self.runner.alg.set_teacher(self.actor)
        self.actor_average = ActorAverage(self.actor.state_dict(), ACTOR_AVERAGE_HORIZON_STEPS)  # PPO's, from the distilled actor
        self.state.phase = "ppo"

    def adopt_actor(self, checkpoint: dict, weights: str = "average") -> list[int]:
        """Go on from another checkpoint's actor, a policy soup of this run say: a run on a plateau
        then trains from the best point found on it, not from wherever PPO last was.  Its
        ``weights`` (``averaging.checkpoint_actors``) become both the weights PPO updates and the
        running average; critic, optimiser, curriculum and counters stay this run's.  Returns the
        steps the adopted actor was trained to (each of a soup's)."""
        self.actor.load_state_dict(checkpoint_actors([checkpoint], weights)[0])
        self.actor_average = ActorAverage(self.actor.state_dict(), ACTOR_AVERAGE_HORIZON_STEPS)
        self.runner.alg.cap_exploration()  # the adopted noise rolls out under this run's ceilings
        self.soup_of = checkpoint.get("soup")  # an export says so until PPO trains on it
        return self.soup_of["steps"] if self.soup_of else [int(checkpoint["run"]["env_steps"])]

    def set_exploration(self, std: float, arm_std: float) -> None:
        """Action noise per joint.  The arms get less: their actions are residuals on the
        commanded joints, and at std 0.25 the noise alone keeps the arm-tracking kernel
        near 0.72, below the 0.8 that opens stage T3 (deterministic arms track to 0.02 rad)."""
        std_per_joint = np.full(NUM_ACTIONS, std)
        std_per_joint[ARM_JOINTS] = arm_std
        with torch.no_grad():
            self.actor.distribution.log_std_param.copy_(torch.as_tensor(np.log(std_per_joint), dtype=torch.float32))
        self.runner.alg.cap_exploration()

    # ---- PPO ---------------------------------------------------------------------------------
    def ppo(self, iterations: int, critic_warmup: int = 20) -> None:
        """PPO iterations; during the first ``critic_warmup`` the actor is frozen so a fresh critic cannot wreck it."""
        start = time.perf_counter()
        warming = self.state.ppo_iterations < critic_warmup
        for parameter in self.actor.parameters():
            parameter.requires_grad_(not warming)
        self.runner.learn(iterations)
        self.state.ppo_iterations += iterations
        self._mark_trained()
        self.runner.current_learning_iteration = self.state.ppo_iterations
        steps = iterations * self.cfg["num_steps_per_env"] * self.env.num_envs
        self.state.env_steps += steps
        self.actor_average.update(self.actor.state_dict(), steps)
        for _ in range(iterations):
            self.env.curriculum.update()
        for stale in (self.run_dir / "tb").glob("model_*.pt"):
            stale.unlink()
        self.state.wall_seconds += time.perf_counter() - start
        sums = {k: float(np.mean(v)) for k, v in self.env.episode_sums.items() if k.startswith("track")}
        self.log(steps_per_second=iterations * self.cfg["num_steps_per_env"] * self.env.num_envs / (time.perf_counter() - start),
                 kickstart_weight=round(self.runner.alg.weight() if self.runner.alg.teacher is not None else 0.0, 3),
                 **{f"kernel_{k}": round(v, 3) for k, v in self.env.curriculum.judged.items()}, **sums)

    # ---- export ------------------------------------------------------------------------------
    def export(self, directory: Path = POLICY_DIR, name: str | None = None, weights: str = "average",
               mirror_average: bool = True) -> Path:
        """The actor as ONNX plus its metadata; the action scale is the one the weights were
        trained under, so an older checkpoint exports right after the config moves on.

        ``weights``: ``"average"``, the running average of the actor (``ActorAverage``, a time
        constant of ``ACTOR_AVERAGE_HORIZON_STEPS``), or ``"last"``, the weights PPO updates.
        The average lags a policy that is still improving fast: early in a run, export the last.
        ``mirror_average``: export the actor averaged with its mirror image
        (``symmetry.MirrorAveragedActor``), exactly left-right symmetric; False, the network alone
        (refused for an actor trained with ``--symmetry mirror-average``, whose network alone is not the policy).
        """
        if weights not in ACTOR_WEIGHTS:
            raise ValueError(f"weights must be one of {ACTOR_WEIGHTS}, not {weights!r}")
        if self.symmetry.mode == "mirror-average" and not mirror_average:
            raise ValueError("this actor was trained averaged with its mirror image and exports only so")
        directory.mkdir(parents=True, exist_ok=True)
        name = name or f"ulc_g1_{time.strftime('%Y%m%d_%H%M%S')}"
        averaging = self.actor_average.swapped_into(self.actor) if weights == "average" else contextlib.nullcontext()
        with averaging:
            export_actor_onnx(self.actor, directory / f"{name}.onnx", mirror_average)
        alpha2, alpha3 = self.env.curriculum.alpha2, self.env.curriculum.alpha3
        meta = metadata_for_export(
            action_scale=self.trained_action_scale, alpha2=alpha2, alpha3=alpha3, steps_trained=self.state.env_steps, wall_time_seconds=self.state.wall_seconds,
            distill_iterations=self.state.distill_iterations, ppo_iterations=self.state.ppo_iterations,
            git_commit=_git_commit(), exported_at=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            command_ranges_reached=ranges_reached(alpha2, alpha3),
            arm_integral_gain=self.env.cfg.actions.arm_integral_gain, torso_integral_gain=self.env.cfg.actions.torso_integral_gain,
            torso_integral_limit=self.env.cfg.actions.torso_integral_limit, compensate_pelvis_tilt=self.trained_tilt_compensation,
            squat_torso_reach=self.env.squat_torso_reach,  # None unless its goals leaned for the squat (cpu profile)
            actor_weights=weights, mirror_averaged=mirror_average, **({"average_horizon_steps": self.actor_average.horizon_steps} if weights == "average" else {}),
            **({"averaged_checkpoints_steps": self.soup_of["steps"], "averaged_from": (
                f"the mean of the {'running averages' if self.soup_of['weights'] == 'average' else 'last weights'} of this run's checkpoints at these steps "
                "(benchmarks/policy_soup.py); steps_trained and wall time are the last one's")} if self.soup_of else {}),
        )
        (directory / f"{name}.json").write_text(json.dumps(meta, indent=1))
        return directory / f"{name}.onnx"


_WRITERS: dict[str, object] = {}


def shared_summary_writer(log_dir: str):
    """One TensorBoard event file per run and process, however many ``learn()`` chunks write to it.

    rsl-rl opens a new writer (a new event file) on every ``learn()`` call; a
    run here calls it every few iterations.
    """
    from torch.utils.tensorboard import SummaryWriter

    if log_dir not in _WRITERS:
        _WRITERS[log_dir] = SummaryWriter(log_dir=log_dir, flush_secs=10)
    return _WRITERS[log_dir]


def export_actor_onnx(actor, path: Path, mirror_average: bool = False) -> None:
    """The deterministic actor (normaliser + MLP + mean) as ONNX with a dynamic batch axis;
    with ``mirror_average``, averaged with its mirror image in the same graph."""
    module = actor.as_onnx(verbose=False).to("cpu").eval()
    if mirror_average:
        module = MirrorAveragedActor(module).eval()
    torch.onnx.export(
        module, module.get_dummy_inputs(), str(path), input_names=["obs"], output_names=["actions"],
        dynamic_axes={"obs": {0: "batch"}, "actions": {0: "batch"}}, opset_version=18, dynamo=False,
    )


def ranges_reached(alpha2: float, alpha3: float) -> dict[str, tuple[float, float]]:
    """The α-scaled command ranges a policy was trained on."""
    scale = np.ones(C.DIM)
    scale[C.HEIGHT] = alpha2
    scale[C.TORSO] = alpha3
    scale[C.ARMS] = alpha3
    low = C.DEFAULT + scale * (C.LOWER - C.DEFAULT)
    high = C.DEFAULT + scale * (C.UPPER - C.DEFAULT)
    return {name: (float(low[i]), float(high[i])) for i, name in enumerate(C.FIELDS)}


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def saved_symmetry(checkpoint: Path) -> SymmetryCfg:
    """The symmetry a checkpoint was trained with (off for a missing one, or one saved before it was kept)."""
    if not checkpoint.exists():
        return NO_SYMMETRY
    return SymmetryCfg(**(torch.load(checkpoint, weights_only=False).get("symmetry") or {}))


@contextlib.contextmanager
def probe_trainer(checkpoint: Path, num_envs: int, symmetry: SymmetryCfg = NO_SYMMETRY):
    """A Trainer loaded from a copy of ``checkpoint`` in a throwaway run dir, so a probe never writes into the run it reads."""
    with tempfile.TemporaryDirectory() as run_dir:
        shutil.copy(checkpoint, Path(run_dir) / "checkpoint.pt")
        trainer = Trainer(Path(run_dir), "cpu", num_envs=num_envs, nthread=2, symmetry=symmetry)
        trainer.load()
        yield trainer


def train(run_dir: Path, minutes: float, profile: str = "cpu", resume: bool = False, num_envs: int | None = None,
          distill_iterations: int = 200, checkpoint_minutes: float = 3.0, chunk: int = 5, symmetry: SymmetryCfg | None = None,
          kickstart_at: int | None = None, kickstart_teacher: str = "distilled", kickstart_settings: dict | None = None,
          exploration_std: tuple[float, float] | None = None, recentre_arms: bool = False,
          actor_from: Path | None = None, actor_weights: str = "average", note: str | None = None) -> Trainer:
    if actor_from is not None and not resume:
        raise ValueError("--actor-from replaces the actor of a run it resumes; pass --resume")
    # SIGINT/SIGTERM finish the chunk in progress, then save and stop: a checkpoint
    # always holds whole chunks (weights and counters agree).  A second signal
    # stops at once and keeps the last periodic checkpoint.  Installed explicitly:
    # a shell may start background jobs with SIGINT ignored.
    stop_requested: list[int] = []

    def request_stop(signum, frame) -> None:
        if stop_requested:
            raise KeyboardInterrupt
        stop_requested.append(signum)
        print("stop requested: saving after the chunk in progress (signal again to stop now)", flush=True)

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    if symmetry is None:  # the run's own: what its checkpoint was trained with, or off
        symmetry = saved_symmetry(Path(run_dir) / "checkpoint.pt") if resume else NO_SYMMETRY
    trainer = Trainer(run_dir, profile, num_envs, symmetry=symmetry, kickstart_teacher=kickstart_teacher)
    if resume and trainer.checkpoint_path.exists():
        trainer.load()
        print(f"resumed {trainer.checkpoint_path}: {trainer.state}")
    if kickstart_at is not None:
        if trainer.runner.alg.teacher is None:
            raise ValueError("--kickstart-at: this run has no kickstart teacher yet (it is set when PPO starts)")
        trainer.runner.alg.kickstart_iterations = kickstart_at
    if kickstart_settings:
        if trainer.runner.alg.teacher is None:
            raise ValueError("kickstart settings: this run has no kickstart teacher yet (it is set when PPO starts)")
        trainer.runner.alg.kickstart = replace(trainer.runner.alg.kickstart, **kickstart_settings)  # saved with it
    intervention = {}
    if actor_from is not None:  # first: the settings below apply to the adopted actor
        adopted = torch.load(actor_from, map_location="cpu", weights_only=False)
        intervention["actor_from"] = str(actor_from)
        intervention["actor_from_steps"] = trainer.adopt_actor(adopted, actor_weights)
    if exploration_std is not None:
        trainer.set_exploration(*exploration_std)
    if recentre_arms:
        shift = recentre.mean_arm_action(trainer.env, trainer.actor)
        recentre.recentre_arm_actions(trainer.actor, trainer.runner.alg.critic, shift)
        intervention["arm_action_shift"] = [round(float(x), 4) for x in shift]
    if note or intervention:
        trainer.log(intervention=note or "", **intervention)  # every change to a running run is on its record
    deadline = time.monotonic() + minutes * 60
    last_save = time.monotonic()
    try:
        while time.monotonic() < deadline and not stop_requested:
            if trainer.state.phase == "distill":
                remaining = distill_iterations - trainer.state.distill_iterations
                trainer.distill(min(10, remaining), distill_iterations)
                if trainer.state.distill_iterations >= distill_iterations:
                    trainer.save()
                    shutil.copy(trainer.checkpoint_path, trainer.run_dir / "checkpoint_distilled.pt")  # PPO can restart from here
                    trainer.start_ppo()
            else:
                trainer.ppo(chunk)
            if time.monotonic() - last_save > checkpoint_minutes * 60:
                trainer.save()
                last_save = time.monotonic()
    except KeyboardInterrupt:
        print("stopped mid-chunk: the last periodic checkpoint stays", flush=True)
        return trainer
    trainer.save()
    from ulc_teleop.evaluation.report import write_training_curves

    try:
        write_training_curves(trainer.run_dir / "train_log.jsonl", trainer.run_dir / "curves.png")
    except (OSError, ValueError) as error:  # the checkpoint is saved; a plot must not fail the run
        print(f"could not draw the training curves: {error}", flush=True)
    return trainer
