"""Typed messages of the teleop bus and their wire codec.

Every message is a frozen :class:`msgspec.Struct` encoded as a MessagePack map;
float vectors travel as raw little-endian float64 buffers and camera frames as
raw or JPEG bytes, so encoding costs little more than a memcpy.  msgspec checks
the schema on decode (missing or unknown fields, wire types, literal choices);
``__post_init__`` adds what it cannot express -- exact vector sizes, finite
floats, image dimensions -- and runs on local construction as well, so a sender
cannot publish what a receiver would reject.  Anything invalid raises
:class:`MessageError`.

Topics (key expression ``ulc/<robot>/<topic>``) and their message types are
listed in :data:`TOPICS`.
"""

from __future__ import annotations

import io
import math
import numbers
import types
import typing
import uuid
from functools import cache
from typing import Annotated, Literal

import msgspec
import numpy as np
from PIL import Image

from ulc_teleop.controller.commands import DIM
from ulc_teleop.robots.g1.joints import G1_JOINTS

NUM_JOINTS = G1_JOINTS.count
MAX_IMAGE_SIDE = 4096


class MessageError(ValueError):
    """A message that does not match its schema (or bytes that are no message)."""


class Vector:
    """Annotation marker: a finite float64 vector of exactly ``size`` values."""

    def __init__(self, size: int):
        self.size = size

    def __call__(self, name: str, value) -> np.ndarray:
        """Return ``value`` as a read-only float64 array, or raise MessageError."""
        try:
            array = np.ascontiguousarray(value, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise MessageError(f"{name}: not a float vector ({error})") from None
        if array.shape != (self.size,):
            raise MessageError(f"{name}: expected {self.size} values, got shape {array.shape}")
        if not np.isfinite(array).all():
            raise MessageError(f"{name}: non-finite values at indices {np.flatnonzero(~np.isfinite(array)).tolist()}")
        if array.flags.writeable:
            # The caller's buffer: snapshot it, so the message stays immutable.
            array = array.copy()
            array.setflags(write=False)
        return array


class Poses(Vector):
    """Annotation marker: any number of rigid-body poses, flattened (x, y, z, qw, qx, qy, qz) each."""

    def __init__(self):
        super().__init__(7)

    def __call__(self, name: str, value) -> np.ndarray:
        try:
            flat = np.ravel(np.asarray(value, dtype=np.float64))
        except (TypeError, ValueError) as error:
            raise MessageError(f"{name}: not a float array ({error})") from None
        if flat.size % self.size:
            raise MessageError(f"{name}: expected a multiple of {self.size} values, got {flat.size}")
        return Vector(flat.size)(name, flat)


def _real(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise MessageError(f"{name}: expected a float, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise MessageError(f"{name}: non-finite value {value}")
    return value


def _integer(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise MessageError(f"{name}: expected an int, got {type(value).__name__}")
    return int(value)


def _exact_type(expected: type):
    def check(name: str, value):
        if not isinstance(value, expected):
            raise MessageError(f"{name}: expected {expected.__name__}, got {type(value).__name__}")
        return value

    return check


def _choice(options: tuple):
    def check(name: str, value):
        if value not in options:
            raise MessageError(f"{name}: {value!r} is not one of {options}")
        return value

    return check


def _optional(inner):
    def check(name: str, value):
        return None if value is None else inner(name, value)

    return check


def _fixed_tuple(items: tuple):
    def check(name: str, value):
        if not isinstance(value, (tuple, list)) or len(value) != len(items):
            raise MessageError(f"{name}: expected a sequence of {len(items)} items, got {value!r}")
        return tuple(item(f"{name}[{i}]", v) for i, (item, v) in enumerate(zip(items, value)))

    return check


_SCALARS = {float: _real, int: _integer, bool: _exact_type(bool), str: _exact_type(str), bytes: _exact_type(bytes)}


def _checker(annotation):
    """Build the ``(name, value) -> value`` validator for one field annotation."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is Annotated:
        return args[1]
    if origin is Literal:
        return _choice(args)
    if origin in (typing.Union, types.UnionType):
        (inner,) = [a for a in args if a is not type(None)]
        return _optional(_checker(inner))
    if origin is tuple:
        return _fixed_tuple(tuple(_checker(a) for a in args))
    return _SCALARS[annotation]


@cache
def _checkers(cls: type) -> tuple:
    return tuple((f.name, _checker(f.type)) for f in msgspec.structs.fields(cls))


class Message(msgspec.Struct, frozen=True, kw_only=True, eq=False, forbid_unknown_fields=True):
    """Base of all bus messages: validates and normalises every field on creation."""

    def __post_init__(self):
        for name, check in _checkers(type(self)):
            msgspec.structs.force_setattr(self, name, check(name, getattr(self, name)))


class Command(Message):
    """A ULC command (layout ``ulc_teleop.controller.commands.FIELDS``).

    ``operator_stamp`` is the wall time of the operator input this command came
    from, so receivers can account input-to-robot latency; ``stamp`` is when it
    was sent.  ``source`` names the stream (one id per sender: a console, a task
    run): the robot node follows one source at a time (``new_source``).
    """

    values: Annotated[np.ndarray, Vector(DIM)]
    seq: int
    stamp: float
    operator_stamp: float
    source: str = ""


def new_source(kind: str) -> str:
    """A command stream's id: ``kind`` and a random suffix, new for every sender instance."""
    return f"{kind}-{uuid.uuid4().hex[:8]}"


SafetyMode = Literal["run", "hold", "damp"]


class RobotState(Message):
    """One robot state sample; joint vectors in DDS motor order, quaternions w, x, y, z.

    The ``base_*`` fields are simulator ground truth and ``joint_targets`` what
    the controller commanded; a real robot may leave them out.  ``root_height``
    is the pelvis height above the ground: simulator truth, or a real robot's
    kinematic estimate (``robots.kinematics``).
    """

    tick: int
    time: float
    q: Annotated[np.ndarray, Vector(NUM_JOINTS)]
    dq: Annotated[np.ndarray, Vector(NUM_JOINTS)]
    tau_est: Annotated[np.ndarray, Vector(NUM_JOINTS)]
    pelvis_quat: Annotated[np.ndarray, Vector(4)]
    pelvis_gyro: Annotated[np.ndarray, Vector(3)]
    pelvis_accel: Annotated[np.ndarray, Vector(3)]
    torso_quat: Annotated[np.ndarray, Vector(4)]
    torso_gyro: Annotated[np.ndarray, Vector(3)]
    stamp: float
    base_pos: Annotated[np.ndarray, Vector(3)] | None = None
    base_quat: Annotated[np.ndarray, Vector(4)] | None = None
    base_lin_vel: Annotated[np.ndarray, Vector(3)] | None = None
    root_height: float | None = None
    joint_targets: Annotated[np.ndarray, Vector(NUM_JOINTS)] | None = None
    # The validated ULC command the controller was given this tick (the recorded action): in HOLD the
    # held one (velocity zero), in DAMP the last accepted one.  A ULC policy shapes it further itself.
    command: Annotated[np.ndarray, Vector(DIM)] | None = None
    object_poses: Annotated[np.ndarray, Poses()] | None = None  # the scene's free bodies, in model order (simulator)
    # The safety mode the tick's motor command went out in (``controller.safety.Mode``'s values): a recorder
    # labels held and damped stretches by it, so they are not taken for demonstrations.
    mode: SafetyMode | None = None

    @classmethod
    def at_rest(cls, stamp: float, q: np.ndarray | None = None) -> RobotState:
        """An upright, motionless robot at joint positions ``q`` (the default pose), stamped ``stamp``:
        what an operator's tools see of a robot standing still, without running one."""
        upright = [1.0, 0.0, 0.0, 0.0]
        return cls(tick=0, time=0.0, q=np.array(G1_JOINTS.default if q is None else q), dq=np.zeros(NUM_JOINTS),
                   tau_est=np.zeros(NUM_JOINTS), pelvis_quat=upright, pelvis_gyro=np.zeros(3),
                   pelvis_accel=[0.0, 0.0, 9.81], torso_quat=upright, torso_gyro=np.zeros(3), stamp=stamp)


class CameraFrame(Message, dict=True):
    """A uint8 H x W x 3 RGB camera frame, carried raw or as JPEG.

    Build one with :meth:`from_image`; the decoded pixels are in :attr:`image`
    (read-only), which is decoded -- and so validated -- when the frame is created.
    """

    index: int
    time: float
    stamp: float
    encoding: Literal["raw", "jpeg"]
    shape: tuple[int, int, int]
    data: bytes
    dtype: Literal["uint8"] = "uint8"

    def __post_init__(self):
        super().__post_init__()
        _check_image_shape(self.shape)
        image = _decode_jpeg(self.data, self.shape) if self.encoding == "jpeg" else _decode_raw(self.data, self.shape)
        msgspec.structs.force_setattr(self, "_image", image)  # an attribute, not a wire field

    @property
    def image(self) -> np.ndarray:
        """The H x W x 3 uint8 pixels (read-only)."""
        return self._image

    def __repr__(self) -> str:
        # The default repr would print up to 48 MB of pixel bytes.
        return (
            f"CameraFrame(index={self.index}, time={self.time}, stamp={self.stamp}, "
            f"encoding={self.encoding!r}, shape={self.shape}, data=<{len(self.data)} bytes>)"
        )

    @classmethod
    def from_image(
        cls, image: np.ndarray, *, index: int, time: float, stamp: float, jpeg_quality: int | None = None
    ) -> CameraFrame:
        """Wrap an H x W x 3 uint8 image; ``jpeg_quality`` (1-95) selects JPEG over raw."""
        image = np.asarray(image)
        if image.dtype != np.uint8:
            raise MessageError(f"image: expected dtype uint8, got {image.dtype}")
        _check_image_shape(image.shape)
        if jpeg_quality is None:
            return cls(index=index, time=time, stamp=stamp, encoding="raw", shape=image.shape, data=image.tobytes())
        buffer = io.BytesIO()
        Image.fromarray(image).save(buffer, format="JPEG", quality=jpeg_quality)
        return cls(index=index, time=time, stamp=stamp, encoding="jpeg", shape=image.shape, data=buffer.getvalue())


def _check_image_shape(shape) -> None:
    if len(shape) != 3 or shape[2] != 3:
        raise MessageError(f"image: expected H x W x 3, got shape {tuple(shape)}")
    if not all(1 <= side <= MAX_IMAGE_SIDE for side in shape[:2]):
        raise MessageError(f"image: sides must be 1..{MAX_IMAGE_SIDE}, got {tuple(shape[:2])}")


def _decode_raw(data: bytes, shape: tuple[int, int, int]) -> np.ndarray:
    expected = shape[0] * shape[1] * shape[2]
    if len(data) != expected:
        raise MessageError(f"image: raw {shape} frame needs {expected} bytes, got {len(data)}")
    return np.frombuffer(data, dtype=np.uint8).reshape(shape)


def _decode_jpeg(data: bytes, shape: tuple[int, int, int]) -> np.ndarray:
    """Decode after checking the header, so a lying header cannot make us inflate a huge image."""
    try:
        with Image.open(io.BytesIO(data), formats=["JPEG"]) as jpeg:
            if jpeg.mode != "RGB" or jpeg.size != (shape[1], shape[0]):
                found = f"{jpeg.mode} {jpeg.size[0]}x{jpeg.size[1]}"
                raise MessageError(f"image: JPEG is {found}, header says RGB {shape[1]}x{shape[0]}")
            image = np.asarray(jpeg)
    except (OSError, SyntaxError, Image.DecompressionBombError) as error:
        raise MessageError(f"image: undecodable JPEG ({error})") from None
    image.setflags(write=False)
    return image


class EpisodeControl(Message):
    """Starts, stops or labels a recorded episode."""

    action: Literal["start", "stop", "discard", "mark_success", "mark_failure"]
    stamp: float
    task: str | None = None


class SafetyEvent(Message):
    """A safety reaction, e.g. kind ``watchdog``, ``tilt``, ``estop``, ``nan_command`` or ``non_finite_state`` (all kinds:
    ``controller.safety.SafetyEvent``), or the robot node's ``command_source`` (a second command stream ignored, or
    followed once the first went silent; ``app.robot_node.CommandSources``)."""

    kind: str
    mode: str
    stamp: float
    detail: str = ""


class ControlRequest(Message):
    """An operator request to the robot node: e-stop (damp), re-arm after a trip, or reset the sim pose."""

    action: Literal["estop", "rearm", "reset"]
    stamp: float


class ControllerStatus(Message):
    """Which controller and policy version runs, and in which mode."""

    name: str
    mode: str
    policy_version: str
    stamp: float


class RecorderStatus(Message):
    """What the recorder on the bus is doing, a few times a second: the console shows this, not
    what it asked for, so an episode that was never saved is never counted."""

    repo_id: str
    recording: bool
    episode_frames: int  # recorded so far in the episode under way
    episodes: int  # saved in the dataset
    stamp: float
    last_event: str = ""  # the newest thing the operator should know: a save, a skipped frame, the error
    failed: bool = False  # the recorder stopped on an error (``last_event``): nothing more is recorded


TOPICS: dict[str, type[Message]] = {
    "cmd": Command,
    "state": RobotState,
    "camera/left": CameraFrame,
    "camera/right": CameraFrame,
    "episode": EpisodeControl,
    "safety": SafetyEvent,
    "controller": ControllerStatus,
    "request": ControlRequest,
    "recorder": RecorderStatus,
}


def _enc_hook(obj):
    if isinstance(obj, np.ndarray):
        return memoryview(obj)
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


def _dec_hook(annotation, obj):
    """Float vectors arrive as bytes; :class:`Vector` checks their size afterwards."""
    if annotation is np.ndarray and isinstance(obj, bytes) and len(obj) % 8 == 0:
        return np.frombuffer(obj, dtype="<f8")
    raise msgspec.ValidationError(f"expected a float64 buffer, got {type(obj).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)


@cache
def _decoder(cls: type[Message]) -> msgspec.msgpack.Decoder:
    return msgspec.msgpack.Decoder(cls, dec_hook=_dec_hook)


def encode(message: Message) -> bytes:
    """Serialise a message (already validated when it was created)."""
    return _ENCODER.encode(message)


def decode(cls: type[Message], data: bytes) -> Message:
    """Parse and validate ``data`` as a ``cls`` message, or raise :class:`MessageError`."""
    try:
        return _decoder(cls).decode(data)
    except (msgspec.MsgspecError, ValueError, TypeError) as error:
        raise MessageError(f"bad {cls.__name__}: {error}") from None


def message_type(topic: str) -> type[Message]:
    """The message type carried on ``topic``; raises KeyError naming the known topics."""
    try:
        return TOPICS[topic]
    except KeyError:
        raise KeyError(f"unknown topic {topic!r}; known topics: {', '.join(TOPICS)}") from None
