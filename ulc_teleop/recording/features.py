"""The recorded dataset's features: one source of truth, derived from the command layout and joint table.

Every name here comes from :data:`ulc_teleop.controller.commands.FIELDS` and
:data:`ulc_teleop.robots.g1.joints.G1_JOINTS`, so a change to either changes
the dataset schema in one place (and an old dataset with another schema is
refused on append rather than silently mixed).

Per frame:

``observation.images.head_left`` / ``observation.images.head_right``
    video, H x W x 3 uint8 RGB (the two head cameras).
``observation.state`` float32 (69)
    29 joint positions ``<joint>.q``, 29 joint velocities ``<joint>.dq`` (DDS
    order), pelvis IMU quaternion ``pelvis_quat.{w,x,y,z}``, pelvis gyro
    ``pelvis_gyro.{x,y,z}``, measured root (pelvis) height ``root_height`` and
    the measured torso orientation ``torso_{yaw,roll,pitch}`` relative to the
    pelvis heading frame (the convention of the command's torso fields).
``action`` float32 (21)
    the ULC command the controller was given at that tick (names = ``commands.FIELDS``): the
    operator's, or while the safety layer holds the robot the held one (velocity zero).
``control.joint_targets`` float32 (29)
    the joint position targets sent to the motors (names = joint names); while damping, when the
    motors have no stiffness and so no target, the joints' measured positions.  Not ``action.*``:
    LeRobot makes every key that starts with ``action`` a policy output, and a policy trained on
    these datasets outputs the ULC command, ``action``, alone.
``control.mode`` int64 (1)
    the safety mode the tick ran in, an index into :data:`CONTROL_MODES` (0 run, 1 hold, 2 damp; the
    sidecar ``meta/ulc_teleop.json`` lists them as ``control_modes``): a frame that is not ``run``
    shows the safety layer acting, not the operator.
``timing.robot_time`` float64 (1)
    robot clock of the recorded state sample, seconds.
``timing.camera_time`` float64 (2)
    robot clock of the left/right camera frames recorded with it (a repeated
    value is a re-used, i.e. duplicated, camera frame).
``timing.command_latency`` float32 (1)
    operator input -> robot state, seconds (``RobotState.stamp`` minus the
    ``operator_stamp`` of the command in effect); both are wall clocks,
    possibly of two machines, so skew can make it slightly negative.  When
    unknown (no command yet, or the operator is silent) it is ``0.0`` and
    ``timing.command_latency_known`` is ``0`` -- never NaN, never a magic
    negative number.
``timing.command_latency_known`` int64 (1)
    ``1`` when ``timing.command_latency`` is a measurement, ``0`` when unknown.

LeRobot adds ``timestamp`` (frame_index / fps), ``frame_index``,
``episode_index``, ``index`` and ``task_index`` itself.
"""

from __future__ import annotations

import math

import numpy as np

from ulc_teleop.controller import commands
from ulc_teleop.controller.base import CONTROL_HZ
from ulc_teleop.controller.frames import torso_yaw_roll_pitch
from ulc_teleop.controller.safety import Mode
from ulc_teleop.robots.g1.joints import G1_JOINTS

ROBOT_TYPE = "unitree_g1_29dof"
DEFAULT_FPS = 30


def checked_fps(fps) -> int:
    """A dataset fps the recorders can keep: 1 to the control rate.  Above it there is no new state
    to record, and LeRobot's timestamps (k / fps) would run faster than the robot."""
    if not (isinstance(fps, int | np.integer) and 1 <= fps <= CONTROL_HZ):
        raise ValueError(f"fps must be a whole number from 1 to the {CONTROL_HZ:g} Hz control rate, not {fps!r}")
    return int(fps)


MAX_IMAGE_SIDE = 4096


def checked_image_size(size) -> tuple[int, int]:
    """A stored camera size (width, height) the video encoders take: even (4:2:0 chroma halves each side),
    from 2 to ``MAX_IMAGE_SIDE``.  Checked before a dataset is created, which fixes its size for good."""
    try:
        width, height = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ValueError(f"image size must be (width, height), not {size!r}") from None
    if not all(2 <= v <= MAX_IMAGE_SIDE and v % 2 == 0 for v in (width, height)) or (width, height) != tuple(size):
        raise ValueError(f"image size must be even whole numbers from 2 to {MAX_IMAGE_SIDE}, not {width}x{height}")
    return width, height
DEFAULT_IMAGE_SIZE = (320, 240)  # width, height

CAMERAS: tuple[str, ...] = ("head_left", "head_right")
CAMERA_TOPICS: dict[str, str] = {"head_left": "camera/left", "head_right": "camera/right"}
IMAGE_KEYS: dict[str, str] = {camera: f"observation.images.{camera}" for camera in CAMERAS}

STATE = "observation.state"
ACTION = "action"
JOINT_TARGETS = "control.joint_targets"
ROBOT_TIME = "timing.robot_time"
CAMERA_TIME = "timing.camera_time"  # not "image": LeRobot treats any key containing "image" as an image
COMMAND_LATENCY = "timing.command_latency"
COMMAND_LATENCY_KNOWN = "timing.command_latency_known"
CONTROL_MODE = "control.mode"
CONTROL_MODES: tuple[str, ...] = tuple(mode.value for mode in Mode)

JOINT_NAMES: tuple[str, ...] = G1_JOINTS.names
STATE_NAMES: tuple[str, ...] = (
    tuple(f"{joint}.q" for joint in JOINT_NAMES)
    + tuple(f"{joint}.dq" for joint in JOINT_NAMES)
    + tuple(f"pelvis_quat.{axis}" for axis in "wxyz")
    + tuple(f"pelvis_gyro.{axis}" for axis in "xyz")
    + ("root_height", "torso_yaw", "torso_roll", "torso_pitch")
)
STATE_DIM = len(STATE_NAMES)
ACTION_NAMES: tuple[str, ...] = commands.FIELDS
ACTION_DIM = len(ACTION_NAMES)

# Slices of observation.state, for readers.
Q = slice(0, len(JOINT_NAMES))
DQ = slice(len(JOINT_NAMES), 2 * len(JOINT_NAMES))
PELVIS_QUAT = slice(DQ.stop, DQ.stop + 4)
PELVIS_GYRO = slice(PELVIS_QUAT.stop, PELVIS_QUAT.stop + 3)
ROOT_HEIGHT = PELVIS_GYRO.stop
TORSO = slice(ROOT_HEIGHT + 1, ROOT_HEIGHT + 4)


def dataset_features(image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE) -> dict[str, dict]:
    """The LeRobot ``features`` dict for ``LeRobotDataset.create``; ``image_size`` is (width, height)."""
    width, height = image_size
    features: dict[str, dict] = {
        key: {"dtype": "video", "shape": (height, width, 3), "names": ["height", "width", "channels"]}
        for key in IMAGE_KEYS.values()
    }
    features.update({
        STATE: {"dtype": "float32", "shape": (STATE_DIM,), "names": list(STATE_NAMES)},
        ACTION: {"dtype": "float32", "shape": (ACTION_DIM,), "names": list(ACTION_NAMES)},
        JOINT_TARGETS: {"dtype": "float32", "shape": (len(JOINT_NAMES),), "names": list(JOINT_NAMES)},
        ROBOT_TIME: {"dtype": "float64", "shape": (1,), "names": None},
        CAMERA_TIME: {"dtype": "float64", "shape": (len(CAMERAS),), "names": list(CAMERAS)},
        COMMAND_LATENCY: {"dtype": "float32", "shape": (1,), "names": None},
        COMMAND_LATENCY_KNOWN: {"dtype": "int64", "shape": (1,), "names": None},
        CONTROL_MODE: {"dtype": "int64", "shape": (1,), "names": ["mode"]},  # names label dimensions, not values
    })
    return features


def schema_of(features: dict[str, dict]) -> dict[str, tuple]:
    """What must match for two datasets to hold the same kind of frames (dtype, shape, names)."""
    return {
        key: (ft["dtype"], tuple(ft["shape"]), tuple(ft["names"]) if ft.get("names") is not None else None)
        for key, ft in features.items()
    }


def state_vector(state) -> np.ndarray:
    """``observation.state`` of a :class:`~ulc_teleop.transport.messages.RobotState` (float32).

    The root height is ``root_height``: simulator ground truth, or a real
    robot's kinematic estimate.  A state without it cannot be recorded (we do
    not invent a measurement).
    """
    if state.root_height is None:
        raise ValueError("RobotState.root_height is missing: the measured root height cannot be recorded")
    torso = torso_yaw_roll_pitch(np.asarray(state.pelvis_quat), np.asarray(state.torso_quat))
    vector = np.concatenate([state.q, state.dq, state.pelvis_quat, state.pelvis_gyro, [state.root_height], torso])
    return vector.astype(np.float32)


def action_vectors(state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(``action``, ``control.joint_targets``, ``control.mode``) of a RobotState (float32, float32, int64)."""
    if state.command is None:
        raise ValueError("RobotState.command is missing: the ULC command (the action) cannot be recorded")
    if state.joint_targets is None:
        raise ValueError("RobotState.joint_targets is missing: the joint targets cannot be recorded")
    if state.mode is None:
        raise ValueError("RobotState.mode is missing: whether the operator or the safety layer moved the robot is unknown")
    mode = np.array([CONTROL_MODES.index(state.mode)], np.int64)
    return np.asarray(state.command, dtype=np.float32), np.asarray(state.joint_targets, dtype=np.float32), mode


def latency_values(command_latency: float | None) -> tuple[np.ndarray, np.ndarray]:
    """(``timing.command_latency``, ``timing.command_latency_known``); None or non-finite means unknown."""
    if command_latency is None or not math.isfinite(command_latency):
        return np.zeros(1, np.float32), np.zeros(1, np.int64)
    return np.array([command_latency], np.float32), np.ones(1, np.int64)
