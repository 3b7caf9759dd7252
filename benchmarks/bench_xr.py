"""Latency of the VR headset path: a WebXR frame over the websocket to the ULC command it moves.

    python benchmarks/bench_xr.py [--seconds 10]

A websocket client plays a headset: 30 frames a second, both grips squeezed,
the right controller circling 10 cm in front of it.  The server maps each
frame onto the console's operator (real placo IK, a standing robot's state on
the loopback bus) and the operator's 50 Hz loop publishes commands.  Printed:
the operator's own latency bookkeeping (frame arrival -> its retarget solve
done, and -> the command sent), the IK solve time, and how many frames a second
the server applied.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import time

from websockets.asyncio.client import connect

from ulc_teleop.retarget import Retargeter
from ulc_teleop.transport import messages as M
from ulc_teleop.transport.bus import Bus
from ulc_teleop.ui.operator import Operator
from ulc_teleop.ui.xr import SQUEEZE, XrServer, XrTeleop

FRAME_PERIOD = 1.0 / 30.0


def headset_frame(seq: int, t: float) -> str:
    buttons = [0.0] * 6
    buttons[SQUEEZE] = 1.0
    right = [0.2, 1.1 + 0.1 * math.sin(2 * t), -0.3 - 0.1 * math.cos(2 * t), 1.0, 0.0, 0.0, 0.0]
    return json.dumps({"seq": seq, "head": [0.0, 1.6, 0.0, 1.0, 0.0, 0.0, 0.0],
                       "left": {"grip": [-0.2, 1.1, -0.3, 1.0, 0.0, 0.0, 0.0], "buttons": buttons, "axes": [0.0] * 4},
                       "right": {"grip": right, "buttons": buttons, "axes": [0.0] * 4}})


async def play(url: str, seconds: float, bus: Bus, operator: Operator) -> bool:
    """Stream the frames; whether the hands were following at the end."""
    async with connect(url) as ws:
        start, seq = time.monotonic(), 0
        while (elapsed := time.monotonic() - start) < seconds:
            bus.publish("state", M.RobotState.at_rest(time.time()))  # fresh, so the palm feedback runs as with a robot
            seq += 1
            await ws.send(headset_frame(seq, elapsed))
            await asyncio.sleep(FRAME_PERIOD)
        return operator.hands_engaged


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    with Bus() as bus:
        operator = Operator(bus, retargeter_factory=Retargeter)
        operator.load_retargeter()
        bus.publish("state", M.RobotState.at_rest(time.time()))
        teleop = XrTeleop(operator)
        server = XrServer(bus, teleop, port=0).start()
        operator.start()
        try:
            following = asyncio.run(play(server.websocket_url, args.seconds, bus, operator))
        finally:
            server.close()
            operator.stop()
    latency = operator.latency
    print(f"VR frames applied: {teleop.frames} in {args.seconds:.0f} s ({teleop.frames / args.seconds:.1f}/s), "
          f"hands following: {following}")
    print(f"  frame -> retarget solved  {latency.input_to_retarget * 1e3:6.1f} ms (the operator's running average)")
    print(f"  frame -> command sent     {latency.input_to_command * 1e3:6.1f} ms")
    print(f"  IK solve per tick         {latency.retarget_solve * 1e3:6.1f} ms")


if __name__ == "__main__":
    main()
