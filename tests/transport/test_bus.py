"""The bus over real zenoh sessions on 127.0.0.1: delivery, validation, isolation of failures."""

from __future__ import annotations

import json
import logging
import select
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zenoh
from test_messages import assert_same, command, sample_messages

import ulc_teleop
from ulc_teleop.controller.commands import DIM, default_command
from ulc_teleop.transport.bus import CREDENTIALS_ENV, LOCAL_LISTEN, Bus, Latest, free_local_endpoint, make_config
from ulc_teleop.transport.messages import TOPICS, CameraFrame, encode

pytestmark = pytest.mark.timeout(30)

REPO = Path(ulc_teleop.__file__).resolve().parents[1]
WAIT_S = 5.0


def wait_until(condition, timeout: float = WAIT_S, poll: float = 0.005) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll)
    return True


def send_until_received(send, latest: Latest, timeout: float = WAIT_S):
    """Repeat ``send()`` until ``latest`` gets something: the first puts after a
    connection opens can be lost before the subscription reaches the sender."""
    deadline = time.monotonic() + timeout
    before = latest.count
    while time.monotonic() < deadline:
        send()
        message = latest.wait(0.02, after=before)
        if message is not None:
            return message
    pytest.fail(f"nothing arrived within {timeout} s")


@pytest.fixture
def local_bus():
    with Bus() as bus:
        yield bus


@pytest.fixture
def endpoint():
    return free_local_endpoint()


@pytest.fixture
def receiver(endpoint):
    with Bus(listen=[endpoint]) as bus:
        yield bus


@pytest.fixture
def sender(receiver, endpoint):
    with Bus(connect=[endpoint], listen=[]) as bus:
        yield bus


@pytest.fixture
def raw_session(receiver, endpoint):
    """A plain zenoh session that can put arbitrary bytes, like a buggy or hostile sender."""
    with zenoh.open(make_config(connect=[endpoint], listen=[])) as session:
        yield session


def test_default_config_stays_on_this_machine():
    config = make_config()
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("listen/endpoints")) == [LOCAL_LISTEN] == ["tcp/127.0.0.1:0"]
    assert json.loads(config.get_json("connect/endpoints")) == []
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("transport/shared_memory/enabled")) is False
    assert json.loads(make_config(shared_memory=True).get_json("transport/shared_memory/enabled")) is True


@pytest.mark.parametrize("topic", list(TOPICS))
def test_every_topic_crosses_between_sessions(receiver, sender, topic):
    message = sample_messages()[topic]
    latest = receiver.latest(topic)
    received = send_until_received(lambda: sender.publish(topic, message), latest)
    assert_same(received, message)
    assert receiver.dropped[topic] == 0


def test_invalid_messages_are_dropped_and_counted(receiver, raw_session, caplog):
    latest = receiver.latest("cmd")
    key = receiver.key("cmd")
    send_until_received(lambda: raw_session.put(key, encode(command(seq=0))), latest)
    caplog.set_level(logging.WARNING, logger="ulc_teleop.transport.bus")
    fields = msgspec.structs.asdict(command(seq=1))
    nan = fields | {"values": np.full(DIM, np.nan).tobytes()}
    short = fields | {"values": np.zeros(DIM - 1).tobytes()}
    for bad in (b"not msgpack", msgspec.msgpack.encode(nan), msgspec.msgpack.encode(short)):
        raw_session.put(key, bad)
    raw_session.put(key, encode(command(seq=2)))

    assert wait_until(lambda: latest.message.seq == 2)
    assert receiver.dropped["cmd"] == 3
    assert [r.levelno for r in caplog.records] == [logging.WARNING], "drops are logged once in a while, not each"
    assert "dropped invalid message" in caplog.records[0].getMessage()


def test_raising_callback_is_counted_and_others_still_receive(local_bus):
    def broken(message):
        raise RuntimeError("subscriber bug")

    local_bus.subscribe("cmd", broken)
    latest = local_bus.latest("cmd")
    for seq in range(3):
        local_bus.publish("cmd", command(seq=seq))
    assert wait_until(lambda: latest.count == 3 and local_bus.callback_errors["cmd"] == 3)
    assert local_bus.dropped["cmd"] == 0


def test_latest_tracks_age_of_newest_message(local_bus):
    latest = local_bus.latest("cmd")
    assert latest.message is None and latest.age() == float("inf")
    assert latest.wait(0.01) is None

    local_bus.publish("cmd", command(seq=5))
    assert latest.wait(WAIT_S).seq == 5
    assert 0.0 <= latest.age() < 1.0
    time.sleep(0.05)
    assert latest.age() >= 0.05
    assert latest.age(now=latest.received_at + 0.5) == pytest.approx(0.5)


def test_undeclared_subscription_stops(local_bus):
    received = []
    subscription = local_bus.subscribe("cmd", received.append)
    latest = local_bus.latest("cmd")
    local_bus.publish("cmd", command(seq=1))
    assert wait_until(lambda: len(received) == 1 and latest.count == 1)

    subscription.undeclare()
    subscription.undeclare()  # harmless
    local_bus.publish("cmd", command(seq=2))
    assert latest.wait(WAIT_S, after=1).seq == 2
    assert [m.seq for m in received] == [1]


def test_robots_are_kept_apart(receiver, endpoint):
    other = receiver.latest("cmd")
    with Bus(connect=[endpoint], listen=[], robot="h1") as h1:
        mine = h1.latest("cmd")
        assert h1.key("cmd") == "ulc/h1/cmd"
        send_until_received(lambda: h1.publish("cmd", command(seq=9)), mine)
        time.sleep(0.05)
    assert other.message is None


def test_misuse_is_refused_early(local_bus):
    with pytest.raises(ValueError, match="robot name"):
        Bus(robot="g1/*")
    with pytest.raises(TypeError, match="carries Command"):
        local_bus.publish("cmd", sample_messages()["episode"])
    with pytest.raises(KeyError, match="unknown topic"):
        local_bus.subscribe("cmdd", print)


def test_close_is_idempotent():
    bus = Bus()
    bus.latest("state")
    bus.publish("cmd", command())
    bus.close()
    bus.close()


def test_large_frame_with_shared_memory(endpoint):
    frame = CameraFrame.from_image(np.full((480, 640, 3), 7, np.uint8), index=1, time=0.0, stamp=time.time())
    with Bus(listen=[endpoint], shared_memory=True) as receiver, Bus(connect=[endpoint], listen=[], shared_memory=True) as sender:
        latest = receiver.latest("camera/left")
        received = send_until_received(lambda: sender.publish("camera/left", frame), latest)
    np.testing.assert_array_equal(received.image, frame.image)


RECEIVER = """
import json, sys, time
from ulc_teleop.transport.bus import Bus

endpoint, wanted = sys.argv[1], int(sys.argv[2])
received = []
with Bus(listen=[endpoint]) as bus:
    bus.subscribe("cmd", received.append)
    print("ready", flush=True)
    deadline = time.monotonic() + 10
    while len(received) < wanted and time.monotonic() < deadline:
        time.sleep(0.005)
    print(json.dumps([[m.seq, m.values.tolist()] for m in received[:wanted]]), flush=True)
"""


def expected_values(seq: int) -> np.ndarray:
    return default_command() + 1e-3 * seq


def read_line(stream, timeout: float) -> str:
    ready, _, _ = select.select([stream], [], [], timeout)
    return stream.readline().strip() if ready else ""


def test_commands_cross_between_processes(endpoint):
    wanted = 20
    argv = [sys.executable, "-c", RECEIVER, endpoint, str(wanted)]
    child = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert read_line(child.stdout, timeout=15) == "ready", child.stderr.read() if child.poll() is not None else ""
        with Bus(connect=[endpoint], listen=[]) as bus:
            seq, deadline = 0, time.monotonic() + WAIT_S
            while child.poll() is None and time.monotonic() < deadline:
                bus.publish("cmd", command(seq=seq, values=expected_values(seq)))
                seq += 1
                time.sleep(0.002)
        out, err = child.communicate(timeout=WAIT_S)
    finally:
        child.kill()
    received = json.loads(out)
    assert len(received) == wanted, err
    seqs = [s for s, _ in received]
    assert seqs == sorted(set(seqs)), "in order, no duplicates"
    for s, values in received:
        np.testing.assert_array_equal(values, expected_values(s))


def test_process_with_an_open_bus_still_exits():
    """zenoh's subscriber threads would block interpreter exit if the bus stayed open."""
    script = "from ulc_teleop.transport.bus import Bus; bus = Bus(); bus.subscribe('cmd', print); bus.latest('state')"
    done = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=15)
    assert done.returncode == 0, done.stderr


def test_a_bus_with_credentials_admits_only_peers_that_hold_them(tmp_path, monkeypatch):
    credentials, wrong = tmp_path / "bus_credentials", tmp_path / "wrong"
    credentials.write_text("ulc:correct-horse\n")
    wrong.write_text("ulc:battery-staple\n")
    endpoint = free_local_endpoint()
    monkeypatch.delenv(CREDENTIALS_ENV, raising=False)
    message = sample_messages()["cmd"]
    with Bus(listen=[endpoint], credentials=credentials) as robot:
        commands = robot.latest("cmd")
        for outsider in (None, wrong):  # no credentials, the wrong ones: no link, nothing arrives
            with Bus(connect=[endpoint], listen=[], credentials=outsider) as operator:
                deadline = time.monotonic() + 1.0
                while time.monotonic() < deadline:
                    operator.publish("cmd", message)
                    time.sleep(0.05)
            assert commands.count == 0, outsider
        monkeypatch.setenv(CREDENTIALS_ENV, str(credentials))  # how every command line is given them
        with Bus(connect=[endpoint], listen=[]) as operator:
            send_until_received(lambda: operator.publish("cmd", message), commands)


def test_credentials_files_are_checked(tmp_path):
    (tmp_path / "no_password").write_text("nobody\n")
    with pytest.raises(ValueError, match="expected lines of user:password"):
        make_config(credentials=tmp_path / "no_password")
    with pytest.raises(ValueError, match="No such file"):
        make_config(credentials=tmp_path / "absent")


def test_listening_beyond_loopback_without_credentials_warns(caplog, monkeypatch):
    monkeypatch.delenv(CREDENTIALS_ENV, raising=False)
    port = free_local_endpoint().rsplit(":", 1)[1]
    with caplog.at_level("WARNING", logger="ulc_teleop.transport.bus"), Bus(listen=[f"tcp/0.0.0.0:{port}"]):
        pass
    assert "without credentials" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="ulc_teleop.transport.bus"), Bus(listen=[free_local_endpoint()]):
        pass
    assert "without credentials" not in caplog.text
