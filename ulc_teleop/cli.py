"""The ``ulc-teleop`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NOT_BUILT_EXIT = 2


def _not_built(name: str):
    def run(_args) -> int:
        print(f"ulc-teleop {name}: not built yet", file=sys.stderr)
        return NOT_BUILT_EXIT

    return run


def _cmd_model_export(args) -> int:
    from ulc_teleop.robots.g1.export import export_model

    for path in export_model(Path(args.dir), collision=args.collision):
        print(path)
    return 0


def _cmd_sim(args) -> int:
    if not args.headless:
        print("ulc-teleop sim: the browser console is not built yet; use --headless", file=sys.stderr)
        return NOT_BUILT_EXIT
    from ulc_teleop.sim_runner import run_headless

    return run_headless(seconds=args.seconds, scene=args.scene, controller=args.controller, realtime=args.realtime)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ulc-teleop", description="Teleoperate a Unitree G1 with the ULC controller and record LeRobot datasets.")
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("sim", help="run the simulated G1 (browser console, or --headless)")
    sim.add_argument("--headless", action="store_true", help="no UI: run the sim and print a status line per second")
    sim.add_argument("--seconds", type=float, default=10.0, help="headless run length in sim seconds")
    sim.add_argument("--scene", default="flat", choices=("flat", "tabletop"))
    sim.add_argument("--controller", default="baseline", choices=("hold", "baseline", "ulc"))
    sim.add_argument("--realtime", action="store_true", help="pace the headless sim to wall-clock time")
    sim.add_argument("--port", type=int, default=8080)
    sim.add_argument("--host", default="127.0.0.1")
    sim.set_defaults(func=_cmd_sim)

    model = sub.add_parser("model", help="the generated G1 model files")
    model_sub = model.add_subparsers(dest="model_command", required=True)
    export = model_sub.add_parser("export", help="write g1.xml (MJCF) and g1.urdf into DIR")
    export.add_argument("dir")
    export.add_argument("--collision", default="full", choices=("training", "full"))
    export.set_defaults(func=_cmd_model_export)

    for name, text in (
        ("record", "record LeRobot episodes from the bus"),
        ("replay", "replay a recorded episode"),
        ("task", "run a headless scripted task that records episodes"),
        ("train", "train the ULC policy"),
        ("eval", "evaluate a controller's tracking accuracy"),
        ("real", "drive the real G1 over Unitree DDS"),
    ):
        sub.add_parser(name, help=f"{text} (not built yet)").set_defaults(func=_not_built(name))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
