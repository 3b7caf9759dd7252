"""Where a PPO iteration of the cpu profile spends its time, and how fast this machine multiplies matrices.

    python benchmarks/bench_ppo.py [--checkpoint training_runs/ulc_cpu_v2/checkpoint.pt] [--iterations 3] [--busy]

Prints the machine's float32 matmul rate (1 and 2 threads), the arithmetic of one
PPO update for the checkpoint's networks (every linear layer, forward and
backward, over all epochs' minibatches; a mirror-averaged actor runs twice per
sample), the update's measured time against that floor, and the iteration's
collection time.  Between sessions the run's throughput has moved by 3× with the
code unchanged (docs/results.md items 63 and 67); this tells a slower machine
from slower code in a minute.  Run it with nothing beside it, or with ``--busy``: a
single-thread busy loop beside the iterations, as an evaluation beside training, where
how long torch's OpenMP threads spin at a barrier (``GOMP_SPINCOUNT``, read when torch loads)
decides how much is lost (README, "Measured here").
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import torch

from ulc_teleop.controller.training.symmetry import MirrorAveragedMLPModel
from ulc_teleop.controller.training.trainer import probe_trainer, saved_symmetry


def matmul_gflops(threads: int, size: int = 2048, repeats: int = 10) -> float:
    torch.set_num_threads(threads)
    a = torch.randn(size, size)
    a @ a
    start = time.perf_counter()
    for _ in range(repeats):
        a @ a
    return repeats * 2 * size**3 / (time.perf_counter() - start) / 1e9


def linear_macs(model: torch.nn.Module) -> int:
    """Multiply-accumulates of one sample through every linear layer of ``model``."""
    return sum(layer.in_features * layer.out_features for layer in model.modules() if isinstance(layer, torch.nn.Linear))


def update_gflop(trainer) -> float:
    """Forward (2 FLOPs per MAC) and backward (twice the forward) of actor and critic over one update's samples."""
    alg, cfg = trainer.runner.alg, trainer.cfg
    samples = cfg["num_steps_per_env"] * trainer.env.num_envs * cfg["algorithm"]["num_learning_epochs"]
    actor_passes = 2 if isinstance(alg.actor, MirrorAveragedMLPModel) else 1
    macs = actor_passes * linear_macs(alg.actor) + linear_macs(alg.critic)
    return samples * macs * 2 * 3 / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=Path("training_runs/ulc_cpu_v2/checkpoint.pt"))
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--busy", action="store_true", help="iterate beside a busy single-thread process")
    args = parser.parse_args()
    rates = {threads: matmul_gflops(threads) for threads in (1, 2)}
    print(f"float32 matmul 2048²: {rates[1]:.1f} GFLOP/s on 1 thread, {rates[2]:.1f} on 2")
    with probe_trainer(args.checkpoint, num_envs=256, symmetry=saved_symmetry(args.checkpoint)) as trainer:
        alg, update_seconds = trainer.runner.alg, []
        update = alg.update

        def timed_update():
            start = time.perf_counter()
            losses = update()
            update_seconds.append(time.perf_counter() - start)
            return losses

        alg.update = timed_update
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.busy else None
        try:
            trainer.ppo(1)  # warm-up, and past the critic's warm-up
            update_seconds.clear()
            start = time.perf_counter()
            trainer.ppo(args.iterations)
            per_iteration = (time.perf_counter() - start) / args.iterations
        finally:
            if busy is not None:
                busy.kill()
    gflop, update_mean = update_gflop(trainer), sum(update_seconds) / len(update_seconds)
    steps = trainer.cfg["num_steps_per_env"] * trainer.env.num_envs
    print(f"PPO iteration ({steps:,} env steps{', beside a busy process' if args.busy else ''}): {per_iteration:.2f} s, {steps / per_iteration:,.0f} env steps/s")
    print(f"  update: {update_mean:.2f} s for {gflop:.0f} GFLOP in linear layers, {gflop / update_mean:.1f} GFLOP/s "
          f"(at the 2-thread matmul rate: {gflop / rates[2]:.2f} s)")
    print(f"  collection and the rest: {per_iteration - update_mean:.2f} s")


if __name__ == "__main__":
    main()
