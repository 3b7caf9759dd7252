"""The VR headset path: WebXR frames -> operator inputs (real operator, real placo IK, real bus),
the XR page's server over real HTTP and websockets, and the page in headless Chromium."""

from __future__ import annotations

import asyncio
import io
import itertools
import json
import math
import re
import shutil
import signal
import socket
import ssl
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

pytest.importorskip("placo")

from ulc_teleop.controller import commands as C  # noqa: E402
from ulc_teleop.retarget import Retargeter  # noqa: E402
from ulc_teleop.transport import messages as M  # noqa: E402
from ulc_teleop.transport.bus import Bus  # noqa: E402
from ulc_teleop.ui.operator import Operator  # noqa: E402
from ulc_teleop.ui.xr import (  # noqa: E402
    A_BUTTON,
    B_BUTTON,
    SQUEEZE,
    STALE_SECONDS,
    XrController,
    XrFrame,
    XrServer,
    XrTeleop,
    pose_in_robot_axes,
)

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
IDENTITY = [1.0, 0.0, 0.0, 0.0]
TURNED_LEFT = [math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0]  # 90° about local-floor's +y (up)


def controller(position, squeeze=1.0, stick=(0.0, 0.0), a=0.0, b=0.0, orientation=IDENTITY) -> XrController:
    buttons = [0.0] * 6
    buttons[SQUEEZE], buttons[A_BUTTON], buttons[B_BUTTON] = squeeze, a, b
    return XrController(grip=[*position, *orientation], buttons=buttons, axes=[0.0, 0.0, *stick])


_seq = itertools.count()


def frame(left=(-0.2, 1.1, -0.3), right=(0.2, 1.1, -0.3), head=IDENTITY, recentred=0, **kwargs) -> XrFrame:
    return XrFrame(seq=next(_seq), head=[0.0, 1.6, 0.0, *head], left=controller(left, **kwargs),
                   right=controller(right, **kwargs), recentred=recentred)


@pytest.fixture
def operator():
    bus = Bus()
    operator = Operator(bus, retargeter_factory=Retargeter)
    operator.load_retargeter()
    bus.publish("state", M.RobotState.at_rest(time.time()))
    deadline = time.monotonic() + 5.0
    while operator.state is None and time.monotonic() < deadline:
        time.sleep(0.01)
    yield operator
    operator.stop()
    bus.close()


def test_webxr_local_floor_axes_become_the_robot_frames():
    pose = pose_in_robot_axes([0.1, 1.5, -0.4, *IDENTITY])
    np.testing.assert_allclose(pose[:3, 3], [0.4, -0.1, 1.5])  # forward, right of centre, up
    turned = pose_in_robot_axes([0.0, 0.0, 0.0, *TURNED_LEFT])[:3, :3]
    np.testing.assert_allclose(turned @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)  # facing the robot's left
    with pytest.raises(ValueError, match="7 finite numbers"):
        pose_in_robot_axes([0.0, float("nan"), 0.0, *IDENTITY])


def test_squeezing_both_grips_makes_the_palms_follow_the_controllers_and_letting_go_keeps_the_posture(operator):
    teleop = XrTeleop(operator)
    teleop.on_frame(frame(squeeze=0.0))
    assert not operator.hands_engaged
    teleop.on_frame(frame())
    assert operator.hands_engaged and teleop.hands_following
    start = [t.copy() for t in operator.hand_targets]
    teleop.on_frame(frame(right=(0.2, 1.0, -0.45)))  # right controller 15 cm forward, 10 cm down
    left, right = operator.hand_targets
    np.testing.assert_allclose(left, start[0], atol=1e-12)
    np.testing.assert_allclose(right[:3, 3] - start[1][:3, 3], [0.15, 0.0, -0.1], atol=1e-12)
    for _ in range(5):
        operator.tick()
    assert operator.retarget_result is not None
    teleop.on_frame(frame(squeeze=0.0))
    assert not operator.hands_engaged and not teleop.hands_following


def test_hands_released_from_the_console_wait_for_the_grips_to_open_again(operator):
    teleop = XrTeleop(operator)
    teleop.on_frame(frame())
    assert teleop.hands_following and "hands following" in teleop.describe()
    operator.release_hands()  # the console's Release button
    teleop.on_frame(frame())  # grips still squeezed: no fight over the hands
    assert not operator.hands_engaged and not teleop.hands_following
    teleop.on_frame(frame(squeeze=0.0))
    teleop.on_frame(frame())
    assert operator.hands_engaged and teleop.hands_following
    assert teleop.describe(now=teleop.last_frame_at + STALE_SECONDS + 1.0) == "VR headset: not streaming"


def test_hand_motion_is_taken_in_the_frame_the_operator_faced_at_the_squeeze(operator):
    teleop = XrTeleop(operator, scale=0.5)
    teleop.on_frame(frame(head=TURNED_LEFT))  # facing local-floor's −x
    start = operator.hand_targets[0].copy()
    teleop.on_frame(frame(head=TURNED_LEFT, left=(-0.4, 1.1, -0.3)))  # 20 cm along where the operator faces
    np.testing.assert_allclose(operator.hand_targets[0][:3, 3] - start[:3, 3], [0.1, 0.0, 0.0], atol=1e-12)


def test_sticks_walk_and_turn_and_stop_when_the_stream_stops(operator):
    teleop = XrTeleop(operator, dead_zone=0.1)
    teleop.on_frame(XrFrame(seq=0, head=[0, 1.6, 0, *IDENTITY], left=controller((0, 1, 0), squeeze=0.0, stick=(0.05, -1.0)),
                            right=controller((0, 1, 0), squeeze=0.0, stick=(1.0, 0.0))))
    vx, vy, wz = operator.walk.target
    assert vx == pytest.approx(0.45) and vy == 0.0 and wz == pytest.approx(-1.0)  # forward; in the dead zone; turn right
    assert vx <= C.UPPER[C.VELOCITY][0]
    time.sleep(operator.walk.scheme.hold_grace_s + 0.05)
    operator.tick()
    np.testing.assert_array_equal(operator.walk.target, np.zeros(3))  # no more frames: the robot stands still


def test_b_is_an_e_stop_once_per_press_and_a_stale_stream_releases_the_hands(operator):
    requests = []
    operator.bus.subscribe("request", requests.append)
    teleop = XrTeleop(operator)
    for b in (1.0, 1.0, 0.0, 1.0):
        teleop.on_frame(frame(b=b))
    deadline = time.monotonic() + 2.0
    while len(requests) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.1)
    assert [r.action for r in requests] == ["estop", "estop"]
    assert teleop.hands_following
    teleop.check_stale(teleop.last_frame_at + STALE_SECONDS / 2)
    assert teleop.hands_following
    teleop.check_stale(teleop.last_frame_at + STALE_SECONDS + 0.01)
    assert not teleop.hands_following and not operator.hands_engaged


def test_a_and_x_start_stop_and_discard_episodes_on_the_bus(operator):
    episodes = []
    operator.bus.subscribe("episode", episodes.append)
    teleop = XrTeleop(operator, task=lambda: "pick the cube")
    presses = [dict(right=controller((0.2, 1.1, -0.3), a=1.0))] * 2 + [{}]  # A held two frames: one start
    presses += [dict(right=controller((0.2, 1.1, -0.3), a=1.0)), {}]  # A again: stop, saved
    presses += [dict(right=controller((0.2, 1.1, -0.3), a=1.0)), {}, dict(left=controller((-0.2, 1.1, -0.3), a=1.0))]
    for press in presses:  # the third A starts one more, which X discards
        teleop.on_frame(frame(squeeze=0.0) if not press else XrFrame(seq=0, head=[0, 1.6, 0, *IDENTITY], **press))
    deadline = time.monotonic() + 2.0
    while len(episodes) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.1)
    assert [e.action for e in episodes] == ["start", "stop", "start", "discard"]
    assert {e.task for e in episodes} == {"pick the cube"}  # labelled as the console labels them
    assert not operator.recording.active and operator.recorder() is None  # none on this bus: nothing counted as saved


def test_the_e_stop_fires_whatever_else_the_frame_holds(operator):
    requests = []
    operator.bus.subscribe("request", requests.append)
    teleop = XrTeleop(operator)
    broken = frame(left=(float("nan"), 1.1, -0.3), b=1.0, stick=(0.0, -1.0))  # B with a bad pose on the other hand
    with pytest.raises(ValueError):
        teleop.on_frame(broken)
    untracked = XrFrame(seq=0, head=None, right=XrController(buttons=[0, 0, 0, 0, 0, 0], axes=[0, 0, 0, 0]))
    teleop.on_frame(untracked)
    teleop.on_frame(XrFrame(seq=0, head=None, right=XrController(buttons=[0, 0, 0, 0, 0, 1.0], axes=[0, 0, 0, 0])))
    deadline = time.monotonic() + 2.0
    while len(requests) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [r.action for r in requests] == ["estop", "estop"]  # from the broken frame, and with nothing tracked
    np.testing.assert_array_equal(operator.walk.target, np.zeros(3))


def test_a_held_stick_does_not_walk_again_after_an_e_stop_until_it_is_centred(operator):
    teleop = XrTeleop(operator)
    forward = dict(squeeze=0.0, stick=(0.0, -1.0))
    teleop.on_frame(frame(b=1.0, **forward))  # e-stop while pushing forward
    teleop.on_frame(frame(**forward))
    np.testing.assert_array_equal(operator.walk.target, np.zeros(3))
    teleop.on_frame(frame(squeeze=0.0))  # centred
    teleop.on_frame(frame(**forward))
    assert operator.walk.target[0] > 0.4


def test_centred_sticks_leave_the_consoles_walking_keys_alone(operator):
    teleop = XrTeleop(operator)
    teleop.on_frame(frame(squeeze=0.0, stick=(0.0, -1.0)))
    teleop.on_frame(frame(squeeze=0.0))  # the stick comes back: walking stops, once
    assert operator.walk.target[0] == 0.0
    operator.press("W")
    operator.press("W")
    teleop.on_frame(frame(squeeze=0.0))
    assert operator.walk.target[0] == pytest.approx(0.2)  # the keys' speed stands


def test_recentring_the_headset_drops_the_hands_until_a_fresh_squeeze(operator):
    teleop = XrTeleop(operator)
    teleop.on_frame(frame())
    assert teleop.hands_following
    teleop.on_frame(frame(recentred=1, right=(0.9, 1.1, 0.4)))  # every pose jumped
    assert not teleop.hands_following and not operator.hands_engaged
    teleop.on_frame(frame(recentred=1, squeeze=0.0))
    teleop.on_frame(frame(recentred=1))
    assert teleop.hands_following


def test_a_zero_quaternion_is_refused():
    with pytest.raises(ValueError, match="non-zero quaternion"):
        pose_in_robot_axes([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def test_one_connection_drives_a_second_only_watches_and_leaving_keeps_the_drivers_hands(operator):
    teleop = XrTeleop(operator)
    server = XrServer(operator.bus, teleop, port=0).start()

    def squeeze_frame(seq: int) -> str:
        grip = {"buttons": [0, 1.0, 0, 0, 0, 0], "axes": [0, 0, 0, 0]}
        return json.dumps({"seq": seq, "head": [0, 1.6, 0, *IDENTITY], "left": {**grip, "grip": [-0.2, 1.1, -0.3, *IDENTITY]},
                           "right": {**grip, "grip": [0.2, 1.1, -0.3, *IDENTITY]}})

    async def two_clients() -> list[str]:
        async with connect(server.websocket_url) as driver:
            await driver.send(squeeze_frame(1))
            deadline = time.monotonic() + 5.0
            while not teleop.hands_following and time.monotonic() < deadline:
                await driver.send(squeeze_frame(int(time.monotonic() * 1000)))
                await asyncio.sleep(0.05)
            async with connect(server.websocket_url) as watcher:
                await watcher.send(json.dumps({"seq": 1, "head": [0, 1.6, 0, *IDENTITY]}))
                replies = []
                while not any("only watches" in r for r in replies if isinstance(r, str)):
                    replies.append(await asyncio.wait_for(watcher.recv(), 5.0))
            await asyncio.sleep(0.2)  # the watcher has left
            await driver.send(squeeze_frame(int(time.monotonic() * 1000)))
            await asyncio.sleep(0.1)
            assert teleop.hands_following and operator.hands_engaged  # the watcher leaving released nothing
            return [r for r in replies if isinstance(r, str)]

    try:
        replies = asyncio.run(two_clients())
        assert any(json.loads(r).get("driving") is False for r in replies)
        deadline = time.monotonic() + 2.0
        while teleop.hands_following and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not teleop.hands_following  # the driver leaving did
    finally:
        server.close()


def test_a_frame_with_a_non_finite_pose_is_refused_whole(operator):
    teleop = XrTeleop(operator)
    bad = frame(left=(float("inf"), 1.1, -0.3), stick=(0.0, -1.0))
    with pytest.raises(ValueError):
        teleop.on_frame(bad)
    assert not operator.hands_engaged  # nor did it walk: its stick was in the same frame
    np.testing.assert_array_equal(operator.walk.target, np.zeros(3))


def test_the_server_serves_the_page_takes_frames_and_streams_both_head_cameras(operator):
    server = XrServer(operator.bus, XrTeleop(operator), port=0).start()
    try:
        page = urllib.request.urlopen(server.url, timeout=5).read().decode()
        assert "immersive-vr" in page and "/ws" in page
        for topic, colour in (("camera/left", (255, 0, 0)), ("camera/right", (0, 0, 255))):
            operator.bus.publish(topic, M.CameraFrame.from_image(np.full((48, 64, 3), colour, np.uint8), index=0, time=0.0,
                                                                 stamp=0.0, jpeg_quality=90))

        async def session() -> tuple[dict, list[str]]:
            images, texts = {}, []
            async with connect(server.websocket_url) as ws:
                await ws.send(json.dumps({"seq": 1, "head": [0, 1.6, 0, *IDENTITY],
                                          "left": {"grip": [0, 1, 0, *IDENTITY], "buttons": [0] * 6, "axes": [0, 0, 0, -1.0]}}))
                await ws.send(json.dumps({"seq": 1, "head": [0, 1.6, 0, *IDENTITY]}))  # a repeat: out of date
                await ws.send("{not json")
                while len(images) < 2 or not any("rejected" in t for t in texts):
                    message = await asyncio.wait_for(ws.recv(), 5.0)
                    if isinstance(message, bytes):
                        images[message[0]] = np.asarray(Image.open(io.BytesIO(message[1:])).convert("RGB"))
                    else:
                        texts.append(message)
            return images, texts

        images, texts = asyncio.run(session())
        assert images[0].shape == (48, 64, 3) and images[0].mean(axis=(0, 1))[0] > 200  # eye 0: the left camera
        assert images[1].mean(axis=(0, 1))[2] > 200
        assert operator.walk.target[0] > 0.4 and server.rejected == 2
        assert any(json.loads(t).get("mode") == "idle" for t in texts)
    finally:
        server.close()


def test_another_sites_page_cannot_open_the_websocket(operator):
    server = XrServer(operator.bus, XrTeleop(operator), port=0).start()
    url = server.websocket_url

    async def handshake(url: str, origin: str | None = None, host: str | None = None) -> None:
        async with connect(url, origin=origin, additional_headers={"Host": host} if host else None):
            pass

    try:
        page_origin = server.url.split("/?")[0]
        with pytest.raises(InvalidStatus, match="403"):
            asyncio.run(handshake(url, origin="https://evil.example"))
        with pytest.raises(InvalidStatus, match="403"):  # DNS rebinding: origin and host agree, but no token
            asyncio.run(handshake(url.split("?")[0], origin="http://evil.test:1", host="evil.test:1"))
        with pytest.raises(InvalidStatus, match="403"):  # a client on the network without the token
            asyncio.run(handshake(url.split("?")[0] + "?token=guess"))
        asyncio.run(handshake(url, origin=page_origin))  # the page, from its printed address
        asyncio.run(handshake(url))  # a script holding the token
    finally:
        server.close()


def test_the_page_and_websocket_over_tls_for_a_headset_on_the_network(operator, tmp_path):
    key, cert = tmp_path / "key.pem", tmp_path / "cert.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-keyout", str(key),
                    "-out", str(cert), "-subj", "/CN=ulc-teleop", "-addext", "subjectAltName=IP:127.0.0.1"],
                   check=True, capture_output=True)  # the README's self-signed certificate
    server = XrServer(operator.bus, XrTeleop(operator), port=0, certfile=str(cert), keyfile=str(key)).start()
    trust = ssl.create_default_context(cafile=str(cert))
    try:
        assert server.url.startswith("https://")
        assert "immersive-vr" in urllib.request.urlopen(server.url, timeout=5, context=trust).read().decode()

        async def one_frame() -> None:
            async with connect(server.websocket_url, ssl=trust) as ws:
                await ws.send(json.dumps({"seq": 0, "head": [0, 1.6, 0, *IDENTITY]}))
                while json.loads(await asyncio.wait_for(ws.recv(), 5.0)).get("frames", 0) < 1:  # the server's status
                    pass

        asyncio.run(one_frame())
        assert server.teleop.frames == 1
    finally:
        server.close()


@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="chromium not installed (scripts/setup.sh --test)")
def test_the_xr_page_in_chromium_shows_the_head_cameras_and_says_it_has_no_headset(operator, tmp_path):
    server = XrServer(operator.bus, XrTeleop(operator), port=0).start()
    stop = threading.Event()

    def cameras():
        index = 0
        while not stop.is_set():
            for topic, colour in (("camera/left", (255, 0, 0)), ("camera/right", (0, 0, 255))):
                operator.bus.publish(topic, M.CameraFrame.from_image(np.full((240, 320, 3), colour, np.uint8), index=index,
                                                                     time=0.0, stamp=0.0, jpeg_quality=85))
            index += 1
            time.sleep(0.05)

    thread = threading.Thread(target=cameras, daemon=True)
    thread.start()
    try:
        body = ""
        for attempt, budget in enumerate((3000, 8000)):  # a loaded machine may not have painted in the first budget
            result = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                                     f"--user-data-dir={tmp_path / f'profile-{attempt}'}", f"--virtual-time-budget={budget}",
                                     "--dump-dom", server.url], capture_output=True, text=True, timeout=60)
            body = (re.findall(r"<body[^>]*>", result.stdout) or [""])[0]
            if "data-camera-frames" in body:
                break
    finally:
        stop.set()
        thread.join()
        server.close()
    assert 'data-xr="unsupported"' in body, result.stdout[-2000:]
    assert int(re.search(r'data-camera-frames="(\d+)"', body).group(1)) >= 2  # both eyes' images arrived and were shown
    assert 'id="status">connected<' in result.stdout


def test_sim_with_xr_serves_the_vr_page_beside_the_console():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    process = subprocess.Popen([sys.executable, "-m", "ulc_teleop.cli", "sim", "--controller", "baseline", "--port", str(port),
                                "--xr", "--xr-port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        for line in process.stdout:
            lines.append(line)
            if line.startswith("VR headset page:"):
                break
        assert lines and lines[-1].startswith("VR headset page:"), lines
        url = lines[-1].split(": ", 1)[1].strip()
        assert url.startswith("http://127.0.0.1:") and "?token=" in url, lines
        assert "immersive-vr" in urllib.request.urlopen(url, timeout=5).read().decode()
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=30) == 0
    finally:
        process.kill()


def test_the_console_shows_the_headsets_hands():
    from ulc_teleop.ui.console import SimConsole

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with SimConsole(port=port, controller="baseline") as sim:
        console = sim.console
        teleop = console.xr = XrTeleop(console.operator)
        deadline = time.monotonic() + 20.0
        while not teleop.hands_following and time.monotonic() < deadline:
            teleop.on_frame(frame())  # until the IK has loaded and a state arrived
            time.sleep(0.05)
        assert teleop.hands_following
        deadline = time.monotonic() + 5.0  # the panels refresh a few times a second
        while (console.hands_button.label != "Release hands" or "hands following" not in console.status_md.content) \
                and time.monotonic() < deadline:
            teleop.on_frame(frame())
            time.sleep(0.05)
        assert console.hands_button.label == "Release hands"
        assert all(console.ghosts[side].visible and not console.gizmos[side].visible for side in ("left", "right"))
        assert "hands following" in console.status_md.content
        teleop.on_frame(frame(squeeze=0.0))
        deadline = time.monotonic() + 5.0
        while console.hands_button.label != "Engage hands" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert console.hands_button.label == "Engage hands" and not console.ghosts["left"].visible


def test_a_page_served_on_every_interface_is_announced_at_an_address_a_headset_can_open(operator):
    from ulc_teleop.ui.xr import address_for_others

    assert address_for_others("127.0.0.1") == "127.0.0.1"
    server = XrServer(operator.bus, XrTeleop(operator), host="0.0.0.0", port=0).start()
    try:
        host = urllib.parse.urlsplit(server.url).hostname
        assert host not in ("0.0.0.0", "") and host == address_for_others("0.0.0.0")
        socket.getaddrinfo(host, server.port)  # a name or address this machine resolves
    finally:
        server.close()
