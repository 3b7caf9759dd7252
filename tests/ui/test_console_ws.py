"""The console end to end, with a Python client speaking viser's browser protocol.

A real :class:`~ulc_teleop.ui.console.SimConsole` (loopback bus, robot node at
real time, viser server on a free port) and a websocket client that sends what
the browser sends -- msgpack dicts ``{"type": <message class>, ...fields}`` over
a ``viser-v<version>`` subprotocol -- and decodes what the server broadcasts
(zstd-compressed msgpack batches, ``viser.infra._infra._message_producer``).
The client drags a wrist gizmo, walks with keys, hold buttons and Space, hits
the e-stop and re-arms; the test checks the ``cmd`` stream on the bus and what
the simulated robot did.
"""

from __future__ import annotations

import socket
import threading
import time
from collections import deque

import msgspec
import numpy as np
import pytest
import viser
import zstandard
from websockets.sync.client import connect

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.frames import yaw_of
from ulc_teleop.controller.safety import Mode
from ulc_teleop.robots.g1.joints import ARM_JOINTS
from ulc_teleop.ui.console import SimConsole

pytestmark = pytest.mark.timeout(60)

VX = C.index("vx")
LEFT_ARM = slice(C.ARMS.start, C.ARMS.start + 7)
RIGHT_ARM = slice(C.ARMS.start + 7, C.DIM)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def wait_until(condition, timeout: float, poll: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(poll)
    return condition()


def in_pelvis_frame(sim, body: str) -> np.ndarray:
    model, data = sim.robot.model, sim.robot.data
    pelvis, target = model.body("pelvis").id, model.body(body).id
    return data.xmat[pelvis].reshape(3, 3).T @ (data.xpos[target] - data.xpos[pelvis])


class ViserClient:
    """The browser's side of the viser websocket, enough to click, hold, press hotkeys and drag gizmos."""

    def __init__(self, url: str):
        self.ws = connect(url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
        self.messages: list[dict] = []
        self._lock = threading.Lock()
        self._zstd = zstandard.ZstdDecompressor()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        # A browser reports its camera first; viser counts the client as connected (callbacks fire) from then on.
        self.send(type="ViewerCameraMessage", wxyz=[1.0, 0.0, 0.0, 0.0], position=[2.0, -2.0, 1.5], fov=1.0, near=0.01,
                  far=100.0, image_height=800, image_width=1280, look_at=[0.0, 0.0, 0.7], up_direction=[0.0, 0.0, 1.0])

    def _read(self) -> None:
        try:
            for raw in self.ws:
                inner_size, packed_size = int.from_bytes(raw[0:8], "little"), int.from_bytes(raw[8:16], "little")
                batch = msgspec.msgpack.decode(self._zstd.decompress(raw[16:16 + packed_size], max_output_size=inner_size))
                with self._lock:
                    self.messages.extend(batch["messages"])
        except Exception:  # noqa: BLE001 -- closed
            pass

    def find(self, predicate, timeout: float = 10.0) -> dict:
        def search():
            with self._lock:
                return next((m for m in reversed(self.messages) if predicate(m)), None)

        message = wait_until(search, timeout)
        assert message is not None, "expected message never arrived"
        return message

    def gui(self, label: str) -> str:
        """uuid of the GUI element whose label starts with ``label``."""
        def labelled(m: dict) -> bool:
            return m["type"].startswith("Gui") and str((m.get("props") or {}).get("label", "")).startswith(label)

        return self.find(labelled)["uuid"]

    def command(self, label: str) -> str:
        return self.find(lambda m: m["type"] == "RegisterCommandMessage" and m["props"]["label"] == label)["uuid"]

    def send(self, **message) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def click(self, uuid: str) -> None:
        self.send(type="GuiUpdateMessage", uuid=uuid, updates={"value": True})

    def choose(self, uuid: str, option: str) -> None:
        self.send(type="GuiUpdateMessage", uuid=uuid, updates={"value": option})

    def hotkey(self, label: str) -> None:
        self.send(type="CommandTriggerMessage", uuid=self.command(label))

    def hold(self, uuid: str, seconds: float, hz: float = 20.0) -> None:
        """Press and hold a button: the browser repeats GuiButtonHoldMessage at the registered rate."""
        for _ in range(int(seconds * hz)):
            self.send(type="GuiButtonHoldMessage", uuid=uuid, frequency=hz)
            time.sleep(1.0 / hz)

    def drag(self, name: str, wxyz, positions, period: float = 0.04) -> None:
        self.send(type="TransformControlsDragStartMessage", name=name, owner="")
        for position in positions:
            self.send(type="TransformControlsUpdateMessage", name=name, wxyz=list(map(float, wxyz)),
                      position=list(map(float, position)), owner="")
            time.sleep(period)
        self.send(type="TransformControlsDragEndMessage", name=name, owner="")

    def close(self) -> None:
        self.ws.close()


@pytest.fixture
def sim():
    with SimConsole(port=free_port(), controller="baseline", scene="flat") as session:
        yield session


@pytest.fixture
def client(sim):
    browser = ViserClient(sim.console.url)
    yield browser
    browser.close()


@pytest.fixture
def client_ulc():
    with SimConsole(port=free_port(), controller="ulc", scene="flat") as session:
        browser = ViserClient(session.console.url)
        yield session, browser
        browser.close()


def test_console_drives_robot_over_websocket(sim, client):
    commands: deque = deque(maxlen=500)
    safety: list = []
    sim.bus.subscribe("cmd", commands.append)
    sim.bus.subscribe("safety", safety.append)
    latest = lambda: commands[-1].values  # noqa: E731
    assert wait_until(lambda: len(commands) > 5 and sim.console.operator.state is not None, 10.0), "no command stream"
    assert wait_until(lambda: sim.console.operator.retargeter is not None, 15.0), sim.console.operator.retargeter_error

    # ---- hands: engage (gizmos jump to the palms), drag the left one up and forward ----------------
    hands = client.gui("Engage hands")
    client.click(hands)
    name = "/robot_frame/left_palm"
    start = np.array(client.find(lambda m: m["type"] == "SetPositionMessage" and m["name"] == name)["position"])
    wxyz = client.find(lambda m: m["type"] == "SetOrientationMessage" and m["name"] == name)["wxyz"]
    assert wait_until(lambda: sim.console.operator.hands_engaged, 5.0)
    time.sleep(0.3)
    before = latest().copy()
    wrist_before = in_pelvis_frame(sim, "left_wrist_yaw_link")
    arm_before = sim.robot.read_state().q[ARM_JOINTS][:7]
    shift = np.array([0.15, 0.0, 0.10])  # forward and up, robot frame
    client.drag(name, wxyz, np.linspace(start, start + shift, 15))
    time.sleep(1.5)
    after = latest().copy()
    result = sim.console.operator.retarget_result
    assert result.position_error.max() < 0.03, f"IK palm errors {result.position_error} m"  # right palm held too
    left_change = np.linalg.norm(after[LEFT_ARM] - before[LEFT_ARM])
    assert left_change > 0.3, "left arm command did not follow the gizmo"
    assert after[C.index("left_shoulder_pitch_joint")] < before[C.index("left_shoulder_pitch_joint")] - 0.2  # raised forward
    # whole-body IK: the right arm only compensates the torso's motion to keep its palm where it was
    assert np.linalg.norm(after[RIGHT_ARM] - before[RIGHT_ARM]) < 0.5 * left_change
    # the simulated arm followed the command (PD sag aside) and the hand moved toward the target (relative
    # to the pelvis, so sway does not count; the baseline controller does not realise the IK's hip and
    # torso motion, so the hand gets part of the way)
    arm_after = sim.robot.read_state().q[ARM_JOINTS][:7]
    assert np.linalg.norm(arm_after - after[LEFT_ARM]) < 0.5 * np.linalg.norm(arm_before - after[LEFT_ARM])
    moved = (in_pelvis_frame(sim, "left_wrist_yaw_link") - wrist_before) @ (shift / np.linalg.norm(shift))
    assert moved > 0.04, f"simulated wrist moved only {moved:.3f} m toward the target"
    client.click(hands)  # release
    assert wait_until(lambda: not sim.console.operator.hands_engaged, 5.0)

    # ---- keys: three presses of W step vx to 0.3, then it decays to 0 without presses --------------
    for _ in range(3):
        client.hotkey("walk forward")
        time.sleep(0.03)
    assert wait_until(lambda: latest()[VX] >= 0.299, 2.0), f"vx {latest()[VX]}"
    peak = time.monotonic()
    assert wait_until(lambda: latest()[VX] == 0.0, 3.0), f"vx did not decay: {latest()[VX]}"
    assert time.monotonic() - peak > 0.5, "decayed before the key grace period"

    # ---- hold button: Forward walks the robot --------------------------------------------------------
    base0, yaw0 = sim.robot.sim.base_position(), float(yaw_of(sim.robot.sim.base_quaternion()))
    client.hold(client.gui("Forward"), seconds=3.0)
    assert abs(latest()[VX] - 0.4) < 1e-9
    assert wait_until(lambda: latest()[VX] == 0.0, 1.5), "vx did not drop after releasing the hold button"
    moved = sim.robot.sim.base_position() - base0
    forward = moved[0] * np.cos(yaw0) + moved[1] * np.sin(yaw0)
    assert forward > 0.3, f"robot walked only {forward:.2f} m forward"  # ~0.4-0.9 m; less when the CPU is busy

    # ---- Space stops at once --------------------------------------------------------------------------
    for _ in range(5):
        client.hotkey("walk forward")
    assert wait_until(lambda: latest()[VX] >= 0.2, 2.0)
    client.hotkey("stop walking")
    t0 = time.monotonic()
    assert wait_until(lambda: latest()[VX] == 0.0, 1.0)
    assert time.monotonic() - t0 < 0.8

    # ---- e-stop: safety event on the bus, robot damps, the panel says so; re-arm ----------------------
    height0 = sim.robot.sim.base_position()[2]
    client.click(client.gui("EMERGENCY STOP"))
    event = wait_until(lambda: next((e for e in safety if e.kind == "estop"), None), 3.0)
    assert event is not None and event.mode == "damp"
    assert sim.node.loop.safety.mode is Mode.DAMP
    assert wait_until(lambda: height0 - sim.robot.sim.base_position()[2] > 0.05, 3.0), "robot did not sink when damped"
    client.find(lambda m: m["type"] == "GuiUpdateMessage" and "DAMP" in str(m["updates"].get("_markdown", "")), timeout=3.0)
    client.choose(client.gui("robot"), "Re-arm")
    assert wait_until(lambda: any(e.kind == "rearm" for e in safety), 3.0)
    assert sim.node.loop.safety.mode is Mode.RUN

    # the stream kept flowing at ~50 Hz with increasing sequence numbers
    seqs = [c.seq for c in commands]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)


def test_cli_sim_serves_the_console_and_stops_on_ctrl_c():
    import signal
    import subprocess
    import sys
    import urllib.request

    port = free_port()
    process = subprocess.Popen([sys.executable, "-m", "ulc_teleop.cli", "sim", "--port", str(port)],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url = None
        deadline = time.monotonic() + 30.0
        while url is None and time.monotonic() < deadline:
            line = process.stdout.readline()
            if line.startswith("ULC teleop console: "):
                url = line.split(": ", 1)[1].split()[0]
        assert url == f"http://127.0.0.1:{port}", "console URL not printed"
        with urllib.request.urlopen(url, timeout=10) as response:
            assert response.status == 200 and b"<html" in response.read(2000).lower()
        browser = ViserClient(url)  # the GUI is there and the robot streams into it
        browser.gui("EMERGENCY STOP")
        browser.find(lambda m: m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/g1/box")
        browser.close()
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=15) == 0
    finally:
        if process.poll() is None:
            process.kill()


def test_console_drives_the_ulc_policy_to_walk_squat_twist_and_reach(client_ulc):
    """The console's done-when with the shipped ULC policy: walk, squat, twist the torso, move both hands."""
    sim, client = client_ulc
    commands: deque = deque(maxlen=500)
    sim.bus.subscribe("cmd", commands.append)
    assert wait_until(lambda: len(commands) > 5 and sim.console.operator.retargeter is not None, 15.0)
    height = lambda: sim.robot.sim.base_position()[2]  # noqa: E731

    # walk: hold Forward for 3 s
    base0, yaw0 = sim.robot.sim.base_position(), float(yaw_of(sim.robot.sim.base_quaternion()))
    client.hold(client.gui("Forward"), seconds=3.0)
    moved = sim.robot.sim.base_position() - base0
    forward = moved[0] * np.cos(yaw0) + moved[1] * np.sin(yaw0)
    assert forward > 0.2, f"robot walked only {forward:.2f} m forward"
    time.sleep(1.0)

    # squat: the height slider to its bottom (the policy's trained range)
    height_slider = client.gui("height (m)")
    low = sim.console._ranges["height"][0]
    standing = height()
    client.choose(height_slider, low)
    assert wait_until(lambda: standing - height() > 0.08, 6.0), "the robot did not squat"
    client.choose(height_slider, float(C.DEFAULT[C.HEIGHT]))
    assert wait_until(lambda: abs(height() - standing) < 0.04, 6.0), "the robot did not stand up again"

    # twist: torso yaw slider
    from ulc_teleop.controller.frames import torso_yaw_roll_pitch

    client.choose(client.gui("torso yaw"), 0.4)
    def measured_yaw() -> float:
        state = sim.robot.read_state()
        return float(torso_yaw_roll_pitch(state.pelvis_imu.quaternion, state.torso_imu.quaternion)[0])

    assert wait_until(lambda: measured_yaw() > 0.3, 5.0), f"torso yaw {measured_yaw():.2f} for a 0.4 command"
    client.choose(client.gui("torso yaw"), 0.0)
    assert wait_until(lambda: abs(measured_yaw()) < 0.1, 5.0)

    # both hands: engage, drag each gizmo 13 cm forward and up; the IK moves that arm's command, the
    # policy's arm follows it, and the palm feedback brings the simulated palm onto the gizmo
    # (measured: 0.4-0.9 cm after 3 s; 6.5-8 cm without feedback, the policy standing ~6 cm low).
    client.click(client.gui("Engage hands"))
    assert wait_until(lambda: sim.console.operator.hands_engaged, 5.0)
    time.sleep(0.3)
    shift = np.array([0.10, 0.0, 0.08])
    for side, arm in (("left", LEFT_ARM), ("right", RIGHT_ARM)):
        name = f"/robot_frame/{side}_palm"
        # The lambdas below run before the loop moves on (B023 does not apply).
        start = np.array(client.find(lambda m: m["type"] == "SetPositionMessage" and m["name"] == name)["position"])  # noqa: B023
        wxyz = client.find(lambda m: m["type"] == "SetOrientationMessage" and m["name"] == name)["wxyz"]  # noqa: B023
        command_before = commands[-1].values[arm].copy()
        client.drag(name, wxyz, np.linspace(start, start + shift, 12))
        target = start + shift
        gap = lambda: np.linalg.norm(sim.palm_in_robot_frame(side) - target)  # noqa: E731, B023
        assert wait_until(lambda: gap() < 0.02, 5.0), (  # noqa: B023
            f"the simulated {side} palm ended {gap():.3f} m from its gizmo; IK correction {sim.console.operator.retarget_result.correction}")
        assert np.linalg.norm(commands[-1].values[arm] - command_before) > 0.2, f"the {side} arm command did not follow"
    assert sim.node.loop.safety.mode is Mode.RUN


def test_the_recording_panel_says_what_the_recorder_reports_not_what_was_asked():
    from ulc_teleop.transport.messages import RecorderStatus
    from ulc_teleop.ui.console import recording_text
    from ulc_teleop.ui.operator import Recording

    asked = Recording(active=True, started=time.time() - 12.0, last_action="start")
    assert recording_text(None, asked) == "no recorder on the bus (asked: start)"
    status = RecorderStatus(repo_id="me/demo", recording=True, episode_frames=360, episodes=2, stamp=time.time(),
                            last_event="episode started: wave")
    assert recording_text(status, asked) == "**● REC** 12 s, 360 frames · 2 saved in me/demo · episode started: wave"
    idle = msgspec.structs.replace(status, recording=False, last_event="frame not recorded: no camera frames received yet")
    assert recording_text(idle, asked).startswith("idle · 2 saved in me/demo · frame not recorded")  # asked, not recording
    failed = msgspec.structs.replace(idle, failed=True, last_event="stopped: disk full")
    assert recording_text(failed, asked) == "**recorder stopped** · 2 saved in me/demo · stopped: disk full"


def test_before_node_runs_last_and_the_node_takes_over_from_the_robot_as_it_left_it():
    """The real robot's stand-up goes here: nothing may leave the motors uncommanded after it."""
    from ulc_teleop.controller.base import CONTROL_DT
    from ulc_teleop.robots.base import LowCmd
    from ulc_teleop.robots.g1.joints import G1_JOINTS

    seen = {}

    def stand_up(node):  # as move_to_default: the robot moves for a while under commands of its own
        seen["node_running"] = session.node_running
        seen["node"] = node
        for _ in range(25):
            session.robot.send_command(LowCmd.hold(G1_JOINTS.default))
            session.robot.step(CONTROL_DT)
        seen["time"] = session.robot.read_state().time

    session = SimConsole(port=free_port(), controller="baseline", scene="flat", before_node=stand_up)
    with session:
        assert seen["node_running"] is False and seen["node"] is session.node
        assert session.node.loop.command_time >= seen["time"] - 1e-9  # the watchdog counts from after it

    def abort(_node):
        raise RuntimeError("stand-up aborted")

    port = free_port()
    with pytest.raises(RuntimeError, match="aborted"):
        SimConsole(port=port, controller="baseline", scene="flat", before_node=abort).start()
    with SimConsole(port=port, controller="baseline", scene="flat") as again:  # the aborted one let its port go
        assert again.node_running
