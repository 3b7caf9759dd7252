"""Average the actor of several checkpoints of one run into one (a uniform "policy soup").

    python benchmarks/policy_soup.py OUT_RUN_DIR CHECKPOINT.pt [CHECKPOINT.pt ...]
    ulc-teleop model policy --run-dir OUT_RUN_DIR --out DIR --name NAME   # then export and evaluate it

The mean of neighbouring checkpoints' actors (``averaging.mean_of``; why: ``averaging``'s
docstring); the last checkpoint gives everything else (critic, optimiser, curriculum, step
counts), so the soup exports with the last one's metadata, and its running average is the soup
too.  Prints how far each tensor's checkpoints were apart.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from ulc_teleop.controller.training.averaging import ActorAverage, averaged, mean_of
from ulc_teleop.controller.training.config import ACTOR_AVERAGE_HORIZON_STEPS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="a run directory to write checkpoint.pt into")
    parser.add_argument("checkpoints", type=Path, nargs="+", help="checkpoints of one run, the last one's metadata kept")
    args = parser.parse_args()
    loaded = [torch.load(path, map_location="cpu", weights_only=False) for path in args.checkpoints]
    soup = loaded[-1]
    actors = [checkpoint["ppo"]["actor_state_dict"] for checkpoint in loaded]
    mean = mean_of(actors)
    for name, tensor in mean.items():
        if averaged(name, tensor):
            spread = max(float((actor[name].to(torch.float64) - tensor).abs().max()) for actor in actors)
            print(f"{name:34s} checkpoints up to {spread:.4f} from their mean")
    soup["ppo"]["actor_state_dict"] = mean
    soup["actor_average"] = ActorAverage(mean, ACTOR_AVERAGE_HORIZON_STEPS).state_dict()  # exports the soup either way
    args.out.mkdir(parents=True, exist_ok=True)
    torch.save(soup, args.out / "checkpoint.pt")
    print(f"{args.out / 'checkpoint.pt'}: the mean of {len(loaded)} actors")

if __name__ == "__main__":
    main()
