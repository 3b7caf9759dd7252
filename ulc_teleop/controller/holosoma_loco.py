"""Holosoma's published G1 29-DoF locomotion policy, run as the legs of a baseline.

The decoupled "HOMIE-style" baseline takes its legs from this RL policy and
drives arms and waist by PD to commanded targets.  This module only runs the
policy: it builds the observation exactly as ``holosoma_inference`` 0.1.3 does
at deployment, runs the ONNX network and turns the action into joint position
targets.  Which joints the caller actually sends to the robot is its business.

The model is ``holosoma_inference/models/loco/g1_29dof/ppo_g1_29dof.onnx``
from the PyPI package ``holosoma-inference==0.1.3``, an optional extra
(``pip install --no-deps holosoma-inference==0.1.3``; only the model file is
used, the package's own modules are never imported).

Facts, from the package's sources (``config/config_values/{observation,robot,
task,inference}.py``, ``policies/{base,locomotion}.py``,
``sdk/unitree/unitree_interface.py``) and the ONNX file itself:

Network
    An MLP (Gemm/ELU, 100 -> 512 -> 256 -> 128 -> 29, opset 13, no
    observation normaliser inside).  Input ``actor_obs`` float32 [1, 100],
    output ``action`` float32 [1, 29].  ONNX metadata keys: ``dof_names``,
    ``kp``, ``kd``, ``command_ranges``.  No ``action_scale`` key.

Observation (``actor_obs``, history length 1, i.e. no history)
    The terms are concatenated in *sorted name order* (``sorted(term_names)``
    in ``BasePolicy._initialize_history_state``), each multiplied by its scale
    and cast to float32:

    ====== ================= ==== ===== ============================================
    slice  term              size scale value
    ====== ================= ==== ===== ============================================
    0:29   actions           29   1.0   previous raw network output (clipped, *unscaled*)
    29:32  base_ang_vel      3    0.25  pelvis IMU gyro, body frame, rad/s
    32:33  command_ang_vel   1    1.0   wz, rad/s
    33:35  command_lin_vel   2    1.0   vx, vy, m/s
    35:37  cos_phase         2    1.0   cos(phase_left), cos(phase_right)
    37:66  dof_pos           29   1.0   q - default_pose, rad
    66:95  dof_vel           29   0.05  dq, rad/s
    95:98  projected_gravity 3    1.0   R_pelvis^T (0, 0, -1) from the IMU quaternion
    98:100 sin_phase         2    1.0   sin(phase_left), sin(phase_right)
    ====== ================= ==== ===== ============================================

    (The config also lists ``base_lin_vel`` with scale 2.0, but it is not in
    ``actor_obs``.  There is no height, stand-flag or waist command term.)

Joint order
    The ONNX ``dof_names`` and the robot config's ``dof_names`` are the Unitree
    DDS motor order (``motor2joint``/``joint2motor`` are the identity for G1),
    i.e. exactly ``G1_JOINTS.names``.  The mapping below is built from the
    metadata names anyway and checked against ``G1_JOINTS``.

Default pose (policy = DDS order, rad; ``default_dof_angles``, not in the ONNX)
    legs (each side) hip_pitch -0.312, hip_roll 0, hip_yaw 0, knee 0.669,
    ankle_pitch -0.363, ankle_roll 0; waist 0, 0, 0; left arm 0.2, 0.2, 0,
    0.6, 0, 0, 0; right arm 0.2, -0.2, 0, 0.6, 0, 0, 0.  Equal to
    ``G1_JOINTS.default``.

Action
    ``a = clip(net(obs), -100, 100)``; ``a`` is stored as next tick's
    ``actions`` term; ``q_target = default_pose + 0.25 * a`` for all 29 joints
    (scalar ``policy_action_scale`` 0.25; the per-joint "effort/kp" scales in
    the package are only for the WBT policies).  No clipping to joint limits;
    sent with dq_target = 0, tau_ff = 0.

PD gains (ONNX metadata, DDS order; equal to ``G1_JOINTS.kp``/``kd`` but for the shoulders'
and elbows' kd, which this project raises to ``description.ARM_DAMPING``)
    kp: hip_pitch/hip_yaw/waist_yaw 40.179238471, hip_roll/knee 99.098427777,
    ankles/waist_roll/waist_pitch 28.501246196, shoulders/elbow/wrist_roll
    14.250623098, wrist_pitch/wrist_yaw 16.778327481.
    kd: 2.557889765, 6.308801854, 1.814445687, 0.907222843, 1.068141502
    respectively.

Control rate and gait phase
    ``rl_rate`` 50 Hz, ``gait_period`` 1.0 s, so ``phase_dt = 2*pi/(50*1.0)``.
    Phase is a 2-vector (left, right) in [-pi, pi), initialised (and reset on
    policy start) to (0, pi).  Every tick, *before* the observation is built:
    ``phase = fmod(phase + phase_dt + pi, 2*pi) - pi``; then if
    ``|(vx, vy)| < 0.01`` and ``|wz| < 0.01`` the robot is standing and
    ``phase = (pi, pi)`` (so sin = (0, 0), cos = (-1, -1)); else, on the first
    moving tick after standing, ``phase = (0, pi)`` (without the advance).

Commands
    ``command_lin_vel = (vx, vy)``, ``command_ang_vel = (wz,)``; nothing else.
    Training ranges (ONNX ``command_ranges``): lin_vel_x, lin_vel_y and
    ang_vel_yaw in [-1, 1] (heading [-3.14, 3.14] is a training-only term).
    The package's ROS2 input clamps commands to that range; here they are
    clipped to the metadata ranges too (``clip_command=True``).  In the
    package the velocity is multiplied by a walk/stand toggle (zero until
    "walk"); here the caller's command is used directly, so zero means stand.
"""

from __future__ import annotations

import importlib.resources
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ulc_teleop.controller.base import CONTROL_HZ
from ulc_teleop.controller.gait import GaitClock
from ulc_teleop.robots.g1.joints import G1_JOINTS

PACKAGE = "holosoma_inference"
PACKAGE_PIN = "holosoma-inference==0.1.3"
MODEL_RESOURCE = "models/loco/g1_29dof/ppo_g1_29dof.onnx"
INSTALL_HINT = f"pip install --no-deps {PACKAGE_PIN}"

CONTROL_DT = 1.0 / CONTROL_HZ
ACTION_SCALE = 0.25
ACTION_CLIP = 100.0
NUM_DOFS = 29


@dataclass(frozen=True)
class ObsTerm:
    name: str
    size: int
    scale: float


# actor_obs terms in the order they are concatenated (sorted by name).
OBS_TERMS: tuple[ObsTerm, ...] = tuple(
    sorted(
        (
            ObsTerm("base_ang_vel", 3, 0.25),
            ObsTerm("projected_gravity", 3, 1.0),
            ObsTerm("command_lin_vel", 2, 1.0),
            ObsTerm("command_ang_vel", 1, 1.0),
            ObsTerm("dof_pos", NUM_DOFS, 1.0),
            ObsTerm("dof_vel", NUM_DOFS, 0.05),
            ObsTerm("actions", NUM_DOFS, 1.0),
            ObsTerm("sin_phase", 2, 1.0),
            ObsTerm("cos_phase", 2, 1.0),
        ),
        key=lambda t: t.name,
    )
)


def _slices(terms: Sequence[ObsTerm]) -> dict[str, slice]:
    out, start = {}, 0
    for term in terms:
        out[term.name] = slice(start, start + term.size)
        start += term.size
    return out


OBS_SLICES: dict[str, slice] = _slices(OBS_TERMS)
OBS_SCALES: dict[str, float] = {t.name: t.scale for t in OBS_TERMS}
OBS_DIM = sum(t.size for t in OBS_TERMS)

# The policy's default joint pose (holosoma robot config ``default_dof_angles``),
# in the policy's joint order, which is the DDS motor order.
POLICY_DEFAULT_POSE: tuple[float, ...] = (
    -0.312, 0.0, 0.0, 0.669, -0.363, 0.0,  # left leg
    -0.312, 0.0, 0.0, 0.669, -0.363, 0.0,  # right leg
    0.0, 0.0, 0.0,  # waist
    0.2, 0.2, 0.0, 0.6, 0.0, 0.0, 0.0,  # left arm
    0.2, -0.2, 0.0, 0.6, 0.0, 0.0, 0.0,  # right arm
)  # fmt: skip


class HolosomaNotInstalledError(ImportError):
    """The optional ``holosoma-inference`` package (or onnxruntime) is missing."""


def model_path() -> Path:
    """Filesystem path of the packaged ``ppo_g1_29dof.onnx``."""
    try:
        root = importlib.resources.files(PACKAGE)
    except ModuleNotFoundError as exc:
        raise HolosomaNotInstalledError(
            f"The Holosoma locomotion baseline needs the optional package {PACKAGE_PIN}, "
            f"which is not installed. Install it with: {INSTALL_HINT}"
        ) from exc
    resource = root.joinpath(MODEL_RESOURCE)
    if not resource.is_file():
        raise HolosomaNotInstalledError(
            f"{PACKAGE} is installed but {MODEL_RESOURCE} is missing from it; "
            f"reinstall the pinned version: {INSTALL_HINT}"
        )
    return Path(str(resource))


def _vector(name: str, value, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64).reshape(-1)
    if array.shape != (size,):
        raise ValueError(f"{name} must have {size} elements, got shape {np.shape(value)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values")
    return array


def _frozen(array) -> np.ndarray:
    out = np.array(array, dtype=np.float64)
    out.setflags(write=False)
    return out


class HolosomaLocomotionPolicy:
    """Stateful runner for Holosoma's G1 29-DoF PPO locomotion policy.

    Call :meth:`act` once per 50 Hz control tick.  All joint vectors in and out
    are in DDS motor order (``G1_JOINTS.names``).  The object keeps the last
    action and the gait phase; :meth:`reset` restores the start state.
    """

    control_dt: float = CONTROL_DT
    action_scale: float = ACTION_SCALE

    def __init__(self, path: str | Path | None = None, *, clip_command: bool = True, intra_op_threads: int = 1):
        try:
            import onnxruntime
        except ModuleNotFoundError as exc:  # pragma: no cover - onnxruntime is in the venv
            raise HolosomaNotInstalledError("onnxruntime is required to run the Holosoma policy") from exc

        self.model_path = Path(path) if path is not None else model_path()
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = intra_op_threads
        options.inter_op_num_threads = 1
        options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
        self._session = onnxruntime.InferenceSession(
            str(self.model_path), sess_options=options, providers=["CPUExecutionProvider"]
        )
        (inp,) = self._session.get_inputs()
        (out,) = self._session.get_outputs()
        if list(inp.shape) != [1, OBS_DIM] or list(out.shape) != [1, NUM_DOFS]:
            raise ValueError(f"unexpected model signature {inp.name}{inp.shape} -> {out.name}{out.shape}")
        self._input_name, self._output_name = inp.name, out.name

        meta = {k: json.loads(v) for k, v in self._session.get_modelmeta().custom_metadata_map.items()}
        self.policy_joint_names: tuple[str, ...] = tuple(meta["dof_names"])
        if sorted(self.policy_joint_names) != sorted(G1_JOINTS.names):
            raise ValueError("the policy's dof_names are not the G1 29-DoF joints")
        # policy[i] = dds[_dds_of_policy[i]]; dds[j] = policy[_policy_of_dds[j]]
        self._dds_of_policy = G1_JOINTS.indices(self.policy_joint_names)
        self._policy_of_dds = np.argsort(self._dds_of_policy)

        self.kp = _frozen(self.to_dds(np.asarray(meta["kp"], dtype=np.float64)))
        self.kd = _frozen(self.to_dds(np.asarray(meta["kd"], dtype=np.float64)))
        ranges = meta.get("command_ranges", {})
        bounds = [ranges.get(k, (-np.inf, np.inf)) for k in ("lin_vel_x", "lin_vel_y", "ang_vel_yaw")]
        self.command_low = _frozen([lo for lo, _ in bounds])
        self.command_high = _frozen([hi for _, hi in bounds])
        self.clip_command = clip_command

        # Policy default pose is given in policy order.
        self._default_policy = np.asarray(POLICY_DEFAULT_POSE, dtype=np.float64)
        self.default_pose = _frozen(self.to_dds(self._default_policy))

        self._obs = np.zeros((1, OBS_DIM), dtype=np.float32)
        self.reset()

    # ------------------------------------------------------------------ order

    def to_policy(self, x_dds) -> np.ndarray:
        """Reorder a 29-vector from DDS motor order to the policy's joint order."""
        return np.asarray(x_dds)[..., self._dds_of_policy]

    def to_dds(self, x_policy) -> np.ndarray:
        """Reorder a 29-vector from the policy's joint order to DDS motor order."""
        return np.asarray(x_policy)[..., self._policy_of_dds]

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Zero the last action and put the gait phase at its start, (0, pi)."""
        self._last_action = np.zeros(NUM_DOFS, dtype=np.float64)  # policy order, raw
        self._clock = GaitClock(1)

    @property
    def phase(self) -> np.ndarray:
        """Gait phase (left, right) in [-pi, pi), as used by the last/next observation."""
        return self._clock.phase[0].copy()

    @property
    def standing(self) -> bool:
        return bool(self._clock.standing[0])

    @property
    def last_action(self) -> np.ndarray:
        """Last raw (clipped, unscaled) network output, DDS order."""
        return self.to_dds(self._last_action).copy()

    def _command(self, velocity_command) -> np.ndarray:
        command = _vector("velocity_command", velocity_command, 3)
        if self.clip_command:
            command = np.clip(command, self.command_low, self.command_high)
        return command

    def advance_phase(self, velocity_command) -> np.ndarray:
        """One tick of holosoma's ``LocomotionPolicy.update_phase_time`` (see ``gait.GaitClock``)."""
        self._clock.step(self._command(velocity_command))
        return self.phase

    # ------------------------------------------------------------ observation

    def build_observation(self, q, dq, base_ang_vel, projected_gravity, velocity_command) -> np.ndarray:
        """The [1, 100] float32 ``actor_obs`` for the current state (phase not advanced)."""
        q = _vector("q", q, NUM_DOFS)
        dq = _vector("dq", dq, NUM_DOFS)
        gyro = _vector("base_ang_vel", base_ang_vel, 3)
        gravity = _vector("projected_gravity", projected_gravity, 3)
        command = self._command(velocity_command)
        return self.actor_observation(self._last_action[None], q[None], dq[None], gyro[None], gravity[None],
                                      command[None], self._clock.phase[:1])

    def actor_observation(self, last_action, q, dq, gyro, gravity, command, phase) -> np.ndarray:
        """``actor_obs`` (N, 100) float32 from batched terms: joints in DDS order, raw last action in policy order."""
        raw = {
            "actions": last_action,
            "base_ang_vel": gyro,
            "command_ang_vel": command[:, 2:3],
            "command_lin_vel": command[:, 0:2],
            "cos_phase": np.cos(phase),
            "dof_pos": self.to_policy(q) - self._default_policy,
            "dof_vel": self.to_policy(dq),
            "projected_gravity": gravity,
            "sin_phase": np.sin(phase),
        }
        obs = np.empty((len(q), OBS_DIM), dtype=np.float32)
        for term in OBS_TERMS:
            obs[:, OBS_SLICES[term.name]] = raw[term.name] * term.scale
        return obs

    # ------------------------------------------------------------------- act

    def act(self, q, dq, base_ang_vel, projected_gravity, velocity_command) -> np.ndarray:
        """One 50 Hz tick: joint position targets (29,), DDS order.

        ``q``/``dq``: joint positions/velocities, DDS order.  ``base_ang_vel``:
        pelvis gyro, body frame.  ``projected_gravity``: unit gravity in the
        pelvis frame (upright = (0, 0, -1)).  ``velocity_command``: (vx, vy, wz)
        in the heading frame.  Advances the gait phase by 1/50 s first, as the
        package does.
        """
        self.advance_phase(velocity_command)
        obs = self.build_observation(q, dq, base_ang_vel, projected_gravity, velocity_command)
        self._obs = obs
        (action,) = self._session.run([self._output_name], {self._input_name: obs})
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(NUM_DOFS), -ACTION_CLIP, ACTION_CLIP)
        self._last_action = action
        return self.to_dds(self._default_policy + self.action_scale * action)

    @property
    def last_observation(self) -> np.ndarray:
        """The observation fed to the network on the last :meth:`act` call."""
        return self._obs.copy()


class BatchedHolosomaPolicy:
    """The same policy for N envs at once, one ONNX call per tick: the training env's DAgger teacher.

    The network is a plain MLP (Gemm/ELU) exported with batch size 1; its
    graph is loaded with the batch dimension made symbolic, which changes no
    arithmetic (the outputs equal N single-env calls) and costs 2.6 ms per
    tick for 256 envs instead of 256 × 170 µs = 43 ms.  Observation, gait
    clock, command clipping and action are :class:`HolosomaLocomotionPolicy`'s.
    """

    def __init__(self, num_envs: int, path: str | Path | None = None):
        import onnx
        import onnxruntime

        self.policy = HolosomaLocomotionPolicy(path)  # metadata, joint order, command range, observation
        model = onnx.load(str(self.policy.model_path))
        for value in (*model.graph.input, *model.graph.output):
            value.type.tensor_type.shape.dim[0].dim_param = "batch"
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        self._session = onnxruntime.InferenceSession(model.SerializeToString(), sess_options=options,
                                                     providers=["CPUExecutionProvider"])
        self._input_name = self._session.get_inputs()[0].name
        self.num_envs = num_envs
        self._last_action = np.zeros((num_envs, NUM_DOFS))  # policy order, raw
        self._clock = GaitClock(num_envs)

    def reset(self, env_mask=None) -> None:
        """Restart the given envs (all by default): zero last action, gait phase at its start."""
        mask = slice(None) if env_mask is None else env_mask
        self._last_action[mask] = 0.0
        self._clock.reset(env_mask)

    def act(self, q, dq, base_ang_vel, projected_gravity, velocity_command) -> np.ndarray:
        """One 50 Hz tick for all envs: joint position targets (N, 29), DDS order (inputs batched likewise)."""
        policy = self.policy
        command = np.clip(np.asarray(velocity_command, dtype=np.float64), policy.command_low, policy.command_high)
        phase = self._clock.step(command)
        obs = policy.actor_observation(self._last_action, np.asarray(q), np.asarray(dq), np.asarray(base_ang_vel),
                                       np.asarray(projected_gravity), command, phase)
        (action,) = self._session.run(None, {self._input_name: obs})
        self._last_action = np.clip(np.asarray(action, dtype=np.float64), -ACTION_CLIP, ACTION_CLIP)
        return policy.to_dds(policy._default_policy + policy.action_scale * self._last_action)
