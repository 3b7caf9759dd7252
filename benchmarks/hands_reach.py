"""How close the simulated palms get to the operator's targets, with and without palm feedback.

    python benchmarks/hands_reach.py [--controller ulc|baseline] [--settle 3.0]

Runs the console's whole stack in one process (``SimConsole``: loopback bus,
MuJoCo robot node in real time, operator with the placo IK), engages the
hands and, for each palm and each of a few target offsets, moves the target
there over 0.5 s the way a gizmo drag does, waits ``--settle`` seconds and
measures the MuJoCo palm site against the target in the console's robot frame
(where the gizmos are drawn).  Each trial re-engages the hands (the palm
correction starts at zero) after 2 s of standing.  Feedback is switched per
trial on the same operator, so the IK is the same in both columns (limited to
the controller's range).  Also printed: the IK's own distance to what it aims
at, and the size of the correction in use.  Real time: run it on an idle
machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ulc_teleop.ui.console import SIDES, SimConsole

OFFSETS = {"forward+up": (0.10, 0.0, 0.08), "down": (0.05, 0.0, -0.12), "outward": (0.0, 0.10, 0.0), "inward+up": (0.05, -0.08, 0.10)}


def move_target(operator, side: str, start: np.ndarray, goal: np.ndarray, seconds: float = 0.5, steps: int = 12) -> None:
    for a in np.linspace(0.0, 1.0, steps):
        pose = start.copy()
        pose[:3, 3] = (1 - a) * start[:3, 3] + a * goal[:3, 3]
        operator.set_hand_target(side, pose)
        time.sleep(seconds / steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--controller", default="ulc", choices=("ulc", "baseline"))
    parser.add_argument("--settle", type=float, default=3.0)
    parser.add_argument("--port", type=int, default=8765)
    args = parser.parse_args()
    with SimConsole(port=args.port, controller=args.controller) as sim:
        operator = sim.console.operator
        end = time.monotonic() + 30.0
        while (operator.retargeter is None or operator.state is None) and time.monotonic() < end:
            time.sleep(0.1)
        time.sleep(2.0)
        print(f"controller {args.controller}; palm distance to target after {args.settle:.1f} s (cm)")
        print(f"{'palm':6s} {'offset':12s} {'feedback':>9s} {'IK':>5s} {'corr':>5s} {'open loop':>10s} {'IK':>5s}")
        for side in SIDES:
            i = SIDES.index(side)
            for name, offset in OFFSETS.items():
                cells = []
                for feedback in (True, False):
                    operator.palm_feedback = feedback
                    time.sleep(2.0)
                    sim.console.toggle_hands()  # engage: targets start at the palms, no correction
                    start = operator.hand_targets[i].copy()
                    goal = start.copy()
                    goal[:3, 3] += offset
                    move_target(operator, side, start, goal)
                    time.sleep(args.settle)
                    result = operator.retarget_result
                    cells += [100 * np.linalg.norm(sim.palm_in_robot_frame(side) - goal[:3, 3]),
                              100 * result.position_error[i], 100 * np.linalg.norm(result.correction[i])]
                    move_target(operator, side, goal, start)
                    time.sleep(1.0)
                    sim.console.toggle_hands()  # release
                print(f"{side:6s} {name:12s} {cells[0]:9.1f} {cells[1]:5.1f} {cells[2]:5.1f} {cells[3]:10.1f} {cells[4]:5.1f}", flush=True)
        print(f"safety mode at the end: {sim.node.loop.safety.mode.value}")


if __name__ == "__main__":
    main()
