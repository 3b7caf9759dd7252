"""The operator's side of teleoperation, in one place: inputs in, a 50 Hz ULC command stream out.

Everything the console's widgets change lives here, and nothing else holds
operator state: the walking setpoint (keyboard steps, hold buttons), the
manual posture (height and torso sliders, presets), the hands (two palm
targets retargeted to arms, torso and height while engaged), the rate
limiter that turns all of it into a feasible command, the latency
bookkeeping and the recording state.  The console only maps widgets onto
these methods and renders what they report; tests drive the same methods.

Walking scheme (viser hotkeys are key-down only, so there is no key-up to end a
"hold"): each press of W/S, A/D or Q/E steps vx, vy or wz by one increment;
an axis keeps its value for :attr:`WalkScheme.key_grace_s` after its last press
(long enough to bridge the OS key auto-repeat delay, so holding a key ramps
the speed up and keeps it), then decays linearly to zero within
:attr:`WalkScheme.decay_s`.  Space stops at once.  The on-screen hold buttons set
a fixed speed for as long as their hold messages keep arriving and drop it to
zero :attr:`WalkScheme.hold_grace_s` after the last one.  The rate limiter
(``commands.MAX_RATE``) turns every step into a ramp.

Command stamps: ``stamp`` is when the command was sent; ``operator_stamp`` is
when the operator input it reflects was read -- the arrival time of the newest
input event consumed by that tick, or the tick's own sampling time when no new
event came in (the held input is re-read every tick).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import CONTROL_DT
from ulc_teleop.controller.processing import RateLimiter, ramp_within
from ulc_teleop.transport import messages as M
from ulc_teleop.transport.bus import Bus

log = logging.getLogger(__name__)

# A robot state older than this (local arrival time) is not used to correct the palms: the IK then holds its offsets.
STATE_FRESH_S = 0.1
RECORDER_STALE_S = 2.0  # no status for this long: no recorder (it reports 4 times a second)
VELOCITY_LOWER, VELOCITY_UPPER = np.array(C.LOWER[C.VELOCITY]), np.array(C.UPPER[C.VELOCITY])


# ---------------------------------------------------------------------------------------- walking


@dataclass(frozen=True)
class WalkScheme:
    step: tuple[float, float, float] = (0.1, 0.1, 0.3)  # vx m/s, vy m/s, wz rad/s per key press
    key_grace_s: float = 0.6
    decay_s: float = 1.0  # from the axis' full range to zero
    hold_grace_s: float = 0.2


# key -> (axis, sign): W/S forward/back, A/D left/right, Q/E turn left/right
WALK_KEYS: dict[str, tuple[int, int]] = {"W": (0, 1), "S": (0, -1), "A": (1, 1), "D": (1, -1), "Q": (2, 1), "E": (2, -1)}
# hold button -> (axis, value)
WALK_HOLDS: dict[str, tuple[int, float]] = {"forward": (0, 0.4), "back": (0, -0.3), "left": (2, 0.6), "right": (2, -0.6)}


class Walk:
    """The (vx, vy, wz) setpoint: stepped by key presses, set by hold buttons, decaying when left alone."""

    def __init__(self, scheme: WalkScheme = WalkScheme()):
        self.scheme = scheme
        self.target = np.zeros(3)
        self._until = np.zeros(3)  # per axis: hold the value until this time
        self._held = np.zeros(3, dtype=bool)  # per axis: set by a hold button (drops to 0) vs keys (decays)

    def press(self, key: str, now: float) -> None:
        axis, sign = WALK_KEYS[key]
        value = self.target[axis] + sign * self.scheme.step[axis]
        self.target[axis] = np.clip(value, VELOCITY_LOWER[axis], VELOCITY_UPPER[axis])
        self._until[axis], self._held[axis] = now + self.scheme.key_grace_s, False

    def hold(self, button: str, now: float) -> None:
        axis, value = WALK_HOLDS[button]
        self.target[axis] = value
        self._until[axis], self._held[axis] = now + self.scheme.hold_grace_s, True

    def drive(self, velocity: np.ndarray, now: float) -> None:
        """An analog setpoint for all three axes (a VR controller's sticks), held while it keeps
        arriving and dropped to zero like a hold button's once it stops."""
        self.target[:] = np.clip(np.nan_to_num(np.asarray(velocity, dtype=np.float64)), VELOCITY_LOWER, VELOCITY_UPPER)
        self._until[:], self._held[:] = now + self.scheme.hold_grace_s, True

    def stop(self) -> None:
        self.target[:] = 0.0
        self._until[:] = 0.0

    def step(self, now: float, dt: float) -> np.ndarray:
        idle = now > self._until
        self.target[idle & self._held] = 0.0
        decay = np.maximum(np.abs(VELOCITY_LOWER), VELOCITY_UPPER) / self.scheme.decay_s * dt
        fading = idle & ~self._held
        self.target[fading] = np.sign(self.target[fading]) * np.maximum(np.abs(self.target[fading]) - decay[fading], 0.0)
        return self.target.copy()


# ---------------------------------------------------------------------------------------- presets


def _arms(left: tuple[float, ...]) -> np.ndarray:
    """14 arm targets from the left arm's 7; the right arm mirrors it (roll and yaw joints flip sign)."""
    left = np.asarray(left, dtype=np.float64)
    return np.concatenate([left, left * np.array([1, -1, -1, 1, -1, 1, -1])])


@dataclass(frozen=True)
class Posture:
    height: float
    torso: tuple[float, float, float]  # yaw, roll, pitch
    arms: np.ndarray = field(default_factory=lambda: np.array(C.DEFAULT[C.ARMS]))


# Arm order per side: shoulder pitch, roll, yaw, elbow, wrist roll, pitch, yaw (pitch < 0 raises the arm forward).
PRESETS: dict[str, Posture] = {
    "home": Posture(float(C.DEFAULT[C.HEIGHT]), (0.0, 0.0, 0.0)),
    "squat": Posture(0.45, (0.0, 0.0, 0.35), _arms((-0.5, 0.15, 0.0, 0.8, 0.0, 0.0, 0.0))),
    "reach floor": Posture(0.40, (0.0, 0.0, 1.2), _arms((-1.3, 0.1, 0.0, 0.2, 0.0, 0.0, 0.0))),
    "carry": Posture(0.72, (0.0, 0.0, 0.05), _arms((-0.7, 0.1, 0.0, 1.0, 0.0, 0.0, 0.0))),
}


# ---------------------------------------------------------------------------------------- latency


@dataclass
class Latency:
    """Smoothed per-stage latencies in seconds (NaN until measured).

    input_to_retarget: input event arrival -> its retarget solve done (waiting for the tick included);
    retarget_to_command: solve done -> command sent;  input_to_command: event -> command sent (any input);
    command_to_state: command sent -> the first robot state that used it;  total: event -> that state.
    """

    input_to_retarget: float = float("nan")
    retarget_solve: float = float("nan")
    retarget_to_command: float = float("nan")
    input_to_command: float = float("nan")
    command_to_state: float = float("nan")
    total: float = float("nan")
    alpha: float = 0.2

    def record(self, name: str, seconds: float) -> None:
        old = getattr(self, name)
        setattr(self, name, seconds if np.isnan(old) else old + self.alpha * (seconds - old))


# ---------------------------------------------------------------------------------------- the operator


@dataclass
class Recording:
    """What the operator asked the recorder for; what it did comes back as its status (:meth:`Operator.recorder`)."""

    active: bool = False
    started: float = 0.0
    last_action: str = ""
    task: str = ""


class Operator:
    """All operator state, and the 50 Hz loop that turns it into ``cmd`` messages.

    Thread-safe: widget callbacks (viser's thread pool) and the control loop
    share one lock.  ``retargeter_factory`` builds the IK lazily (placo takes a
    second to load); ``None`` disables the hands.  ``palm_feedback`` feeds the
    measured palms back into the IK (the retargeter's palm feedback), for
    controllers that realise the whole-body posture the IK asks for, and keeps
    the IK inside the command range (``Retargeter.limit_to``) so that it asks
    for nothing the controller cannot realise.  The decoupled baseline's legs
    sway the upper body on their own, and feedback would turn that sway into
    arm motion the operator did not ask for; without feedback the IK solves
    unrestricted and its command is clipped into the range.
    """

    def __init__(self, bus: Bus, retargeter_factory: Callable[[], object] | None = None, scheme: WalkScheme = WalkScheme(),
                 command_range: dict[str, tuple[float, float]] | None = None, palm_feedback: bool = True):
        self.bus = bus
        self.palm_feedback = palm_feedback
        self.walk = Walk(scheme)
        # Every target is kept inside the controller's operational range (where it tracks without falling).
        self.lower, self.upper = C.range_bounds(command_range)
        self.manual = Posture(float(C.DEFAULT[C.HEIGHT]), (0.0, 0.0, 0.0))
        self.limiter = RateLimiter(dt=CONTROL_DT)
        self.latency = Latency()
        self.recording = Recording()
        self.last_command = C.default_command()
        self.seq = 0
        self.source = M.new_source("console")  # this operator's command stream, as the robot node tells streams apart
        self.hands_engaged = False
        self.hand_targets: tuple[np.ndarray, np.ndarray] | None = None
        self.hand_solution: tuple[np.ndarray, np.ndarray] | None = None  # IK palms (what is commanded)
        self.hand_error: np.ndarray | None = None  # (2,) m, the real palms' distances to their targets (fresh state only)
        self.retarget_result = None
        self.retargeter = None
        self.retargeter_error: str | None = None
        self.tick_error: str | None = None  # why the last tick sent no command (None: it did)
        self._retargeter_factory = retargeter_factory
        self._retargeter_ready = threading.Event()
        self._pending_input: float | None = None  # arrival time of the newest unconsumed input event
        self._pending_hand_input: float | None = None
        self._sent: dict[bytes, tuple[float, float | None]] = {}  # command bytes -> (sent, input stamp)
        self._sent_order: deque[bytes] = deque()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.state: M.RobotState | None = None
        self._state_arrival = 0.0  # local time.time() of the newest state
        self.state_arrived = threading.Event()  # set on every robot state (the console's view waits on it)
        self._state_sub = bus.subscribe("state", self._on_state)
        self._recorder = bus.latest("recorder")
        if retargeter_factory is None:
            self.retargeter_error = "hands disabled"
            self._retargeter_ready.set()

    # ---- inputs (called from widget callbacks) ---------------------------------------------------

    def _input(self) -> float:
        now = time.time()
        self._pending_input = now
        return now

    def press(self, key: str) -> None:
        with self._lock:
            self.walk.press(key, self._input())

    def hold(self, button: str) -> None:
        with self._lock:
            self.walk.hold(button, self._input())

    def drive(self, velocity: np.ndarray) -> None:
        with self._lock:
            self.walk.drive(velocity, self._input())

    def stop_walking(self) -> None:
        with self._lock:
            self._input()
            self.walk.stop()

    def set_posture(self, height: float | None = None, torso: tuple[float, float, float] | None = None) -> None:
        """Slider input; ignored while the hands drive the posture.  A non-finite value is refused
        (ValueError) here, where its sender sees it, not in the loop that streams the commands."""
        if not np.all(np.isfinite([0.0 if height is None else height, *(torso if torso is not None else ())])):
            raise ValueError(f"posture must be finite: height {height}, torso {torso}")
        if torso is not None and len(torso) != 3:
            raise ValueError(f"torso must be (yaw, roll, pitch), got {len(torso)} values")
        with self._lock:
            if self.hands_engaged:
                return
            self._input()
            self.manual = Posture(self.manual.height if height is None else float(height),
                                  self.manual.torso if torso is None else tuple(float(t) for t in torso), self.manual.arms)

    def apply_preset(self, name: str) -> Posture:
        """Release the hands and move to a preset posture; returns it (for the sliders)."""
        with self._lock:
            self._input()
            self.hands_engaged = False
            self.manual = PRESETS[name]
            return self.manual

    # ---- hands ----------------------------------------------------------------------------------

    def load_retargeter(self) -> None:
        """Build the IK (blocking, about a second); errors leave the hands disabled with a reason."""
        if self._retargeter_ready.is_set():
            return
        try:
            retargeter = self._retargeter_factory()
            if self.palm_feedback:  # feedback needs an IK that asks only for what the controller realises
                retargeter.limit_to(self.lower, self.upper)
            self.retargeter = retargeter
        except Exception as error:  # noqa: BLE001 -- placo missing or broken: the console still works without hands
            self.retargeter_error = f"retargeter unavailable: {error}"
        self._retargeter_ready.set()

    def engage_hands(self, timeout: float = 10.0) -> tuple[np.ndarray, np.ndarray] | None:
        """Start following the palm targets; they start at the robot's current palms (robot frame).

        Returns the (left, right) start poses, or None when no robot state or no IK is available.
        """
        self._retargeter_ready.wait(timeout)
        with self._lock:
            state = self.state
            if self.retargeter is None or state is None:
                return None
            from ulc_teleop.controller.frames import torso_yaw_roll_pitch

            torso = torso_yaw_roll_pitch(state.pelvis_quat, state.torso_quat)
            palms = self.retargeter.engage(q_joints=np.array(state.q), height=None, torso=torso)
            self.hand_targets = tuple(p.copy() for p in palms)
            self.hand_solution = tuple(p.copy() for p in palms)
            self.hand_error = None
            self.hands_engaged = True
            self._input()
            return palms

    def release_hands(self) -> Posture:
        """Stop following the palm targets; the posture stays where the hands left it."""
        with self._lock:
            self._input()
            if self.hands_engaged:
                value = self.limiter.value
                self.manual = Posture(float(value[C.HEIGHT]), tuple(float(v) for v in value[C.TORSO]), value[C.ARMS].copy())
            self.hands_engaged = False
            return self.manual

    def set_hand_target(self, side: str, pose: np.ndarray) -> None:
        """A palm target moved (gizmo drag): 4x4 pose in the robot frame (anything else: ValueError)."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError(f"a palm target must be a finite 4x4 pose, got shape {pose.shape}")
        if side not in ("left", "right"):
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        with self._lock:
            if self.hand_targets is None:
                return
            now = self._input()
            self._pending_hand_input = now
            left, right = self.hand_targets
            self.hand_targets = (pose.copy(), right) if side == "left" else (left, pose.copy())

    # ---- robot requests and episodes ------------------------------------------------------------

    def request(self, action: str) -> None:
        """E-stop, re-arm or reset the robot node; an e-stop also zeroes the walking setpoint."""
        with self._lock:
            self._input()
            if action in ("estop", "reset"):
                self.walk.stop()
            if action == "reset":
                self.hands_engaged = False
                self.manual = PRESETS["home"]
                self.limiter.reset(C.default_command())
        self.bus.publish("request", M.ControlRequest(action=action, stamp=time.time()))

    def recorder(self) -> M.RecorderStatus | None:
        """The recorder's newest status while it reports (a failed one stays: it was its last word), else None."""
        entry = self._recorder.snapshot()
        if entry is None or (not entry[0].failed and time.monotonic() - entry[1] > RECORDER_STALE_S):
            return None
        return entry[0]

    def is_recording(self) -> bool:
        """An episode is being recorded: as the recorder says, or without one reporting, as asked."""
        status = self.recorder()
        return self.recording.active if status is None else status.recording

    def episode(self, action: str, task: str = "") -> None:
        with self._lock:
            rec = self.recording
            if action == "start":
                rec.active, rec.started, rec.task = True, time.time(), task
            elif action in ("stop", "discard"):
                rec.active = False
            rec.last_action = action
        self.bus.publish("episode", M.EpisodeControl(action=action, stamp=time.time(), task=task.strip() or None))

    # ---- the control loop -----------------------------------------------------------------------

    def tick(self) -> np.ndarray:
        """One control step: sample inputs, retarget, rate-limit, publish; returns the command sent."""
        with self._lock:
            now = time.time()
            event, self._pending_input = self._pending_input, None
            hand_event, self._pending_hand_input = self._pending_hand_input, None
            target = np.empty(C.DIM)
            target[C.VELOCITY] = self.walk.step(now, CONTROL_DT)
            target[C.HEIGHT] = self.manual.height
            target[C.TORSO] = self.manual.torso
            target[C.ARMS] = self.manual.arms
            solved_at = None
            if self.hands_engaged and self.retargeter is not None and self.hand_targets is not None:
                measured = self._measured_palms(now)
                if measured is not None:
                    self.hand_error = np.array([np.linalg.norm(m[:3, 3] - t[:3, 3]) for m, t in zip(measured, self.hand_targets)])
                result = self.retargeter.solve(*self.hand_targets, measured=measured if self.palm_feedback else None,
                                               walking=bool(np.any(target[C.VELOCITY] != 0.0)))
                solved_at = time.time()
                target = result.apply_to(target)
                self.retarget_result = result
                self.hand_solution = self.retargeter.palm_poses()
                self.latency.record("retarget_solve", result.solve_seconds)
            values = ramp_within(self.limiter, target, self.lower, self.upper)
            self.seq += 1
            stamp = time.time()
            message = M.Command(values=values, seq=self.seq, stamp=stamp, operator_stamp=now if event is None else event,
                                source=self.source)
            if event is not None:
                self.latency.record("input_to_command", stamp - event)
            if hand_event is not None and solved_at is not None:
                self.latency.record("input_to_retarget", solved_at - hand_event)
                self.latency.record("retarget_to_command", stamp - solved_at)
            self._remember(values, stamp, event)
            self.last_command = values
        self.bus.publish("cmd", message)
        return values

    def _measured_palms(self, now: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The real palms in the robot frame from the newest state, or None when it is stale or unusable."""
        state = self.state
        if state is None or now - self._state_arrival > STATE_FRESH_S:
            return None
        try:
            return self.retargeter.measured_palms(state.q, state.pelvis_quat)
        except ValueError:  # a non-finite state sample: hold the offsets, the safety layer deals with the robot
            return None

    def _remember(self, values: np.ndarray, stamp: float, event: float | None) -> None:
        """Keep when each distinct command was first sent, to time its arrival in the robot state."""
        key = values.tobytes()
        if key not in self._sent:
            self._sent[key] = (stamp, event)
            self._sent_order.append(key)
        while self._sent_order:
            oldest = self._sent.get(self._sent_order[0])
            if oldest is not None and len(self._sent_order) <= 500 and oldest[0] >= stamp - 2.0:
                break
            self._sent.pop(self._sent_order.popleft(), None)  # expired, or already matched by a state

    def _on_state(self, state: M.RobotState) -> None:
        self.state = state
        self._state_arrival = time.time()
        self.state_arrived.set()
        if state.command is None:
            return
        with self._lock:
            sent = self._sent.pop(state.command.tobytes(), None)
            if sent is not None:
                self.latency.record("command_to_state", state.stamp - sent[0])
                if sent[1] is not None:
                    self.latency.record("total", state.stamp - sent[1])

    def run(self) -> None:
        """Tick at CONTROL_HZ until :meth:`stop` (drift-free pacing).

        A tick that raises sends nothing (the robot's watchdog holds it once the stream goes
        stale), is logged once per distinct error and kept in :attr:`tick_error` for the console
        until a tick succeeds; the loop goes on, so the stream resumes when its cause is gone.
        """
        period = CONTROL_DT
        next_tick = time.perf_counter()
        while not self._stop.is_set():
            try:
                self.tick()
                self.tick_error = None
            except Exception as error:  # noqa: BLE001 -- one bad tick must not end the operator's stream
                message = f"{type(error).__name__}: {error}"
                if message != self.tick_error:
                    log.exception("operator tick failed; no command sent")
                self.tick_error = message
            next_tick += period
            delay = next_tick - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_tick = time.perf_counter()  # fell behind: don't burst to catch up

    def start(self) -> Operator:
        """Start streaming commands now; the IK loads beside it (hands become available when it is ready)."""
        threading.Thread(target=self.load_retargeter, name="retargeter-load", daemon=True).start()
        self._thread = threading.Thread(target=self.run, name="operator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._state_sub.undeclare()
        self._recorder.undeclare()
