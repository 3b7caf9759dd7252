"""A VR headset as the operator, through WebXR.

The headset's browser opens the XR page (``XrServer``, beside the console), enters
an ``immersive-vr`` session and streams, every frame, the pose of the head and of
both controllers and their buttons and sticks over a websocket; the page shows the
robot's two head-camera images, one to each eye.  :class:`XrTeleop` turns those
frames into the console's :class:`~ulc_teleop.ui.operator.Operator` inputs, so the
headset drives the robot exactly as the mouse and keyboard do:

* both grips squeezed: the hands follow the controllers (a clutch).  At the squeeze
  the palm targets start at the robot's palms; from then on each moves as its
  controller has moved since, times ``scale``, in the frame of where the operator
  faced at the squeeze; the IK turns them into arms, torso and height, as the
  console's gizmos.  Letting go of either grip stops following; the posture stays.
* left stick: walk (forward/back, sideways), right stick left/right: turn, up to
  ``max_velocity``; a stick in its dead zone is zero.  Walking lasts only while
  frames keep arriving (the operator's hold-button grace), so a headset that
  stops streaming stands the robot still.
* B on the right controller: e-stop.  Re-arming is the console's.
* A on the right controller: start an episode, or stop (save) the one recording;
  X on the left: discard the one recording.  Both reach a recorder on the bus as
  the console's Recording panel does, with the task typed there.

Frames older than ``STALE_SECONDS`` release the hands too.  WebXR poses are in the
``local-floor`` space: +y up, −z forward, +x right; the robot frame is x forward,
y left, z up.
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
import socket
import ssl
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from urllib.parse import parse_qs, urlsplit

import msgspec
import numpy as np
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from ulc_teleop.app.camera_node import CAMERA_TOPICS
from ulc_teleop.controller import commands as C
from ulc_teleop.controller.frames import quat_to_matrix
from ulc_teleop.transport import messages as M
from ulc_teleop.transport.bus import Bus
from ulc_teleop.ui.operator import Operator

SIDES = ("left", "right")
# WebXR's "xr-standard" gamepad layout.
SQUEEZE, A_BUTTON, B_BUTTON = 1, 4, 5  # on the left controller 4 and 5 are X and Y
STICK_X, STICK_Y = 2, 3
STALE_SECONDS = 0.5
# XR local-floor axes -> robot axes: robot x = −xr z, robot y = −xr x, robot z = xr y.
XR_TO_ROBOT = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


class _QuietAbandonedHandshakes(logging.Filter):
    """Browsers open spare connections and close them unused, which websockets logs as failed
    handshakes, with a traceback: those go to debug, where a real headset's failure is still found."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.getMessage() == "opening handshake failed":
            record.levelno, record.levelname, record.exc_info = logging.DEBUG, "DEBUG", None
            return _log.isEnabledFor(logging.DEBUG)
        return True


_log = logging.getLogger(__name__)
_log.addFilter(_QuietAbandonedHandshakes())


class XrController(msgspec.Struct):
    buttons: list[float]  # pressed value per xr-standard button; a press since the last frame counts
    axes: list[float]
    grip: list[float] | None = None  # x, y, z, qw, qx, qy, qz in local-floor; None while not tracked


class XrFrame(msgspec.Struct):
    seq: int  # the page's frame counter: an older one than the last is dropped
    head: list[float] | None = None  # x, y, z, qw, qx, qy, qz in local-floor; None while not tracked
    left: XrController | None = None
    right: XrController | None = None
    recentred: int = 0  # how often the operator recentred the headset's view (its poses jump then)


_decode_frame = msgspec.json.Decoder(XrFrame).decode


WILDCARD_HOSTS = ("0.0.0.0", "::", "")


def address_for_others(host: str) -> str:
    """Where another machine (a headset, a laptop) reaches a server bound to ``host``: a wildcard
    bind has no address of its own, so this machine's address on the network its default route
    leaves by (no packet is sent), or its host name when it has no route."""
    if host not in WILDCARD_HOSTS:
        return host
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("192.0.2.1", 9))  # TEST-NET-1: only picks the outgoing interface
            return probe.getsockname()[0]
        except OSError:
            return socket.gethostname()


def pose_in_robot_axes(pose: list[float]) -> np.ndarray:
    """A local-floor pose (x, y, z, qw, qx, qy, qz) as a 4x4 matrix in robot axes; ValueError unless
    finite with a unit-able quaternion."""
    values = np.asarray(pose, dtype=np.float64)
    if values.shape != (7,) or not np.all(np.isfinite(values)) or np.linalg.norm(values[3:]) < 1e-6:
        raise ValueError(f"an XR pose is 7 finite numbers (x, y, z, qw, qx, qy, qz; a non-zero quaternion), got {pose!r}")
    matrix = np.eye(4)
    matrix[:3, :3] = XR_TO_ROBOT @ quat_to_matrix(values[3:]) @ XR_TO_ROBOT.T
    matrix[:3, 3] = XR_TO_ROBOT @ values[:3]
    return matrix


def _heading(matrix: np.ndarray) -> np.ndarray:
    """The rotation about z alone of a robot-axes head pose: where the operator faces on the floor
    (looking straight down, where the top of the head points)."""
    forward = matrix[:3, 0] if np.linalg.norm(matrix[:2, 0]) > 0.1 else matrix[:3, 2]
    yaw = np.arctan2(forward[1], forward[0])
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pressed(controller: XrController | None, button: int) -> bool:
    return controller is not None and len(controller.buttons) > button and controller.buttons[button] > 0.5


def _stick(controller: XrController | None, axis: int, dead_zone: float) -> float:
    if controller is None or len(controller.axes) <= axis or not np.isfinite(controller.axes[axis]):
        return 0.0
    value = float(np.clip(controller.axes[axis], -1.0, 1.0))
    return 0.0 if abs(value) < dead_zone else np.sign(value) * (abs(value) - dead_zone) / (1.0 - dead_zone)


@dataclass
class _Clutch:
    """What the hands were when the grips closed: the palms, the controllers, the operator's heading."""

    palms: tuple[np.ndarray, np.ndarray]
    controllers: tuple[np.ndarray, np.ndarray]
    heading: np.ndarray


class XrTeleop:
    """XR frames -> operator inputs (see the module docstring)."""

    def __init__(self, operator: Operator, *, scale: float = 1.0, dead_zone: float = 0.15,
                 max_velocity: tuple[float, float, float] = (0.5, 0.3, 1.0), task: Callable[[], str] = str):
        """``task()``: the label a started episode gets (the console passes its task field)."""
        self.operator, self.scale, self.dead_zone, self.task = operator, scale, dead_zone, task
        self.max_velocity = np.minimum(np.asarray(max_velocity, dtype=np.float64),
                                       np.minimum(-C.LOWER[C.VELOCITY], C.UPPER[C.VELOCITY]))
        self.frames = 0
        self.last_frame_at: float | None = None
        self._clutch: _Clutch | None = None
        self._held: dict[tuple[str, int], bool] = {}  # (side, button) -> pressed in the last frame
        # Hands released by anything but the grips (the console, a stale stream, a recentre): they
        # follow again only after the grips open and close.
        self._regrip = False
        self._driving = False  # the sticks set the walking velocity (last frame had a stick out)
        self._sticks_held_since_estop = False  # after an e-stop the sticks walk only once centred
        self._recentred = 0
        self._lock = threading.Lock()

    @property
    def hands_following(self) -> bool:
        return self._clutch is not None

    def on_frame(self, frame: XrFrame, now: float | None = None) -> None:
        """Apply one frame.  Buttons act first, whatever else the frame holds: an e-stop never
        waits on a pose.  Then a pose that is not finite raises ValueError, and nothing else of
        the frame is applied."""
        now = time.monotonic() if now is None else now
        left, right = frame.left, frame.right
        with self._lock:
            self.frames += 1
            self.last_frame_at = now
            estop = self._pressed_now("right", right, B_BUTTON)
            if estop:
                self.operator.request("estop")
                self._sticks_held_since_estop = True
            if self._pressed_now("right", right, A_BUTTON):
                self.operator.episode("stop" if self.operator.is_recording() else "start", self.task())
            if self._pressed_now("left", left, A_BUTTON) and self.operator.is_recording():
                self.operator.episode("discard", self.task())
            head = None if frame.head is None else pose_in_robot_axes(frame.head)
            grips = [None if c is None or c.grip is None else pose_in_robot_axes(c.grip) for c in (left, right)]
            self._walk(left, right)
            if frame.recentred != self._recentred:  # every pose jumped: a held clutch would jump the hands
                self._recentred = frame.recentred
                self._drop_hands()
            if self._clutch is not None and not self.operator.hands_engaged:  # released from the console
                self._clutch, self._regrip = None, True
            squeezed = _pressed(left, SQUEEZE) and _pressed(right, SQUEEZE)
            self._regrip = self._regrip and squeezed
            tracked = head is not None and all(g is not None for g in grips)
            if squeezed and not self._regrip:
                if tracked:  # untracked for a moment: the targets wait where they are
                    self._follow(head, grips)
            elif self._clutch is not None:
                self._release()

    def _walk(self, left: XrController | None, right: XrController | None) -> None:
        """The sticks' velocity, while one is out of its dead zone, and zero once when they centre;
        centred, they leave the console's keys and buttons alone."""
        velocity = self.max_velocity * np.array([
            -_stick(left, STICK_Y, self.dead_zone), -_stick(left, STICK_X, self.dead_zone),
            -_stick(right, STICK_X, self.dead_zone)])
        out = bool(np.any(velocity != 0.0))
        if self._sticks_held_since_estop:  # the e-stop zeroed walking; a stick still held does not undo it
            self._sticks_held_since_estop = out
            return
        if out or self._driving:
            self.operator.drive(velocity)
        self._driving = out

    def _pressed_now(self, side: str, controller: XrController | None, button: int) -> bool:
        """Whether ``button`` went down in this frame (a press acts once, however long it is held)."""
        pressed = _pressed(controller, button)
        was = self._held.get((side, button), False)
        self._held[(side, button)] = pressed
        return pressed and not was

    def _follow(self, head: np.ndarray, grips: list[np.ndarray]) -> None:
        if self._clutch is None:
            palms = self.operator.engage_hands(timeout=0.0)
            if palms is None:  # no IK or no robot state yet: try again next frame
                return
            self._clutch = _Clutch(tuple(p.copy() for p in palms), (grips[0].copy(), grips[1].copy()), _heading(head))
        clutch = self._clutch
        for side, palm, start, grip in zip(SIDES, clutch.palms, clutch.controllers, grips, strict=True):
            target = np.eye(4)
            # the controller's motion since the squeeze, seen from where the operator faced then
            moved = clutch.heading.T @ (grip[:3, 3] - start[:3, 3])
            turned = clutch.heading.T @ grip[:3, :3] @ start[:3, :3].T @ clutch.heading
            target[:3, 3] = palm[:3, 3] + self.scale * moved
            target[:3, :3] = turned @ palm[:3, :3]
            self.operator.set_hand_target(side, target)

    def _release(self) -> None:
        self._clutch = None
        self.operator.release_hands()

    def _drop_hands(self) -> None:
        """Release, and follow again only after a fresh squeeze."""
        if self._clutch is not None:
            self._release()
            self._regrip = True

    def describe(self, now: float | None = None) -> str:
        """One line for the console: whether a headset streams and what its hands do."""
        now = time.monotonic() if now is None else now
        if self.last_frame_at is None or now - self.last_frame_at > STALE_SECONDS:
            return "VR headset: not streaming"
        return f"VR headset: streaming · hands {'following' if self.hands_following else 'idle'}"

    def check_stale(self, now: float | None = None) -> None:
        """Release the hands when the headset stopped streaming (walking stops by itself); they
        follow again only after a fresh squeeze, not from the first frame after a stall."""
        now = time.monotonic() if now is None else now
        with self._lock:
            if self.last_frame_at is None or now - self.last_frame_at > STALE_SECONDS:
                self._drop_hands()


@dataclass(frozen=True)
class XrOptions:
    """Where the console serves the XR page: ``port``, and TLS for a headset on another machine."""

    port: int = 8081
    certfile: str | None = None
    keyfile: str | None = None


class XrServer:
    """Serves the XR page and its websocket on ``host:port``: XR frames in, head-camera JPEGs out.

    Binary messages to the page are one byte (0 left eye, 1 right eye) and a JPEG; text
    messages are the status (``mode``, ``frames``, ``recording``, ``driving``) or an ``error``.

    Who may drive: the websocket takes only clients that know this launch's random token,
    which is in :attr:`url` (printed at start-up, not in the page), so neither a host on the
    network nor a web page in the operator's browser, with or without DNS tricks, can open it;
    browsers must also come from the page's own origin.  One connection drives at a time; a
    second one sees the cameras, and its frames are refused.  TLS (``certfile``/``keyfile``) is
    what a headset on another machine needs: WebXR runs only in a secure context, which over
    plain HTTP is localhost alone (``adb reverse`` brings a USB-connected headset's localhost here).
    """

    def __init__(self, bus: Bus, teleop: XrTeleop, *, host: str = "127.0.0.1", port: int = 8081,
                 certfile: str | None = None, keyfile: str | None = None, camera_fps: float = 15.0):
        self.bus, self.teleop, self.host, self.port = bus, teleop, host, port
        self.camera_period = 1.0 / camera_fps
        self.rejected = 0  # frames that did not parse, were not finite, came late or from a second client
        self.token = secrets.token_urlsafe(16)
        self._ssl = None
        if certfile is not None:
            self._ssl = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
            self._ssl.load_cert_chain(certfile, keyfile)
        self._page = resources.files("ulc_teleop.ui").joinpath("xr_page.html").read_bytes()
        self._cameras = {topic: bus.latest(topic) for topic in CAMERA_TOPICS}
        self._driver: ServerConnection | None = None
        self._loop = asyncio.new_event_loop()
        self._started = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="xr-server", daemon=True)

    @property
    def url(self) -> str:
        """The page's address for the headset, with the token that lets it drive."""
        return f"{'https' if self._ssl else 'http'}://{address_for_others(self.host)}:{self.port}/?token={self.token}"

    @property
    def websocket_url(self) -> str:
        """Where a client (the page, a script) streams frames."""
        return f"{'wss' if self._ssl else 'ws'}://{self.host}:{self.port}/ws?token={self.token}"

    def start(self) -> XrServer:
        """Serve in a thread of its own; raises what stopped it from listening (e.g. the port in use)."""
        self._thread.start()
        self._started.wait(10.0)
        if self._error is not None:
            self.close()
            raise self._error
        return self

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._serve())
        except BaseException as error:  # noqa: BLE001 -- reported to start(), or below once serving
            if self._started.is_set():
                _log.error("the VR page's server stopped: %r", error)
            self._error = error
            self._started.set()
        finally:
            self._loop.close()

    async def _serve(self) -> None:
        self._stop = asyncio.Event()
        async with serve(self._session, self.host, self.port, ssl=self._ssl, process_request=self._http, logger=_log) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._started.set()
            watchdog = asyncio.create_task(self._watch_stale())
            await self._stop.wait()
            watchdog.cancel()

    def _http(self, connection: ServerConnection, request: Request) -> Response | None:
        path, _, query = request.path.partition("?")
        if path == "/ws":
            if not secrets.compare_digest(parse_qs(query).get("token", [""])[0], self.token):
                return connection.respond(403, "this websocket needs the token in the page's printed address\n")
            origin = request.headers.get("Origin")  # browsers send one: it must be the page's own
            if origin is not None and urlsplit(origin).netloc != request.headers.get("Host"):
                return connection.respond(403, "this websocket takes the XR page's own origin only\n")
            return None  # the websocket handshake
        if path in ("/", "/index.html"):
            headers = Headers([("Content-Type", "text/html; charset=utf-8"), ("Content-Length", str(len(self._page))),
                               ("Cache-Control", "no-store")])
            return Response(200, "OK", headers, self._page)
        return connection.respond(404, "not found\n")

    async def _session(self, websocket: ServerConnection) -> None:
        sender = asyncio.create_task(self._send_cameras(websocket))
        last_seq = -1
        try:
            async for message in websocket:
                if self._driver is None:
                    self._driver = websocket
                if self._driver is not websocket:
                    self.rejected += 1
                    await websocket.send(json.dumps({"error": "another headset is driving; this one only watches"}))
                    continue
                try:
                    frame = _decode_frame(message)
                    if frame.seq <= last_seq:
                        raise ValueError(f"frame {frame.seq} after {last_seq}: out of date")
                    last_seq = frame.seq
                    self.teleop.on_frame(frame)
                except (msgspec.ValidationError, msgspec.DecodeError, ValueError) as error:
                    self.rejected += 1
                    await websocket.send(json.dumps({"error": f"frame rejected: {error}"}))
        except ConnectionClosed:
            pass
        finally:
            sender.cancel()
            if self._driver is websocket:  # the driving headset is gone: its hands are released now
                self._driver = None
                self.teleop.check_stale(float("inf"))

    async def _send_cameras(self, websocket: ServerConnection) -> None:
        sent = dict.fromkeys(CAMERA_TOPICS, -1)
        while True:
            for eye, topic in enumerate(CAMERA_TOPICS):
                latest = self._cameras[topic]
                frame = latest.message
                if frame is not None and latest.count != sent[topic]:
                    sent[topic] = latest.count
                    await websocket.send(bytes([eye]) + _jpeg(frame))
            recorder = self.teleop.operator.recorder()
            recording = recorder is not None and recorder.recording  # what the recorder says, not what was asked
            status = {"mode": "following" if self.teleop.hands_following else "idle", "frames": self.teleop.frames,
                      "recording": recording, "driving": self._driver is websocket}
            await websocket.send(json.dumps(status))
            await asyncio.sleep(self.camera_period)

    async def _watch_stale(self) -> None:
        while True:
            self.teleop.check_stale()
            await asyncio.sleep(0.1)

    def close(self) -> None:
        if self._stop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout=5.0)
        for latest in self._cameras.values():
            latest.subscription.undeclare()


def _jpeg(frame: M.CameraFrame) -> bytes:
    if frame.encoding == "jpeg":
        return frame.data
    return M.CameraFrame.from_image(frame.image, index=frame.index, time=frame.time, stamp=frame.stamp, jpeg_quality=85).data
