"""Bus latency between two processes on loopback: a ULC command and a 640x480x3 raw frame.

    .venv/bin/python benchmarks/bench_bus.py [--seconds 5]

For each case a receiver process listens on 127.0.0.1 and a sender (this
process) connects and publishes at a fixed rate, with zenoh shared memory off
and then on.  Latency is the receiver's ``time.time()`` once the message is
decoded and validated minus the sender's ``stamp``, taken just before the
message is built -- so it covers building, encoding, transport, decoding and
validation.  Both processes run on one host and share its clock.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ulc_teleop.controller.commands import default_command
from ulc_teleop.transport.bus import Bus, free_local_endpoint
from ulc_teleop.transport.messages import CameraFrame, Command, Message

FRAME = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
WARMUP_S = 1.0


def command(n: int) -> Command:
    now = time.time()
    return Command(values=default_command(), seq=n, stamp=now, operator_stamp=now)


def frame(n: int) -> CameraFrame:
    return CameraFrame.from_image(FRAME, index=n, time=n / 30, stamp=time.time())


@dataclass(frozen=True)
class Case:
    label: str
    topic: str
    rate_hz: float
    build: Callable[[int], Message]


CASES = (
    Case("command (21 x f64)", "cmd", 100.0, command),
    Case("frame 640x480x3 raw", "camera/left", 30.0, frame),
)


def receive(endpoint: str, topic: str, shared_memory: bool, skip: int) -> None:
    """Receiver process: record latencies until stdin closes, then print them as JSON."""
    latencies = []

    def record(message: Message) -> None:
        latencies.append(time.time() - message.stamp)

    with Bus(listen=[endpoint], shared_memory=shared_memory) as bus:
        bus.subscribe(topic, record)
        print("ready", flush=True)
        sys.stdin.read()
        shm_segments = sum("/dev/shm/" in line and ".zenoh" in line for line in Path("/proc/self/maps").read_text().splitlines())
        print(json.dumps({"latencies": latencies[skip:], "dropped": bus.dropped[topic], "shm_segments": shm_segments}))


def run_case(case: Case, shared_memory: bool, seconds: float) -> dict:
    """Publish ``case`` to a fresh receiver process for ``seconds`` after a warm-up."""
    endpoint = free_local_endpoint()
    warmup = int(WARMUP_S * case.rate_hz)
    argv = [sys.executable, __file__, "--receive", case.topic, "--endpoint", endpoint, "--skip", str(warmup)]
    if shared_memory:
        argv.append("--shm")
    child = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("receiver failed to start")
        with Bus(connect=[endpoint], listen=[], shared_memory=shared_memory) as bus:
            sent = publish_at_rate(bus, case, warmup + int(seconds * case.rate_hz))
        out, _ = child.communicate(timeout=30)
    finally:
        child.kill()
    result = json.loads(out)
    result["sent"] = sent - warmup
    return result


def publish_at_rate(bus: Bus, case: Case, count: int) -> int:
    period = 1.0 / case.rate_hz
    deadline = time.perf_counter()
    for n in range(count):
        bus.publish(case.topic, case.build(n))
        deadline += period
        time.sleep(max(0.0, deadline - time.perf_counter()))
    time.sleep(0.2)  # let the last messages land before the receiver stops
    return count


def report(case: Case, shared_memory: bool, result: dict) -> None:
    ms = np.asarray(result["latencies"]) * 1e3
    shm = "on " if shared_memory else "off"
    if ms.size == 0:
        print(f"{case.label:<22} shm {shm}  nothing received")
        return
    p50, p99 = np.percentile(ms, [50, 99])
    print(
        f"{case.label:<22} shm {shm}  {case.rate_hz:5.0f} Hz  p50 {p50:7.3f} ms  p99 {p99:7.3f} ms  max {ms.max():7.3f} ms"
        f"  received {ms.size}/{result['sent']}  dropped {result['dropped']}  shm segments mapped {result['shm_segments']}"
    )
    if shared_memory and result["shm_segments"] == 0:
        print("  shared memory was enabled but the receiver mapped no zenoh segment: this build/host did not use it")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=5.0, help="measured seconds per case (after a 1 s warm-up)")
    parser.add_argument("--receive", help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--skip", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--shm", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.receive:
        receive(args.endpoint, args.receive, args.shm, args.skip)
        return
    for shared_memory in (False, True):
        for case in CASES:
            report(case, shared_memory, run_case(case, shared_memory, args.seconds))


if __name__ == "__main__":
    main()
