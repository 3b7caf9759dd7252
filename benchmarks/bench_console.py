"""How fast the browser console shows the robot: its 3D view and its head-camera panel.

    python benchmarks/bench_console.py [--seconds 20] [--controller baseline|ulc] [--scene flat|tabletop]

Runs the whole ``ulc-teleop sim`` process in this one (robot node at real time, rendering the
head cameras, the console) with a websocket client connected as a browser is, which reports its
camera and then drains every batch the server sends.  Printed once a second and summarised:
the 3D view's update rate and the camera panel's frame rate as the console measures them (its
status line), and what reached the client (batches/s, kB/s).
"""

from __future__ import annotations

import argparse
import socket
import threading
import time

import msgspec
import numpy as np
import viser
from websockets.sync.client import connect

from ulc_teleop.ui.console import SimConsole


class DrainingClient:
    """A browser's side of the viser websocket that only listens: every batch is counted, none kept."""

    def __init__(self, url: str):
        self.ws = connect(url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
        self.batches = self.bytes = 0
        # A browser reports its viewport camera first: viser treats the client as connected from then on.
        self.ws.send(msgspec.msgpack.encode(dict(
            type="ViewerCameraMessage", wxyz=[1.0, 0.0, 0.0, 0.0], position=[2.0, -2.0, 1.5], fov=1.0, near=0.01,
            far=100.0, image_height=800, image_width=1280, look_at=[0.0, 0.0, 0.7], up_direction=[0.0, 0.0, 1.0])))
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    def _drain(self) -> None:
        try:
            for raw in self.ws:
                self.batches += 1
                self.bytes += len(raw)
        except Exception:  # noqa: BLE001 -- the connection closed
            pass

    def close(self) -> None:
        self.ws.close()


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--controller", default="baseline", choices=("baseline", "ulc"))
    parser.add_argument("--scene", default="flat", choices=("flat", "tabletop"))
    args = parser.parse_args()
    view, camera, batches, kilobytes = [], [], [], []
    with SimConsole(port=free_port(), controller=args.controller, scene=args.scene) as sim:
        client = DrainingClient(sim.console.url)
        time.sleep(3.0)  # the first frames, the client's scene, the rates' one-second windows
        last_batches, last_bytes, last = client.batches, client.bytes, time.monotonic()
        for second in range(int(args.seconds)):
            time.sleep(1.0)
            now = time.monotonic()
            view.append(sim.console.view.rate)
            camera.append(sim.console.camera_rate)
            batches.append((client.batches - last_batches) / (now - last))
            kilobytes.append((client.bytes - last_bytes) / (now - last) / 1e3)
            last_batches, last_bytes, last = client.batches, client.bytes, now
            print(f"t={second + 1:3d} s  3D view {view[-1]:5.1f} Hz  camera {camera[-1]:5.1f} fps  "
                  f"client {batches[-1]:5.1f} batches/s {kilobytes[-1]:7.1f} kB/s", flush=True)
        client.close()
    print(f"console ({args.controller}, {args.scene}), {len(view)} s with one client:")
    for name, values, unit in (("3D view", view, "Hz"), ("camera panel", camera, "fps"),
                               ("client batches", batches, "/s"), ("client traffic", kilobytes, "kB/s")):
        print(f"  {name:15s} median {np.median(values):7.1f} {unit}  min {np.min(values):7.1f}  max {np.max(values):7.1f}")


if __name__ == "__main__":
    main()
