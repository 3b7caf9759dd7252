"""The ULC policy at run time: observation, ONNX inference, action processing.

Observation (one frame, 118 values, terms in this order, each ``(x − offset)·scale``)::

    joint_pos      29   q − q_default            scale 1.0
    joint_vel      29   q̇                        scale 0.05
    base_ang_vel    3   pelvis gyro, body frame   scale 0.25
    gravity         3   projected gravity         scale 1.0
    last_action    29   a_{t−1} (raw policy out)  scale 1.0
    command        21   ULC command − default     scale 1.0
    gait_phase      4   sin/cos of the two-foot gait clock (``gait.GaitClock``)

The gait clock is the one addition to the paper's observation: it runs from
the velocity command alone (standing parks it), so the policy needs nothing the
operator does not send, and it makes the DAgger warm start from the
clock-driven locomotion teacher well posed.

The policy input is the last ``HISTORY`` (6) frames concatenated oldest
first.  Action: q* = 0.25·a + q_default for the legs; the 14 arm joints are
residual, q* = 0.25·a + q_desired with q_desired the (interpolated) arm
command, as in the paper.  The waist is residual too (:data:`RESIDUAL_JOINTS`),
on the angles the torso command asks of it (``commands.commanded_joint_angles``):
the paper learns the waist from the torso rewards alone, whose weights
(0.25–0.5) were too faint for 2 cores' batches to find (docs/results.md), so
here the policy learns only the balance and the hip share of a bow.  A policy
lists its residual joints and its action scales (0.25, or one per joint where
the waist's differ: :func:`action_scales`) in its metadata; the runtime honours
both (a policy trained with residual arms only runs as it was trained).
:data:`OBSERVATION` is the single definition used by the training env and this
runtime, and it is written into every exported policy's metadata so a policy
always carries the layout it was trained with.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import CONTROL_DT, CONTROL_HZ, Controller
from ulc_teleop.controller.frames import projected_gravity, rot_x, rot_y, rot_z, torso_yaw_roll_pitch, waist_angles_for_torso
from ulc_teleop.controller.gait import GaitClock
from ulc_teleop.controller.integral_action import TORSO_INTEGRAL_LIMIT, ArmIntegrator, TorsoIntegrator
from ulc_teleop.robots.base import LowState
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS, WAIST_JOINTS

POLICY_DIR = Path(__file__).parent / "policies"
HISTORY = 6
ACTION_SCALE = 0.25
ACTION_CLIP = 100.0  # |a| bound, in training (rsl-rl's clip_actions) and here: targets and next tick's last action
NUM_ACTIONS = G1_JOINTS.count
# Seconds each command field is led by at run time (:class:`CommandLead`), the leads at which the
# policy tracked ramped goals best: 0.3 s on its walking speed, 0.2 s on its torso.  Measured on
# ulc_g1_v12 over the check's whole-space goals (5 seeds): E_v 0.213 → 0.192 with vx and vy led,
# E_p 0.232 → 0.221 and E_r 0.115 → 0.106 with the torso's roll and pitch, E_y 0.143 → 0.105 with its
# yaw (E_ω 0.200 → 0.217).  Led longer the torso tracks worse (E_p 0.233 at 0.35 s), and a led yaw rate
# costs E_ω (0.204 at 0.1 s), so it is not (docs/results.md items 48 and 68).
COMMAND_LEAD_S: dict[str, float] = {"vx": 0.3, "vy": 0.3, "torso_yaw": 0.2, "torso_roll": 0.2, "torso_pitch": 0.2}


def action_scales(waist: tuple[float, float, float] = (ACTION_SCALE,) * 3) -> np.ndarray:
    """The per-joint action scale (29,): ``ACTION_SCALE`` for every joint but the waist's (yaw, roll, pitch).

    A smaller waist scale shrinks what the policy can add to the angles the
    torso command asks of the waist; 0 leaves that axis to the command and the
    torso integrator alone (why: ``training.config.ActionsCfg.waist_action_scale``).
    """
    waist = np.asarray(waist, dtype=np.float64)
    if waist.shape != (len(WAIST_JOINTS),) or not np.all(np.isfinite(waist)) or np.any(waist < 0.0):
        raise ValueError(f"waist action scales must be {len(WAIST_JOINTS)} finite numbers >= 0, not {waist.tolist()!r}")
    scales = np.full(NUM_ACTIONS, ACTION_SCALE)
    scales[list(WAIST_JOINTS)] = waist
    return scales


@dataclass(frozen=True)
class ObsTerm:
    name: str
    size: int
    scale: float


OBSERVATION: tuple[ObsTerm, ...] = (
    ObsTerm("joint_pos", NUM_ACTIONS, 1.0),
    ObsTerm("joint_vel", NUM_ACTIONS, 0.05),
    ObsTerm("base_ang_vel", 3, 0.25),
    ObsTerm("gravity", 3, 1.0),
    ObsTerm("last_action", NUM_ACTIONS, 1.0),
    ObsTerm("command", C.DIM, 1.0),
    ObsTerm("gait_phase", 4, 1.0),
)
FRAME_DIM = sum(t.size for t in OBSERVATION)
OBS_DIM = FRAME_DIM * HISTORY
_SCALES = np.concatenate([np.full(t.size, t.scale) for t in OBSERVATION])


def observation_frame(q, dq, gyro, gravity, last_action, command, gait_phase) -> np.ndarray:
    """One observation frame; every argument may carry a leading batch dimension."""
    raw = np.concatenate(
        [np.asarray(q) - G1_JOINTS.default, dq, gyro, gravity, last_action, np.asarray(command) - C.DEFAULT, gait_phase], axis=-1
    )
    return raw * _SCALES


class IncompatiblePolicy(ValueError):
    """A policy whose metadata does not match this runtime's layout."""


RESIDUAL_JOINTS: tuple[int, ...] = C.COMMANDED_JOINTS  # what this version trains; see the module docstring


def joint_targets(action: np.ndarray, command: np.ndarray, residual_joints=RESIDUAL_JOINTS, scale=ACTION_SCALE,
                  pelvis_quat: np.ndarray | None = None) -> np.ndarray:
    """Policy action (…, 29) and ULC command (…, 21) → joint position targets (…, 29); ``scale``: a
    number or the per-joint scales (:func:`action_scales`).

    ``pelvis_quat`` (…, 4) given, the waist's residual is on the angles that put the
    torso at the command with the pelvis tilted as it is
    (:func:`frames.waist_angles_for_torso`), not on the command's angles, which
    do so only with the pelvis level (why: ``training.config.ActionsCfg.compensate_pelvis_tilt``).
    """
    base = np.broadcast_to(G1_JOINTS.default, np.shape(action)).copy()
    base[..., list(residual_joints)] = C.commanded_joint_angles(command, residual_joints)
    if pelvis_quat is not None:
        if not set(WAIST_JOINTS) <= set(residual_joints):
            raise ValueError("the pelvis tilt is compensated on a residual waist only")
        waist = list(WAIST_JOINTS)
        angles = waist_angles_for_torso(pelvis_quat, np.asarray(command)[..., C.TORSO])
        base[..., waist] = np.clip(angles, G1_JOINTS.lower[waist], G1_JOINTS.upper[waist])
    return scale * np.asarray(action) + base


# Arm commands are limited jointly as well as per joint: with every arm joint at an
# end of its trained range at once (what the per-field clamp makes of a far reach)
# the 46.8 M-step policy fell in 5 of 6 walking probes, and this limit cut its
# whole-space falls from 93 % to 50 % (docs/results.md, item 22).  The size is
# the norm of the arm's deviation from the default with each joint's deviation in
# units of its trained range on that side; uniform training goals have an RMS size
# of sqrt(7/3) per arm.
ARM_SIDES = (slice(C.ARMS.start, C.ARMS.start + 7), slice(C.ARMS.start + 7, C.ARMS.stop))
ARM_EXCURSION_LIMIT = float(np.sqrt(7 / 3))


def limit_arm_excursion(command: np.ndarray, low: np.ndarray, high: np.ndarray, limit: float = ARM_EXCURSION_LIMIT) -> np.ndarray:
    """Scale each arm's deviation from the default towards it so its size (see above) is at most ``limit``."""
    command = np.array(command, dtype=np.float64)
    deviation = command - C.DEFAULT
    reach = np.where(deviation > 0, high - C.DEFAULT, C.DEFAULT - low)
    size = np.divide(deviation, reach, out=np.zeros_like(deviation), where=reach > 0)
    for arm in ARM_SIDES:
        norm = np.linalg.norm(size[..., arm], axis=-1, keepdims=True)
        factor = np.minimum(1.0, limit / np.maximum(norm, 1e-12))
        command[..., arm] = C.DEFAULT[arm] + factor * deviation[..., arm]
    return command


def residual_joints_of(meta: dict) -> tuple[int, ...]:
    """The residual joints a policy's metadata lists, as indices; arms must be among them."""
    names = meta.get("residual_joints", [])
    unknown = set(names) - {G1_JOINTS.names[i] for i in C.COMMANDED_JOINTS}
    if unknown or not {G1_JOINTS.names[i] for i in ARM_JOINTS} <= set(names):
        raise IncompatiblePolicy(f"policy metadata 'residual_joints' not supported by this runtime: {names!r}")
    return tuple(sorted(G1_JOINTS.index[n] for n in names))


def lean_for_squat(command: np.ndarray, squat: dict) -> np.ndarray:
    """``command`` (…, 21) with its torso pitch raised to the most backward the waist reaches over the balanced squat at its height.

    Below ~0.53 m the ankles' dorsiflexion limit pitches the pelvis forward further
    than the waist can pitch back (``training.posture``), so an upright torso puts the
    centre of mass behind the feet and the robot steps backwards to stay up: held at
    0.35 m and upright, the 442.2 M-step policy moved back at 0.44 m/s, and at the
    squat's 0.30 rad lean at 0.18 m/s (docs/results.md, item 46).

    The torso command is in the pelvis heading frame and the waist pitches about the
    twisted torso's own axis, so what the squat's forward pelvis pitch does to the
    torso's pitch depends on the twist: untwisted it adds to it, twisted 90° it is a
    roll, turned back it subtracts.  With the pelvis pitched φ the waist pitch the
    command needs is exactly ``p − β(φ)``, β = atan2(A₂₀, A₂₂) for A =
    Ry(−φ)·Rz(yaw)·Rx(roll); the floor is the lowest pitch the waist's back limit
    reaches with the pelvis anywhere from the squat's pitch to ``pelvis_pitch_max``
    (a bow tilts it further).  Only the floor: lowering deep bows the twist puts out
    of reach, too, made ulc_g1_v8's E_p worse (0.308 against 0.273; item 50).
    ``squat``: a policy metadata's ``squat_torso_reach``, ``{"height": [...],
    "pelvis_pitch": [...], "pelvis_pitch_max": φ_max, "waist_pitch_low": w}``, and
    optionally ``"pelvis_pitch_offset"`` (rad, added to the squat's pitch, down to
    upright): a policy whose squats pitch its pelvis less than the balanced squat's
    leans back further.  ulc_g1_v12 stops 7–10 cm above a deep squat's height with its
    pelvis 0.41–0.45 rad forward, where the table says 0.65–0.77; its floor at −0.3
    rad leaves it upright at 0.35 m without stepping back (item 68).
    """
    command = np.array(command, dtype=np.float64)
    pitch = C.index("torso_pitch")
    yaw, roll = command[..., C.index("torso_yaw")], command[..., C.index("torso_roll")]
    squat_pitch = np.maximum(np.interp(command[..., C.HEIGHT], squat["height"], squat["pelvis_pitch"])
                             + squat.get("pelvis_pitch_offset", 0.0), 0.0)
    betas = []
    for pelvis in (squat_pitch, np.full_like(squat_pitch, squat["pelvis_pitch_max"])):
        a = rot_y(-pelvis) @ rot_z(yaw) @ rot_x(roll)
        betas.append(np.arctan2(a[..., 2, 0], a[..., 2, 2]))
    command[..., pitch] = np.maximum(command[..., pitch], np.minimum(*betas) + squat["waist_pitch_low"])
    return command


class CommandLead:
    """Leads command fields by ``τ·dc/dt``: the command the policy reaches ``τ`` seconds later.

    A trained policy answers a ramp in its command late (its own dynamics), so a
    ramped goal is tracked behind the ramp.  The rate is the difference of
    successive ticks' commands; the lead is bounded by ``τ·commands.MAX_RATE``,
    the most a rate-limited operator stream ever asks, so a jump (a delayed
    release, a stale stream dropped to the hold) leads by that much for one tick
    instead of by the jump over 20 ms.  A non-finite command leads nothing.
    The difference is not filtered: a jittery stream reaches the policy amplified
    (an alternating ±a as ±(1 + 2τ/dt)·a, within the bound), and a first-order
    filter's lag cost the check's E_v more than the lead gave (item 68).
    """

    def __init__(self, lead_s: dict[str, float]):
        self.tau = np.zeros(C.DIM)
        for field, seconds in lead_s.items():
            if not (np.isfinite(seconds) and seconds >= 0.0):
                raise ValueError(f"command lead for {field!r} must be a finite number of seconds >= 0, not {seconds!r}")
            self.tau[C.index(field)] = seconds
        self.bound = self.tau * C.MAX_RATE
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        self._previous = None

    def __call__(self, command: np.ndarray) -> np.ndarray:
        previous, self._previous = self._previous, np.array(command, dtype=np.float64)
        if previous is None or not self.tau.any():
            return command
        with np.errstate(invalid="ignore"):
            lead = np.clip(self.tau * (self._previous - previous) / CONTROL_DT, -self.bound, self.bound)
        return command + np.where(np.isfinite(lead), lead, 0.0)


def metadata_for_export(action_scale: np.ndarray | None = None, **training_info) -> dict:
    """Everything a runtime needs to run a policy, plus where it came from; ``action_scale``: the
    per-joint scales the policy was trained with (None: ``ACTION_SCALE`` on every joint)."""
    return {
        "format": "ulc_teleop.policy/1",
        "joint_names": list(G1_JOINTS.names),
        "default_pose": G1_JOINTS.default.tolist(),
        "kp": G1_JOINTS.kp.tolist(),
        "kd": G1_JOINTS.kd.tolist(),
        "action_scale": ACTION_SCALE if action_scale is None else [float(x) for x in action_scale],
        "residual_joints": [G1_JOINTS.names[i] for i in RESIDUAL_JOINTS],
        "observation": [asdict(t) for t in OBSERVATION],
        "history": HISTORY,
        "command_fields": list(C.FIELDS),
        "command_default": C.DEFAULT.tolist(),
        "command_lower": C.LOWER.tolist(),
        "command_upper": C.UPPER.tolist(),
        "control_hz": CONTROL_HZ,
        "command_lead_s": dict(COMMAND_LEAD_S),
        "onnx_input": "obs",
        "onnx_output": "actions",
        **training_info,
    }


def check_metadata(meta: dict) -> tuple[int, ...]:
    """Refuse a policy this runtime cannot run; return its residual joints."""
    expected = metadata_for_export()
    for key in ("joint_names", "observation", "history", "command_fields"):
        if meta.get(key) != expected[key]:
            raise IncompatiblePolicy(f"policy metadata {key!r} does not match this runtime: {meta.get(key)!r}")
    action_scales_of(meta)
    if not np.allclose(meta["default_pose"], expected["default_pose"]) or not np.allclose(meta["command_default"], expected["command_default"]):
        raise IncompatiblePolicy("policy was trained around a different default pose or default command")
    # The motors it learned to drive and the command box its inputs were scaled in: a policy run on
    # other gains, at another rate or with another box runs on a robot it has never balanced.
    for key, what in (("kp", "stiffness"), ("kd", "damping"), ("command_lower", "command space"),
                      ("command_upper", "command space")):
        if np.shape(meta.get(key)) != np.shape(expected[key]) or not np.allclose(meta[key], expected[key]):
            raise IncompatiblePolicy(f"policy was trained with another {what} ({key!r}) than this runtime's")
    if meta.get("control_hz") != expected["control_hz"]:
        raise IncompatiblePolicy(f"policy was trained at {meta.get('control_hz')} Hz, this runtime runs at {CONTROL_HZ:g} Hz")
    return residual_joints_of(meta)


def action_scales_of(meta: dict) -> np.ndarray:
    """The per-joint action scales (29,) a policy's metadata gives: ``ACTION_SCALE`` as one number
    (every policy before the waist had its own), or 29 numbers that differ from it on the waist only."""
    scale = meta.get("action_scale")
    if scale == ACTION_SCALE:
        return action_scales()
    try:
        scales = np.asarray(scale, dtype=np.float64)
        if scales.shape != (NUM_ACTIONS,):
            raise ValueError
        expected = action_scales(scales[list(WAIST_JOINTS)])
    except (TypeError, ValueError):
        raise IncompatiblePolicy(f"policy metadata 'action_scale' not supported by this runtime: {scale!r}") from None
    if not np.array_equal(scales, expected):
        raise IncompatiblePolicy(f"policy metadata 'action_scale' differs from {ACTION_SCALE} off the waist: {scale!r}")
    return scales


def newest_policy(directory: Path = POLICY_DIR) -> Path:
    """The policy in ``directory`` exported last (its metadata's ``exported_at``, ISO 8601 UTC), not
    the last by name: ``ulc_g1_20270101_…`` sorts before ``ulc_g1_v8_…``."""
    def exported_at(path: Path) -> str:
        try:
            return str(json.loads(path.with_suffix(".json").read_text()).get("exported_at", ""))
        except (OSError, ValueError):
            return ""  # unreadable metadata: the runtime refuses it when it loads, it is not picked over another

    candidates = sorted(directory.glob("*.onnx"), key=lambda path: (exported_at(path), path.name))
    if not candidates:
        raise FileNotFoundError(f"no trained ULC policy shipped in {directory}; train one with `ulc-teleop train`")
    return candidates[-1]


class UlcController(Controller):
    """Runs an exported ULC policy (ONNX + metadata JSON beside it)."""

    name = "ulc"
    capabilities = ("velocity", "yaw_rate", "height", "torso_yaw", "torso_pitch", "torso_roll", "arms")

    def __init__(self, onnx_path: Path, trained_ranges: bool = False):
        import onnxruntime as ort

        self.path = Path(onnx_path)
        metadata = self.path.with_suffix(".json").read_bytes()
        self.metadata = json.loads(metadata)
        self.residual_joints = check_metadata(self.metadata)
        self.action_scale = action_scales_of(self.metadata)
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        self._onnx_input, self._onnx_output = self.metadata.get("onnx_input", "obs"), self.metadata.get("onnx_output", "actions")
        # The metadata's digest too: the same network run with another lead or squat floor is another
        # controller, and evaluations, the console and recorded datasets say which.
        self.policy_version = (f"{self.path.stem}@{self.metadata.get('steps_trained', 0)}"
                               f"#{hashlib.sha256(metadata).hexdigest()[:8]}")
        # Evaluated over the whole command space (the paper's protocol) unless
        # asked to stay inside the ranges the curriculum reached (metadata).
        self.ranges_reached = self.metadata.get("command_ranges_reached", {})
        self.command_range = dict(self.ranges_reached) if trained_ranges else {}
        # Commands are clamped into the ranges the policy was trained on: beyond
        # them it has never balanced, so the robot goes to the nearest pose it knows
        # (and each arm's joint deviations together: ``limit_arm_excursion``).
        self.trained_low, self.trained_high = C.range_bounds(self.ranges_reached)
        self.arm_excursion_limit = ARM_EXCURSION_LIMIT
        self._history = np.zeros((HISTORY, FRAME_DIM), dtype=np.float32)
        self._fresh = True  # the first observation fills the whole history
        self._last_action = np.zeros(NUM_ACTIONS)
        self._clock = GaitClock(1)
        self.arm_integrator = ArmIntegrator(1, float(self.metadata.get("arm_integral_gain", 0.0)))
        self.torso_integrator = TorsoIntegrator(1, float(self.metadata.get("torso_integral_gain", 0.0)),
                                                float(self.metadata.get("torso_integral_limit", TORSO_INTEGRAL_LIMIT)))
        self.compensate_pelvis_tilt = bool(self.metadata.get("compensate_pelvis_tilt", False))
        self.squat_torso_reach = self.metadata.get("squat_torso_reach")  # older policies: none
        self.command_lead = CommandLead(self.metadata.get("command_lead_s", {}))  # older policies: none

    @classmethod
    def load_default(cls) -> UlcController:
        return cls(newest_policy())

    def reset(self, state: LowState) -> None:
        self._last_action[:] = 0.0
        self._history[:] = 0.0
        self._clock.reset()
        self.arm_integrator.reset()
        self.torso_integrator.reset()
        self.command_lead.reset()
        self._fresh = True

    @property
    def last_residual(self) -> np.ndarray:
        """What the last action added to each joint's commanded (or default) angle, rad (29,):
        the scaled action, without the integrators' offsets."""
        return self.action_scale * self._last_action

    def observation(self, state: LowState, command: np.ndarray) -> np.ndarray:
        """The policy's input for this tick, with this tick's command and the gait phase stepped on it.

        One tick ahead of training: ``UlcEnv.step`` builds each observation at the end of a step, so
        the policy trained seeing the command and phase of the step before the one its action runs on.
        Given those here instead, ``ulc_g1_v9`` fell more (12 seeds, all four scenarios: 12 episodes of
        384 against 8; edge E_ω 0.445 against 0.426, whole space within 0.001; docs/results.md item
        54), so the runtime keeps the 20 ms lead.
        """
        self._clock.step(command[C.VELOCITY])
        frame = observation_frame(state.q, state.dq, state.pelvis_imu.gyroscope,
                                  projected_gravity(state.pelvis_imu.quaternion), self._last_action, command, self._clock.features()[0])
        if self._fresh:
            self._history[:] = frame  # start with a full history of the current frame
            self._fresh = False
        else:
            self._history = np.roll(self._history, -1, axis=0)
            self._history[-1] = frame
        return self._history.reshape(1, -1)

    def shape_command(self, command: np.ndarray) -> np.ndarray:
        """The command (…, 21) the policy is given for ``command``: clamped into the ranges it was
        trained on, each arm's excursion limited, and the torso pitch raised to the squat's floor."""
        command = limit_arm_excursion(np.clip(command, self.trained_low, self.trained_high), self.trained_low, self.trained_high,
                                      self.arm_excursion_limit)
        if self.squat_torso_reach is not None:
            command = lean_for_squat(command, self.squat_torso_reach)
        return command

    def compute(self, state: LowState, command: np.ndarray) -> np.ndarray:
        command = self.shape_command(self.command_lead(command))
        obs = self.observation(state, command).astype(np.float32)
        action = np.clip(self.session.run([self._onnx_output], {self._onnx_input: obs})[0][0].astype(np.float64),
                         -ACTION_CLIP, ACTION_CLIP)
        self._last_action = action
        targets = joint_targets(action, command, self.residual_joints, self.action_scale,
                                state.pelvis_imu.quaternion if self.compensate_pelvis_tilt else None)
        targets[ARM_JOINTS] += self.arm_integrator(state.q[ARM_JOINTS][None], C.commanded_joint_angles(command, ARM_JOINTS)[None])[0]
        torso = torso_yaw_roll_pitch(state.pelvis_imu.quaternion, state.torso_imu.quaternion)
        targets[WAIST_JOINTS] += self.torso_integrator(torso[None], command[None, C.TORSO])[0]
        return targets
