"""The browser console: a viser app that teleoperates the G1 over the bus.

Inputs go to the :class:`~ulc_teleop.ui.operator.Operator` (the single home of
operator state, streaming ``cmd`` at 50 Hz); the robot comes back as ``state``,
``camera/left``, ``safety`` and ``controller`` messages.  The 3D view is the
G1 drawn from its primitive shapes (:mod:`ulc_teleop.ui.robot_view`), the scene
objects, two wrist gizmos (palm targets, retargeted to arms/torso/height while
engaged) and translucent ghosts where the IK puts the palms (the commanded
hands).  A left panel shows the head camera and the robot's status; the main
panel holds the controls.

Keyboard (viser hotkeys fire on key-down; see :mod:`ulc_teleop.ui.operator`):
W/S forward/back, A/D strafe left/right, Q/E turn left/right -- each press steps
the speed, holding a key ramps it, it decays to zero about a second after the
last press; Space stops; Esc is the e-stop; 1-4 are the presets.

:class:`SimConsole` runs everything in one process (loopback bus, robot node
thread at real time, viser server); ``ulc-teleop sim`` starts it.
"""

from __future__ import annotations

import logging
import ssl
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import viser

from ulc_teleop.app.camera_node import CameraNode
from ulc_teleop.controller import commands as C
from ulc_teleop.controller.frames import axis_quat, quat_to_matrix, torso_yaw_roll_pitch, world_to_heading
from ulc_teleop.robots.base import RobotBackend
from ulc_teleop.transport import messages as M
from ulc_teleop.transport.bus import Bus
from ulc_teleop.ui.operator import PRESETS, WALK_KEYS, Operator, Posture, Recording
from ulc_teleop.ui.robot_view import RobotView
from ulc_teleop.ui.xr import WILDCARD_HOSTS, XrOptions, XrServer, XrTeleop, address_for_others

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from ulc_teleop.app.robot_node import RobotNode
    from ulc_teleop.controller.base import Controller
    from ulc_teleop.robots.head_camera import HeadCamera

VIEW_HZ = 50.0  # at most; the view follows the 50 Hz state stream
PANEL_HZ = 4.0
SIDES = ("left", "right")
KEY_HELP = {"W": "walk forward", "S": "walk back", "A": "strafe left", "D": "strafe right", "Q": "turn left", "E": "turn right"}
GHOST_RGB = (60, 200, 120)


def _pose_matrix(position, wxyz) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = quat_to_matrix(np.asarray(wxyz, dtype=np.float64))
    pose[:3, 3] = position
    return pose


def _matrix_wxyz(pose: np.ndarray) -> np.ndarray:
    return viser.transforms.SO3.from_matrix(pose[:3, :3]).wxyz


def _planar(pos: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, pos[0]], [s, c, pos[1]], [0.0, 0.0, 1.0]])


def recording_text(status: M.RecorderStatus | None, asked: Recording) -> str:
    """The Recording panel: what the recorder reports, never what was only asked of it."""
    if status is None:
        pressed = f" (asked: {asked.last_action})" if asked.last_action else ""
        return f"no recorder on the bus{pressed}"
    if status.failed:
        return f"**recorder stopped** · {status.episodes} saved in {status.repo_id} · {status.last_event}"
    state = (f"**● REC** {time.time() - asked.started:.0f} s, {status.episode_frames} frames" if status.recording
             else "idle")
    last = f" · {status.last_event}" if status.last_event else ""
    return f"{state} · {status.episodes} saved in {status.repo_id}{last}"


class Telemetry:
    """What the robot reports, kept for display: status, safety trips, camera, smoothed measured velocity."""

    def __init__(self, bus: Bus):
        self.controller = bus.latest("controller")
        self.camera = bus.latest("camera/left")
        # The newest 8, newest first: replaced whole by the bus's thread, so the view thread reads a snapshot.
        self.trips: tuple[M.SafetyEvent, ...] = ()
        self.mode = "?"
        self.velocity = np.zeros(3)  # vx, vy (heading frame), wz; low-passed
        self._subs = [bus.subscribe("safety", self._on_safety), bus.subscribe("state", self._on_state)]

    def _on_safety(self, event: M.SafetyEvent) -> None:
        self.trips = (event, *self.trips[:7])
        self.mode = event.mode

    def _on_state(self, state: M.RobotState) -> None:
        if state.base_lin_vel is None:
            return
        vxy = world_to_heading(state.base_lin_vel, state.pelvis_quat)[:2]
        wz = (quat_to_matrix(state.pelvis_quat) @ state.pelvis_gyro)[2]
        self.velocity += 0.1 * (np.array([vxy[0], vxy[1], wz]) - self.velocity)

    def close(self) -> None:
        for sub in (*self._subs, self.controller, self.camera):
            sub.undeclare()


class Console:
    """The viser app: widgets -> :class:`Operator`; robot state -> 3D view and panels."""

    def __init__(self, bus: Bus, *, host: str = "127.0.0.1", port: int = 8080, scene: str = "flat",
                 command_range: dict[str, tuple[float, float]] | None = None, operator: Operator | None = None,
                 view_hz: float = VIEW_HZ, palm_feedback: bool = True):
        from ulc_teleop.retarget import Retargeter

        self.bus = bus
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.operator = operator or Operator(bus, retargeter_factory=Retargeter, command_range=command_range,
                                             palm_feedback=palm_feedback)
        self.telemetry = Telemetry(bus)
        self.view = RobotView(self.server, scene=scene)
        self.view_hz = view_hz
        self.camera_rate = 0.0
        self._ranges = {f: (float(C.LOWER[C.index(f)]), float(C.UPPER[C.index(f)])) for f in C.BASE_FIELDS}
        self._ranges.update(command_range or {})
        self._anchor_offset = np.eye(3)  # robot frame relative to the feet, fixed at engage
        self.xr: XrTeleop | None = None  # a VR headset driving the same operator, if one is served
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._build_scene()
        self._build_gui()

    @property
    def url(self) -> str:
        return f"http://{address_for_others(self.server.get_host())}:{self.server.get_port()}"

    # ---- scene ------------------------------------------------------------------------------------

    def _build_scene(self) -> None:
        scene = self.server.scene
        self.server.initial_camera.position = (1.5, -1.65, 1.3)
        self.server.initial_camera.look_at = (0.3, 0.05, 0.6)
        # Fixed lights instead of the HDR environment map: the same look in every browser, crisp contrast for the
        # dark/silver robot, and nothing to prefilter (slow in software WebGL).
        scene.configure_environment_map(None)
        scene.add_light_hemisphere("/lights/sky", sky_color=(255, 255, 255), ground_color=(110, 110, 120), intensity=2.2,
                                   position=(0.0, 0.0, 10.0))
        scene.add_grid("/ground", width=12, height=12, cell_size=0.25, section_size=1.0, plane_color=(232, 234, 238),
                       plane_opacity=1.0)
        # Palm targets and ghosts live in the robot frame (ground under the pelvis, x forward): the retargeter's frame.
        self.robot_frame = scene.add_frame("/robot_frame", show_axes=False)
        self.gizmos = {side: scene.add_transform_controls(f"/robot_frame/{side}_palm", scale=0.18, line_width=2.0,
                                                         depth_test=False, visible=False) for side in SIDES}
        self.ghosts = {side: scene.add_icosphere(f"/robot_frame/{side}_ghost", radius=0.04, color=GHOST_RGB,
                                                 opacity=0.55, visible=False) for side in SIDES}
        for side, gizmo in self.gizmos.items():
            gizmo.on_update(lambda event, side=side: self._on_gizmo(side, event))

    def _on_gizmo(self, side: str, event) -> None:
        gizmo = self.gizmos[side]
        self.operator.set_hand_target(side, _pose_matrix(gizmo.position, gizmo.wxyz))

    def _follow_robot(self) -> None:
        """Inside the view's atomic block: move the robot frame (and ghosts) with the robot."""
        pos, yaw = self.view.pelvis_ground_frame()
        if self.operator.hands_engaged:
            feet = _planar(*self.view.feet_frame()) @ self._anchor_offset
            pos, yaw = np.array([feet[0, 2], feet[1, 2], 0.0]), float(np.arctan2(feet[1, 0], feet[0, 0]))
        self.robot_frame.position = pos
        self.robot_frame.wxyz = axis_quat(2, yaw)
        solution = self.operator.hand_solution
        if self.operator.hands_engaged and solution is not None:
            for side, pose in zip(SIDES, solution):
                self.ghosts[side].position = pose[:3, 3]

    # ---- GUI --------------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="medium", show_logo=False, show_share_button=False, brand_color=(40, 90, 160))
        gui.main_panel.dock_right()
        gui.set_panel_label("ULC teleop")
        op = self.operator

        # Left panel: what the robot reports.
        robot = gui.add_panel()
        robot.dock_left()
        robot.set_width(330)
        with robot.add_tab("Robot", icon=viser.Icon.ROBOT):
            self.camera_image = gui.add_image(np.zeros((240, 320, 3), np.uint8), label="head camera (left eye)", format="jpeg",
                                              jpeg_quality=80)
            self.status_md = gui.add_markdown("")
            self.telemetry_md = gui.add_markdown("")
            self.latency_md = gui.add_markdown("")
            self.safety_md = gui.add_markdown("")

        # Main panel: the controls.
        estop = gui.add_button("EMERGENCY STOP  (Esc)", color="red", icon=viser.Icon.HAND_STOP)
        estop.on_click(lambda _: self._estop())
        actions = gui.add_button_group("robot", ("Re-arm", "Reset pose"))
        actions.on_click(self._once(actions, {"Re-arm": lambda: op.request("rearm"), "Reset pose": self._reset}))

        with gui.add_folder("Walk"):
            gui.add_markdown("Keys: **W/S** fwd/back, **A/D** strafe, **Q/E** turn (each press steps; "
                             "hold to ramp; decays in ~1 s), **Space** stop. Or hold:")
            for button, label, icon in (("forward", "Forward", viser.Icon.ARROW_UP), ("back", "Back", viser.Icon.ARROW_DOWN),
                                        ("left", "Turn left", viser.Icon.ROTATE),
                                        ("right", "Turn right", viser.Icon.ROTATE_CLOCKWISE)):
                gui.add_button(label, icon=icon).on_hold(lambda _, b=button: op.hold(b), callback_hz=20.0)
            gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP).on_click(lambda _: op.stop_walking())

        with gui.add_folder("Posture"):
            self.sliders = {
                name: gui.add_slider(label, min=self._ranges[name][0], max=self._ranges[name][1], step=0.01,
                                     initial_value=float(C.DEFAULT[C.index(name)]))
                for name, label in (("height", "height (m)"), ("torso_yaw", "torso yaw"), ("torso_roll", "torso roll"),
                                    ("torso_pitch", "torso pitch"))
            }
            for slider in self.sliders.values():
                slider.on_update(self._on_slider)
            presets = gui.add_button_group("presets (1-4)", tuple(PRESETS))
            presets.on_click(self._once(presets, {name: (lambda n=name: self._preset(n)) for name in PRESETS}))

        with gui.add_folder("Hands"):
            self.hands_button = gui.add_button("Engage hands", icon=viser.Icon.HAND_GRAB)
            self.hands_button.on_click(lambda _: self.toggle_hands())
            self.hands_md = gui.add_markdown("Drag the wrist gizmos; the ghosts show the commanded palms.")

        with gui.add_folder("Recording"):
            self.task_text = gui.add_text("task", initial_value="")
            episode = gui.add_button_group("episode", ("start", "stop", "discard"))
            episode.on_click(self._once(episode, {a: (lambda a=a: op.episode(a, self.task_text.value))
                                                  for a in ("start", "stop", "discard")}))
            label = gui.add_button_group("label", ("success", "failure"))
            label.on_click(self._once(label, {a: (lambda a=a: op.episode(f"mark_{a}")) for a in ("success", "failure")}))
            self.recording_md = gui.add_markdown("")

        for key in WALK_KEYS:
            gui.add_command(KEY_HELP[key], hotkey=key).on_trigger(lambda _, k=key: op.press(k))
        gui.add_command("stop walking", hotkey="space").on_trigger(lambda _: op.stop_walking())
        gui.add_command("e-stop", hotkey="escape").on_trigger(lambda _: self._estop())
        for number, name in enumerate(PRESETS, start=1):
            gui.add_command(f"preset: {name}", hotkey=str(number)).on_trigger(lambda _, n=name: self._preset(n))

    @staticmethod
    def _once(group, actions: dict):
        """A button group used as a row of buttons: run the clicked option's action, then clear it so it can repeat."""

        def on_update(event) -> None:
            if event.client_id is None or group.value not in actions:
                return
            choice = group.value
            group.value = ""
            actions[choice]()

        return on_update

    def _on_slider(self, event) -> None:
        if event.client_id is None:  # our own write-back
            return
        values = {name: slider.value for name, slider in self.sliders.items()}
        self.operator.set_posture(values["height"], (values["torso_yaw"], values["torso_roll"], values["torso_pitch"]))

    def _show_posture(self, posture) -> None:
        for name, value in zip(("height", "torso_yaw", "torso_roll", "torso_pitch"), (posture.height, *posture.torso)):
            lo, hi = self._ranges[name]
            self.sliders[name].value = float(np.clip(round(value, 2), lo, hi))

    def _preset(self, name: str) -> None:
        self._set_hands_ui(False)
        self._show_posture(self.operator.apply_preset(name))

    def _estop(self) -> None:
        self.operator.request("estop")
        self._set_hands_ui(False)

    def _reset(self) -> None:
        self._set_hands_ui(False)
        self.operator.request("reset")
        self._show_posture(PRESETS["home"])

    def toggle_hands(self) -> None:
        if self.operator.hands_engaged:
            self._set_hands_ui(False)  # releases: the posture stays where the hands left it
            self._show_posture(self.operator.manual)
            return
        palms = self.operator.engage_hands()
        if palms is None:
            self.hands_md.content = f"Hands unavailable: {self.operator.retargeter_error or 'no robot state yet'}"
            return
        self._anchor_to_feet()
        with self.server.atomic():
            for side, pose in zip(SIDES, palms):
                self.gizmos[side].position = pose[:3, 3]
                self.gizmos[side].wxyz = _matrix_wxyz(pose)
                self.ghosts[side].position = pose[:3, 3]
            self._set_hands_ui(True)

    def _anchor_to_feet(self) -> None:
        """Freeze the robot frame relative to the feet (the IK plants them), so hip sway does not move the targets."""
        self._anchor_offset = np.linalg.inv(_planar(*self.view.feet_frame())) @ _planar(*self.view.pelvis_ground_frame())

    def _show_headset_hands(self, engaged: bool) -> None:
        """A headset took the hands (its ghosts show the commanded palms; the gizmos stay hidden) or left them."""
        if engaged:
            self._anchor_to_feet()
        for side in SIDES:
            self.ghosts[side].visible = engaged
            self.gizmos[side].visible = False
        self.hands_button.label = "Release hands" if engaged else "Engage hands"
        self.hands_button.icon = viser.Icon.HAND_OFF if engaged else viser.Icon.HAND_GRAB

    def _set_hands_ui(self, engaged: bool) -> None:
        for side in SIDES:
            self.gizmos[side].visible = engaged
            self.ghosts[side].visible = engaged
        for slider in self.sliders.values():
            slider.disabled = engaged
        self.hands_button.label = "Release hands" if engaged else "Engage hands"
        self.hands_button.icon = viser.Icon.HAND_OFF if engaged else viser.Icon.HAND_GRAB
        if not engaged:
            self.operator.release_hands()

    # ---- panels -----------------------------------------------------------------------------------

    def _refresh_panels(self) -> None:
        op, tel, state = self.operator, self.telemetry, self.operator.state
        status = tel.controller.message
        mode = tel.mode if status is None or (tel.trips and tel.trips[0].stamp > status.stamp) else status.mode
        self.status_md.content = (
            f"**controller** `{status.name if status else '-'}` · **mode** `{mode.upper() if mode else '-'}`  \n"
            f"**policy** {status.policy_version.replace('/', '/\u200b') if status else '-'}  \n"
            f"3D view {self.view.rate:.0f} Hz · camera {self.camera_rate:.0f} fps · cmd #{op.seq}"
            + (f" · **commands stopped: {op.tick_error}**" if op.tick_error else "")
            + (f"  \n{self.xr.describe()}" if self.xr is not None else "")
        )
        if state is not None and state.command is not None:
            cmd = state.command
            measured_torso = torso_yaw_roll_pitch(state.pelvis_quat, state.torso_quat)
            height = state.root_height if state.root_height is not None else float("nan")
            rows = [("height m", cmd[C.HEIGHT], height), *((f"torso {n}", cmd[C.TORSO][i], measured_torso[i])
                                                          for i, n in enumerate(("yaw", "roll", "pitch"))),
                    *((name, cmd[i], tel.velocity[i]) for i, name in enumerate(("vx m/s", "vy m/s", "wz rad/s")))]
            self.telemetry_md.content = "| | command | measured |\n|:--|--:|--:|\n" + "\n".join(
                f"| {name} | {c:+.2f} | {m:+.2f} |" for name, c, m in rows)
        lat = op.latency
        ms = lambda s: "–" if np.isnan(s) else f"{s * 1e3:.1f}"  # noqa: E731
        stages = (("input → retarget done", lat.input_to_retarget), ("retarget solve (IK)", lat.retarget_solve),
                  ("retarget → command", lat.retarget_to_command), ("input → command", lat.input_to_command),
                  ("command → robot state", lat.command_to_state), ("**input → robot state**", lat.total))
        self.latency_md.content = "| latency | ms |\n|:--|--:|\n" + "\n".join(f"| {name} | {ms(s)} |" for name, s in stages)
        trips = [f"- `{time.strftime('%H:%M:%S', time.localtime(e.stamp))}` **{e.kind}** → {e.mode}"
                 + (f": {e.detail}" if e.detail else "") for e in tel.trips]
        self.safety_md.content = "**safety**  \n" + ("\n".join(trips) if trips else "no trips")
        self.recording_md.content = recording_text(op.recorder(), op.recording)
        result = op.retarget_result
        if self.hands_button.label != ("Release hands" if op.hands_engaged else "Engage hands"):
            self._show_headset_hands(op.hands_engaged)
        if op.hands_engaged:  # the sliders show what the hands command
            value = op.limiter.value
            self._show_posture(Posture(float(value[C.HEIGHT]), tuple(value[C.TORSO])))
        if op.hands_engaged and result is not None:
            error = result.position_error * 100
            real = "" if op.hand_error is None else f"hands L {op.hand_error[0] * 100:.1f} cm, R {op.hand_error[1] * 100:.1f} cm from targets · "
            failed = f" · **IK failed {result.qp_failures} of its steps: hands held**" if result.qp_failures else ""
            self.hands_md.content = (f"{real}IK error L {error[0]:.1f} cm, R {error[1]:.1f} cm · "
                                     f"solve {result.solve_seconds * 1e3:.1f} ms{failed}")

    # ---- loops ------------------------------------------------------------------------------------

    def _view_loop(self) -> None:
        """Pose the robot on every new state (at most ``view_hz``), show new camera frames, refresh the panels.

        A pass that raises is logged (once per distinct error) and the loop goes on: the view must
        not stop showing safety trips because one state or frame could not be drawn."""
        min_period = 1.0 / self.view_hz
        last_state, last_frame, last_view, next_panel = None, -1, 0.0, 0.0
        frame_times: deque[float] = deque(maxlen=32)
        arrived = self.operator.state_arrived
        last_failure = None
        while not self._stop.is_set():
            pending = self.operator.state is not last_state  # a state came too soon after the last view: show it on time
            arrived.wait(max(last_view + min_period - time.perf_counter(), 0.0) if pending else 0.1)
            arrived.clear()
            now = time.perf_counter()
            try:
                state = self.operator.state
                if state is not None and state is not last_state and now - last_view >= min_period * 0.95:
                    last_state, last_view = state, now
                    self.view.update(state, extra=self._follow_robot)
                frame = self.telemetry.camera.message
                if frame is not None and frame.index != last_frame:
                    last_frame = frame.index
                    self.camera_image.image = frame.image
                    frame_times.append(now)
                    span = frame_times[-1] - frame_times[0]
                    self.camera_rate = (len(frame_times) - 1) / span if span > 0 else 0.0
                if now >= next_panel:
                    next_panel = now + 1.0 / PANEL_HZ
                    self._refresh_panels()
            except Exception as error:  # noqa: BLE001 -- keep the console alive; say what failed
                if repr(error) != last_failure:
                    log.exception("console view pass failed")
                last_failure = repr(error)

    def start(self) -> Console:
        self.operator.start()
        thread = threading.Thread(target=self._view_loop, name="console-view", daemon=True)
        thread.start()
        self._threads.append(thread)
        return self

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self.operator.stop()
        self.telemetry.close()
        self.server.stop()


class SimConsole:
    """Everything in one process: loopback bus, the robot node (thread, real time) and the console.

    The robot is the simulated G1, or ``robot``, a connected backend to drive instead (the real
    G1 over DDS: ``ulc-teleop real``).
    """

    def __init__(self, *, port: int = 8080, host: str = "127.0.0.1", controller: str | Controller = "ulc", scene: str = "flat",
                 connect: list[str] | None = None, listen: list[str] | None = None, robot: RobotBackend | None = None,
                 before_node: Callable[[RobotNode], None] | None = None):
        """``before_node(node)``: run by :meth:`start` after everything is built, just before the robot
        node takes over the motors (the real robot's stand-up: no gap without a controller after it;
        the console's e-stop already reaches ``node.estop_requested``)."""
        from ulc_teleop.app.robot_node import NodeConfig, RobotNode
        from ulc_teleop.robots.mujoco_backend import MujocoG1
        from ulc_teleop.sim_runner import make_controller

        # By name, a ULC policy's sliders span what it was trained on.
        control = make_controller(controller, trained_ranges=True) if isinstance(controller, str) else controller
        self.bus = Bus(connect=connect, listen=listen)  # loopback only unless endpoints are given (e.g. a recorder elsewhere)
        if robot is None:
            robot = MujocoG1(scene=scene)
            robot.connect()
        self.robot = robot
        self.node = RobotNode(self.bus, self.robot, control, NodeConfig(render_thread=True))
        # Palm feedback for controllers that realise the IK's height and torso (ULC), not the decoupled baseline.
        self.console = Console(self.bus, host=host, port=port, scene=scene, command_range=getattr(control, "command_range", None),
                               palm_feedback="height" in control.capabilities)
        self._node_thread = threading.Thread(target=self._run_node, name="robot-node", daemon=True)
        self._before_node = before_node

    def _run_node(self) -> None:
        try:
            self.node.run()
        finally:
            self.node.close()  # leaves the motors damping, so before the robot goes
            self.robot.disconnect()  # in this thread: it owns the camera renderers' GL context

    def palm_in_robot_frame(self, side: str) -> np.ndarray:
        """The simulated palm (MuJoCo ground truth) in the console's robot frame, where its gizmo is drawn."""
        frame = self.console.robot_frame
        offset = self.robot.data.site_xpos[self.robot.model.site(f"{side}_palm").id] - np.asarray(frame.position)
        return world_to_heading(offset, np.asarray(frame.wxyz))

    @property
    def node_running(self) -> bool:
        return self._node_thread.is_alive()

    def start(self) -> SimConsole:
        self.console.start()  # commands flow before the robot's watchdog starts counting
        try:
            if self._before_node is not None:
                self._before_node(self.node)
        except BaseException:
            self.console.close()
            self.bus.close()
            raise
        self.node.loop.restart()  # from the robot as it is now, not as it was when the node was built
        self._node_thread.start()
        return self

    def close(self) -> None:
        self.node.stop()
        self._node_thread.join(timeout=5.0)
        self.console.close()
        self.bus.close()

    def __enter__(self) -> SimConsole:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


def run(port: int = 8080, host: str = "127.0.0.1", controller: str | Controller = "ulc", scene: str = "flat",
        connect: list[str] | None = None, listen: list[str] | None = None,
        record_repo_id: str | None = None, dataset_root: str | None = None, robot: RobotBackend | None = None,
        cameras: HeadCamera | None = None, xr: XrOptions | None = None, before_node: Callable[[RobotNode], None] | None = None) -> int:
    """``ulc-teleop sim`` (or, given ``robot``, its built controller, maybe its opened head camera and
    its stand-up as ``before_node``, ``ulc-teleop real``): serve the console, and with ``xr`` the VR
    headset's page beside it, until Ctrl-C (exit 2 when the controller cannot be built)."""
    from ulc_teleop.sim_runner import make_controller

    if isinstance(controller, str):
        try:
            controller = make_controller(controller, trained_ranges=True)
        except (ImportError, OSError, ValueError) as error:
            print(f"ulc-teleop sim: cannot build the {controller!r} controller: {error}", file=sys.stderr)
            return 2
    with SimConsole(port=port, host=host, controller=controller, scene=scene, connect=connect, listen=listen, robot=robot,
                    before_node=before_node) as sim:
        url = sim.console.url
        print(f"ULC teleop console: {url}" + ("  (listening on all interfaces)" if host in WILDCARD_HOSTS else ""), flush=True)
        recording = camera_node = xr_server = None
        try:
            recording = _start_recorder(sim.bus, record_repo_id, dataset_root) if record_repo_id else None
            camera_node = CameraNode(sim.bus, cameras).start() if cameras is not None else None
            if xr is not None:
                teleop = sim.console.xr = XrTeleop(sim.console.operator, task=lambda: sim.console.task_text.value)
                try:
                    xr_server = XrServer(sim.bus, teleop, host=host, port=xr.port, certfile=xr.certfile,
                                         keyfile=xr.keyfile).start()
                except (OSError, ssl.SSLError) as error:  # the port in use, a certificate that does not load
                    print(f"cannot serve the VR page on port {xr.port}: {error}", file=sys.stderr, flush=True)
                    return 1
                print(f"VR headset page: {xr_server.url}", flush=True)
            while sim.node_running:
                time.sleep(0.5)
            print("the robot node stopped (above: why); the motors were left damping", file=sys.stderr, flush=True)
            return 1
        except KeyboardInterrupt:
            print("stopping", flush=True)
        finally:
            if xr_server is not None:
                xr_server.close()
            if camera_node is not None:
                camera_node.close()
            if recording is not None:
                recording.stop()
                recording.recorder.close()
    return 0


def _start_recorder(bus: Bus, repo_id: str, dataset_root: str | None):
    """The LeRobot recorder on the console's own bus, so the episode controls record without a second process."""
    import os

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from ulc_teleop.recording.recorder import BusRecorder, Recorder, default_root

    root = Path(dataset_root) if dataset_root else default_root(repo_id)
    recorder = Recorder(root, repo_id)
    print(f"recording into {root} ({recorder.num_episodes} episodes so far); use the Recording panel", flush=True)
    return BusRecorder(bus, recorder).start()
