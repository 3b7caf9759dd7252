"""Average the actor of several checkpoints of one run into one (a uniform "policy soup").

    python benchmarks/policy_soup.py OUT_RUN_DIR CHECKPOINT.pt [CHECKPOINT.pt ...] [--weights average|last]
    ulc-teleop model policy --run-dir OUT_RUN_DIR --out DIR --name NAME   # then export and evaluate it

The mean of neighbouring checkpoints' actors (``averaging.soup_checkpoint``; why:
``averaging``'s docstring); the last checkpoint gives everything else (critic, optimiser,
curriculum, step counts), so the soup exports with the last one's metadata plus the steps it
is the mean of, and its running average is the soup too.  ``--weights`` picks what each
checkpoint gives: the weights PPO last updated (default, how ``ulc_g1_v9`` was made) or its
running average (what every policy from ``ulc_g1_v10`` on shipped), so a soup can join
points of a run sessions apart (``ulc_g1_v12``).  Prints how far each tensor's checkpoints
were apart.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from ulc_teleop.controller.training.averaging import averaged, checkpoint_actors, soup_checkpoint
from ulc_teleop.controller.training.config import ACTOR_WEIGHTS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="a run directory to write checkpoint.pt into")
    parser.add_argument("checkpoints", type=Path, nargs="+", help="checkpoints of one run, the last one's metadata kept")
    parser.add_argument("--weights", default="last", choices=ACTOR_WEIGHTS,
                        help="each checkpoint's last PPO weights (default) or its running average")
    args = parser.parse_args()
    loaded = [torch.load(path, map_location="cpu", weights_only=False) for path in args.checkpoints]
    try:
        soup = soup_checkpoint(loaded, args.weights)
    except ValueError as error:
        parser.error(str(error))
    mean, actors = soup["ppo"]["actor_state_dict"], checkpoint_actors(loaded, args.weights)
    for name, tensor in mean.items():
        if averaged(name, tensor):
            spread = max(float((actor[name].to(torch.float64) - tensor).abs().max()) for actor in actors)
            print(f"{name:34s} checkpoints up to {spread:.4f} from their mean")
    args.out.mkdir(parents=True, exist_ok=True)
    torch.save(soup, args.out / "checkpoint.pt")
    print(f"{args.out / 'checkpoint.pt'}: the mean of {len(loaded)} actors ({args.weights} weights) at steps {soup['soup']['steps']}")


if __name__ == "__main__":
    main()
