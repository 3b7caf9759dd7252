"""Message codec: every type round-trips, and every kind of bad input is a MessageError."""

from __future__ import annotations

import io

import msgspec
import numpy as np
import pytest
from PIL import Image

from ulc_teleop.controller.commands import DIM, default_command
from ulc_teleop.controller.frames import projected_gravity
from ulc_teleop.robots.g1.joints import G1_JOINTS
from ulc_teleop.transport.messages import (
    TOPICS,
    CameraFrame,
    Command,
    ControllerStatus,
    ControlRequest,
    EpisodeControl,
    Message,
    MessageError,
    RecorderStatus,
    RobotState,
    SafetyEvent,
    decode,
    encode,
    message_type,
)

STAMP = 1_700_000_000.25


def command(seq: int = 7, values=None) -> Command:
    values = default_command() if values is None else values
    return Command(values=values, seq=seq, stamp=STAMP, operator_stamp=STAMP - 0.01)


def robot_state(**extras) -> RobotState:
    ramp = np.linspace(-1.0, 1.0, 29)
    return RobotState(
        tick=42,
        time=0.84,
        q=ramp,
        dq=2 * ramp,
        tau_est=3 * ramp,
        pelvis_quat=[1.0, 0.0, 0.0, 0.0],
        pelvis_gyro=[0.1, 0.2, 0.3],
        pelvis_accel=[0.0, 0.0, 9.81],
        torso_quat=[0.0, 1.0, 0.0, 0.0],
        torso_gyro=[-0.1, -0.2, -0.3],
        stamp=STAMP,
        **extras,
    )


def gradient_image(height: int = 48, width: int = 64) -> np.ndarray:
    """A smooth gradient, so JPEG reproduces it closely."""
    y, x = np.mgrid[0:height, 0:width]
    return np.stack([x * 255 // width, y * 255 // height, (x + y) * 255 // (width + height)], axis=-1).astype(np.uint8)


def camera_frame(jpeg_quality: int | None = None) -> CameraFrame:
    return CameraFrame.from_image(gradient_image(), index=3, time=0.1, stamp=STAMP, jpeg_quality=jpeg_quality)


def sample_messages() -> dict[str, Message]:
    """One valid message per topic, with every optional field set somewhere."""
    return {
        "cmd": command(),
        "state": robot_state(
            base_pos=[0.1, 0.2, 0.75],
            base_quat=[1, 0, 0, 0],
            base_lin_vel=[0.3, 0, 0],
            joint_targets=np.zeros(29),
            command=default_command(),
            object_poses=np.tile([0.5, 0.0, 0.8, 1.0, 0.0, 0.0, 0.0], 2),
        ),
        "camera/left": camera_frame(),
        "camera/right": camera_frame(jpeg_quality=90),
        "episode": EpisodeControl(action="start", task="pick up the cup", stamp=STAMP),
        "safety": SafetyEvent(kind="tilt", mode="policy", detail="pitch 0.9 rad", stamp=STAMP),
        "controller": ControllerStatus(name="ulc", mode="policy", policy_version="v1.2", stamp=STAMP),
        "request": ControlRequest(action="estop", stamp=STAMP),
        "recorder": RecorderStatus(repo_id="me/demo", recording=True, episode_frames=12, episodes=3, stamp=STAMP,
                                   last_event="disk full", failed=True),
    }


def assert_same(a: Message, b: Message) -> None:
    assert type(a) is type(b)
    for name, value in msgspec.structs.asdict(a).items():
        other = getattr(b, name)
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(value, other, err_msg=name)
        else:
            assert value == other, name


def wire(message: Message, **changes) -> bytes:
    """Encode ``message`` with fields replaced or (value ``...``) removed, bypassing validation."""
    fields = msgspec.structs.asdict(message) | changes
    plain = {k: v.tobytes() if isinstance(v, np.ndarray) else v for k, v in fields.items() if v is not ...}
    return msgspec.msgpack.encode(plain)


def test_every_topic_has_a_sample():
    assert set(sample_messages()) == set(TOPICS)


@pytest.mark.parametrize("topic", list(TOPICS))
def test_every_topic_round_trips(topic):
    message = sample_messages()[topic]
    assert message_type(topic) is type(message)
    assert_same(decode(type(message), encode(message)), message)


def test_optional_state_fields_may_be_absent():
    state = decode(RobotState, encode(robot_state()))
    assert state.base_pos is None and state.joint_targets is None
    assert state.q.shape == (29,)


def test_at_rest_is_the_default_pose_standing_still():
    state = decode(RobotState, encode(RobotState.at_rest(12.5)))
    np.testing.assert_array_equal(state.q, G1_JOINTS.default)
    assert not state.dq.any() and not state.pelvis_gyro.any() and state.stamp == 12.5
    np.testing.assert_allclose(projected_gravity(state.pelvis_quat), [0.0, 0.0, -1.0])
    bent = G1_JOINTS.default + 0.1
    np.testing.assert_array_equal(RobotState.at_rest(0.0, q=bent).q, bent)


def test_vectors_are_read_only_snapshots():
    values = default_command()
    message = command(values=values)
    values[0] = 99.0
    assert message.values[0] == 0.0
    with pytest.raises(ValueError):
        message.values[0] = 1.0
    assert not decode(Command, encode(message)).values.flags.writeable


def test_scalars_are_normalised():
    message = Command(values=list(range(DIM)), seq=np.int64(3), stamp=np.float32(2.5), operator_stamp=1)
    assert type(message.seq) is int and type(message.stamp) is float and type(message.operator_stamp) is float
    assert message.values.dtype == np.float64


@pytest.mark.parametrize(
    "changes, error",
    [
        ({"values": np.full(DIM, np.nan)}, "non-finite"),
        ({"values": np.zeros(DIM - 1)}, "expected 21 values"),
        ({"values": b"\x00" * 3}, "float64 buffer"),
        ({"values": list(range(DIM))}, "float64 buffer"),
        ({"seq": 1.5}, "Expected `int`"),
        ({"seq": True}, "Expected `int`"),
        ({"stamp": float("inf")}, "non-finite"),
        ({"stamp": "now"}, "Expected `float`"),
        ({"operator_stamp": ...}, "missing required field"),
        ({"extra": 1}, "unknown field"),
    ],
)
def test_bad_command_is_rejected(changes, error):
    with pytest.raises(MessageError, match=error):
        decode(Command, wire(command(), **changes))


@pytest.mark.parametrize("data", [b"", b"\xff\xfe garbage", msgspec.msgpack.encode([1, 2, 3])])
def test_garbage_is_rejected(data):
    with pytest.raises(MessageError, match="bad Command"):
        decode(Command, data)


def test_message_of_another_topic_is_rejected():
    with pytest.raises(MessageError, match="unknown field"):
        decode(Command, encode(sample_messages()["episode"]))


def test_bad_state_is_rejected():
    with pytest.raises(MessageError, match="tau_est: expected 29"):
        decode(RobotState, wire(robot_state(), tau_est=np.zeros(28)))
    with pytest.raises(MessageError, match="base_pos: non-finite"):
        decode(RobotState, wire(robot_state(), base_pos=np.array([0.0, np.inf, 0.0])))


def test_object_poses_come_in_sevens():
    assert robot_state(object_poses=np.zeros((3, 7))).object_poses.shape == (21,)
    assert robot_state(object_poses=np.zeros(0)).object_poses.shape == (0,)
    with pytest.raises(MessageError, match="object_poses: expected a multiple of 7"):
        decode(RobotState, wire(robot_state(), object_poses=np.zeros(8)))


def test_construction_validates_too():
    with pytest.raises(MessageError, match="non-finite"):
        command(values=np.full(DIM, np.nan))
    with pytest.raises(MessageError, match="not one of"):
        EpisodeControl(action="pause", stamp=STAMP)
    with pytest.raises(MessageError, match="expected str"):
        SafetyEvent(kind=3, mode="policy", stamp=STAMP)


def test_jpeg_frame_is_close_to_the_original():
    frame = decode(CameraFrame, encode(camera_frame(jpeg_quality=90)))
    assert frame.encoding == "jpeg" and frame.image.shape == (48, 64, 3) and frame.image.dtype == np.uint8
    assert np.abs(frame.image.astype(int) - gradient_image()).mean() < 3
    assert len(frame.data) < gradient_image().nbytes


def test_raw_frame_is_exact_and_read_only():
    frame = decode(CameraFrame, encode(camera_frame()))
    np.testing.assert_array_equal(frame.image, gradient_image())
    assert not frame.image.flags.writeable
    assert "bytes>" in repr(frame)


def jpeg_bytes(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="JPEG")
    return buffer.getvalue()


@pytest.mark.parametrize(
    "changes, error",
    [
        ({"shape": (48, 64, 4)}, "H x W x 3"),
        ({"shape": (48, 64)}, "length 3"),
        ({"shape": (0, 64, 3)}, "sides must be"),
        ({"shape": (4097, 1, 3), "data": b"\x00" * 4097 * 3}, "sides must be"),
        ({"data": b"\x00" * 100}, "needs 9216 bytes"),
        ({"dtype": "float32"}, "Invalid enum value"),
        ({"encoding": "png"}, "Invalid enum value"),
        ({"encoding": "jpeg"}, "undecodable JPEG"),
        ({"encoding": "jpeg", "data": jpeg_bytes(gradient_image())[:200]}, "undecodable JPEG"),
        ({"encoding": "jpeg", "data": jpeg_bytes(gradient_image(32, 64))}, "header says RGB 64x48"),
        ({"encoding": "jpeg", "data": jpeg_bytes(gradient_image()[..., 0])}, "JPEG is L"),
    ],
)
def test_bad_frame_is_rejected(changes, error):
    with pytest.raises(MessageError, match=error):
        decode(CameraFrame, wire(camera_frame(), **changes))


def test_from_image_checks_the_array():
    with pytest.raises(MessageError, match="uint8"):
        CameraFrame.from_image(np.zeros((4, 4, 3), np.float32), index=0, time=0.0, stamp=STAMP)
    with pytest.raises(MessageError, match="H x W x 3"):
        CameraFrame.from_image(np.zeros((4, 4), np.uint8), index=0, time=0.0, stamp=STAMP)


def test_unknown_topic_names_the_known_ones():
    with pytest.raises(KeyError, match="camera/left"):
        message_type("camera/top")
