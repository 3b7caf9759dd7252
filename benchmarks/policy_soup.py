"""Average the actor of several checkpoints of one run into one (a uniform "policy soup").

    python benchmarks/policy_soup.py OUT_RUN_DIR CHECKPOINT.pt [CHECKPOINT.pt ...]
    ulc-teleop model policy --run-dir OUT_RUN_DIR --out DIR --name NAME   # then export and evaluate it

PPO moves this run's policy back and forth between nearby solutions from one checkpoint to the
next (results items 51-52: stepping or standing at small sideways speeds, the deepest squat's
walk); the mean of neighbouring checkpoints' weights sits between them.  Every floating-point
tensor of the actor is averaged, the observation normaliser's mean and variance included (it
has seen hundreds of millions of samples: neighbouring checkpoints differ little there); the
last checkpoint gives everything else (critic, optimiser, curriculum, step counts), so the soup
exports with the last one's metadata.  Prints how far each tensor's checkpoints were apart.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="a run directory to write checkpoint.pt into")
    parser.add_argument("checkpoints", type=Path, nargs="+", help="checkpoints of one run, the last one's metadata kept")
    args = parser.parse_args()
    loaded = [torch.load(path, map_location="cpu", weights_only=False) for path in args.checkpoints]
    soup = loaded[-1]
    actors = [checkpoint["ppo"]["actor_state_dict"] for checkpoint in loaded]
    for name, tensor in soup["ppo"]["actor_state_dict"].items():
        if not torch.is_floating_point(tensor) or name.endswith(".count"):
            continue
        stack = torch.stack([actor[name].to(torch.float64) for actor in actors])
        soup["ppo"]["actor_state_dict"][name] = stack.mean(dim=0).to(tensor.dtype)
        print(f"{name:34s} checkpoints up to {float((stack - stack.mean(dim=0)).abs().max()):.4f} from their mean")
    args.out.mkdir(parents=True, exist_ok=True)
    torch.save(soup, args.out / "checkpoint.pt")
    print(f"{args.out / 'checkpoint.pt'}: the mean of {len(loaded)} actors")


if __name__ == "__main__":
    main()
