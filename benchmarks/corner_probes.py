"""Hold commands at the corners of a ULC policy's trained box and count falls.

    python benchmarks/corner_probes.py [--policy PATH] [--probes 6] [--raw-arms]

Over the whole command space the runtime clamps nearly every height, torso and
arm field onto an end of the range the policy was trained on, so what the
whole-space evaluation asks is mostly "can it hold a corner of its box".  Each
probe starts standing, ramps one command in over 1 s and holds it to 5 s, in
the evaluation's MuJoCo G1, one env per probe.  A group's fields are each at a
random end of their trained range; "walk" adds a velocity drawn over the whole
range.  The arms' deviation is passed through the runtime's
``limit_arm_excursion`` unless ``--raw-arms``; the last rows scale the
all-corner arms by fixed factors with no limit, to show where falls start.
"""

from __future__ import annotations

import argparse

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.ulc_policy import ARM_EXCURSION_LIMIT, limit_arm_excursion
from ulc_teleop.evaluation.harness import CONTROL_DT, VectorEnv
from ulc_teleop.evaluation.metrics import fallen
from ulc_teleop.sim_runner import make_controller

GROUPS = {"height": slice(C.HEIGHT, C.HEIGHT + 1), "torso": C.TORSO, "arms": C.ARMS, "torso+arms": slice(C.TORSO.start, C.DIM),
          "all": slice(C.HEIGHT, C.DIM)}
ARM_SCALES = (1.0, 0.75, 0.577)
SECONDS, RAMP_SECONDS = 5.0, 1.0


def corner(rng, low, high, fields: slice, walk: bool) -> np.ndarray:
    command = C.default_command()
    idx = np.arange(C.DIM)[fields]
    command[idx] = np.where(rng.random(len(idx)) < 0.5, low[idx], high[idx])
    if walk:
        command[C.VELOCITY] = rng.uniform(C.LOWER[C.VELOCITY], C.UPPER[C.VELOCITY])
    return command


def unlimited(policy: str | None):
    """The controller with its arm limit off: the probes apply it themselves where wanted."""
    controller = make_controller("ulc", policy)
    controller.arm_excursion_limit = np.inf
    return controller


def run(policy: str | None, probes: int, raw_arms: bool) -> None:
    factory = lambda: unlimited(policy)  # noqa: E731
    controller = factory()
    low, high = controller.trained_low, controller.trained_high
    rng = np.random.default_rng(0)
    rows: list[tuple[str, np.ndarray]] = []
    for name, fields in GROUPS.items():
        for walk in (False, True):
            rows += [(f"{name}{' walk' if walk else ''}", corner(rng, low, high, fields, walk)) for _ in range(probes)]
    for scale in ARM_SCALES:
        for _ in range(probes):
            command = corner(rng, low, high, GROUPS["all"], walk=True)
            command[C.ARMS] = C.DEFAULT[C.ARMS] + scale * (command[C.ARMS] - C.DEFAULT[C.ARMS])
            rows.append((f"all walk, arms x{scale} (no limit)", command))
    names = np.array([name for name, _ in rows])
    commands = np.array([command for _, command in rows])
    if not raw_arms:
        limited = ~np.char.endswith(names, "(no limit)")
        commands[limited] = limit_arm_excursion(commands[limited], low, high)
    env = VectorEnv(factory, len(commands))
    fell = np.zeros(len(commands), dtype=bool)
    try:
        env.reset()
        ramp = int(round(RAMP_SECONDS / CONTROL_DT))
        for step in range(1, int(round(SECONDS / CONTROL_DT)) + 1):
            share = min(1.0, step / ramp)
            fell |= fallen(env.step(C.DEFAULT + share * (commands - C.DEFAULT)))
    finally:
        env.close()
    print(f"policy {controller.policy_version}: falls within {SECONDS:.0f} s"
          f" ({'raw' if raw_arms else 'limited'} arm corners, limit {ARM_EXCURSION_LIMIT:.3f})")
    for name in dict.fromkeys(names):
        sel = names == name
        print(f"  {name:34s} {fell[sel].sum()}/{sel.sum()}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default=None, help="an exported ONNX (default: the newest shipped policy)")
    parser.add_argument("--probes", type=int, default=6, help="probes per row")
    parser.add_argument("--raw-arms", action="store_true", help="arms at their ends without the runtime's limit")
    args = parser.parse_args()
    run(args.policy, args.probes, args.raw_arms)


if __name__ == "__main__":
    main()
