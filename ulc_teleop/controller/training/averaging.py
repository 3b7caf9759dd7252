"""Averages of actor weights: a running one kept by the trainer, and the mean of saved checkpoints.

PPO moves this run's policy back and forth between nearby solutions from one
checkpoint to the next (docs/results.md items 51-53: stepping or standing at
small sideways speeds, the deepest squat's walk); the mean of neighbouring
checkpoints' actors sits between them and fell far less than any of them
(item 53, ``ulc_g1_v9``).  :class:`ActorAverage` keeps that mean as training
goes, an exponential moving average over env steps, so every checkpoint can
export it.  Every floating-point tensor of the actor is averaged, the
observation normaliser's mean and spread included; its sample count is not
(it is the latest one's).
"""

from __future__ import annotations

import contextlib
import math

import torch

from ulc_teleop.controller.training.config import ACTOR_AVERAGE_HORIZON_STEPS


def averaged(name: str, tensor: torch.Tensor) -> bool:
    """Whether a state-dict entry is averaged (floating point, not a normaliser's sample count)."""
    return torch.is_floating_point(tensor) and not name.endswith(".count")


def mean_of(states: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The uniform mean of several actors' state dicts (a "policy soup"); the last gives what is not averaged."""
    mean = dict(states[-1])
    for name, tensor in states[-1].items():
        if averaged(name, tensor):
            mean[name] = torch.stack([state[name].to(torch.float64) for state in states]).mean(dim=0).to(tensor.dtype)
    return mean


def checkpoint_actors(checkpoints: list[dict], weights: str = "last") -> list[dict[str, torch.Tensor]]:
    """Each checkpoint's actor: ``"last"``, the weights PPO last updated, or ``"average"``, its
    running average (what every policy from ``ulc_g1_v10`` on shipped)."""
    if weights == "average":
        missing = [i for i, checkpoint in enumerate(checkpoints) if "actor_average" not in checkpoint]
        if missing:
            raise ValueError(f"checkpoints {missing} keep no running average; average their last weights instead")
        return [checkpoint["actor_average"]["weights"] for checkpoint in checkpoints]
    if weights == "last":
        return [checkpoint["ppo"]["actor_state_dict"] for checkpoint in checkpoints]
    raise ValueError(f"weights must be 'last' or 'average', not {weights!r}")


def soup_checkpoint(checkpoints: list[dict], weights: str = "last") -> dict:
    """A checkpoint whose actor is the mean of ``checkpoints``' actors (``mean_of`` over
    ``checkpoint_actors``).  The last checkpoint gives everything else (critic, optimiser,
    curriculum, step counts); the soup is both its actor and its running average, so it exports
    whichever is asked for, and ``"soup"`` names the steps it is the mean of, for the export's
    metadata."""
    mean = mean_of(checkpoint_actors(checkpoints, weights))
    soup = dict(checkpoints[-1])
    soup["ppo"] = {**checkpoints[-1]["ppo"], "actor_state_dict": mean}
    soup["actor_average"] = ActorAverage(mean, ACTOR_AVERAGE_HORIZON_STEPS).state_dict()
    soup["soup"] = {"steps": [int(checkpoint["run"]["env_steps"]) for checkpoint in checkpoints], "weights": weights}
    return soup


class ActorAverage:
    """An exponential moving average of an actor's weights with a time constant of ``horizon_steps`` env steps.

    A uniform mean over the last 2·horizon steps has the same mean age: the
    horizon of 10 M steps matches ``ulc_g1_v9``'s five checkpoints over 20 M.
    """

    def __init__(self, state: dict[str, torch.Tensor], horizon_steps: float):
        if not horizon_steps > 0:
            raise ValueError(f"the average's horizon must be a positive number of env steps, not {horizon_steps}")
        self.horizon_steps = float(horizon_steps)
        self.weights = {name: tensor.detach().clone() for name, tensor in state.items()}

    def update(self, state: dict[str, torch.Tensor], env_steps: int) -> None:
        """Fold in the actor as it is after ``env_steps`` more steps of training."""
        keep = math.exp(-env_steps / self.horizon_steps)
        with torch.no_grad():
            for name, tensor in state.items():
                if averaged(name, tensor):
                    self.weights[name].mul_(keep).add_(tensor.detach(), alpha=1.0 - keep)
                else:
                    self.weights[name].copy_(tensor)

    def state_dict(self) -> dict:
        return {"horizon_steps": self.horizon_steps, "weights": self.weights}

    @classmethod
    def from_state_dict(cls, saved: dict) -> ActorAverage:
        return cls(saved["weights"], saved["horizon_steps"])

    @contextlib.contextmanager
    def swapped_into(self, actor: torch.nn.Module):
        """``actor`` holds the averaged weights inside the block and its own again after it."""
        own = {name: tensor.detach().clone() for name, tensor in actor.state_dict().items()}
        actor.load_state_dict(self.weights)
        try:
            yield actor
        finally:
            actor.load_state_dict(own)
