"""Cost of the real-robot path per control tick, over real cyclonedds on loopback.

    python benchmarks/bench_dds.py [--ticks 500]

The MuJoCo G1 runs behind Unitree DDS (``SimBridge``, real time); the backend
connects to it and, per tick, builds and writes one ``rt/lowcmd`` (29 motors,
CRC) and takes and converts the newest ``rt/lowstate``.  Printed: the median
and p99 time of each.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ulc_teleop.robots.base import LowCmd
from ulc_teleop.robots.g1.joints import G1_JOINTS
from ulc_teleop.robots.mujoco_backend import MujocoG1
from ulc_teleop.robots.unitree.backend import DdsConfig, UnitreeG1
from ulc_teleop.robots.unitree.sim_bridge import SimBridge


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=500)
    args = parser.parse_args()
    config = DdsConfig(domain_id=91)
    sim = MujocoG1(realtime=True)
    sim.connect()
    send, read = [], []
    with SimBridge(sim, config) as bridge:
        robot = UnitreeG1(config)
        robot.connect()
        command = LowCmd.hold(G1_JOINTS.default)
        for _ in range(args.ticks):
            robot.step(0.02)
            start = time.perf_counter()
            robot.read_state()
            read.append(time.perf_counter() - start)
            start = time.perf_counter()
            robot.send_command(command)
            send.append(time.perf_counter() - start)
        robot.disconnect()
        applied, rejected = bridge.applied, bridge.rejected
    sim.disconnect()
    for name, values in (("send_command (fill + CRC + write)", send), ("read_state (take + convert + torso IMU)", read)):
        ms = np.array(values) * 1e3
        print(f"{name:36s} median {np.median(ms):.3f} ms, p99 {np.percentile(ms, 99):.3f} ms")
    print(f"{applied} commands applied by the stand-in, {rejected} rejected")


if __name__ == "__main__":
    main()
