"""The message bus: one zenoh session publishing and receiving validated messages.

Defaults keep everything on this machine: peer mode, no multicast scouting and
a listener on loopback only.  Components on other machines are joined by
explicit ``listen``/``connect`` endpoints (e.g. the robot listens on
``tcp/0.0.0.0:7447`` and the operator station connects to it).  A bus open to
the network should take only its own peers: with a credentials file
(``ULC_BUS_CREDENTIALS``, lines of ``user:password``, the same file on every
machine) each session authenticates with its first line and accepts only peers
whose credentials are in the file (zenoh's user-password authentication); anyone
else on the network gets no link, so no command reaches the robot from them.

Received bytes are decoded and validated on the subscription's zenoh callback
thread (one Python thread per subscription) before any callback sees them.
A bad message (a buggy or hostile sender) and a raising callback are caught
there rather than left to zenoh: both are counted per topic
(:attr:`Bus.dropped`, :attr:`Bus.callback_errors`) so a missing command
stream can be explained, and logged at most once per :data:`LOG_INTERVAL_S`
per topic so a flood of them cannot flood the log.
"""

from __future__ import annotations

import json
import logging
import os
import re
import socket
import threading
import time
import weakref
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from ulc_teleop.transport.messages import Message, decode, encode, message_type

log = logging.getLogger(__name__)

LOCAL_LISTEN = "tcp/127.0.0.1:0"
CREDENTIALS_ENV = "ULC_BUS_CREDENTIALS"
LOG_INTERVAL_S = 5.0


@dataclass(frozen=True)
class _QoS:
    priority: zenoh.Priority
    congestion_control: zenoh.CongestionControl


# Streams (commands, state, frames) are only useful fresh: drop rather than
# queue when the link is congested.  Events are rare and must arrive.
_STREAM = _QoS(zenoh.Priority.DATA, zenoh.CongestionControl.DROP)
_QOS = {
    "cmd": _QoS(zenoh.Priority.REAL_TIME, zenoh.CongestionControl.DROP),
    "state": _QoS(zenoh.Priority.INTERACTIVE_HIGH, zenoh.CongestionControl.DROP),
    "request": _QoS(zenoh.Priority.REAL_TIME, zenoh.CongestionControl.BLOCK),
    "safety": _QoS(zenoh.Priority.INTERACTIVE_HIGH, zenoh.CongestionControl.BLOCK),
    "episode": _QoS(zenoh.Priority.DATA_HIGH, zenoh.CongestionControl.BLOCK),
    "controller": _QoS(zenoh.Priority.DATA_HIGH, zenoh.CongestionControl.BLOCK),
    "recorder": _QoS(zenoh.Priority.DATA_HIGH, zenoh.CongestionControl.BLOCK),
}


_OPEN_BUSES: weakref.WeakSet[Bus] = weakref.WeakSet()


def _close_open_buses() -> None:
    for bus in list(_OPEN_BUSES):
        bus.close()


# zenoh runs each callback subscriber in a non-daemon Python thread that ends
# only when the subscriber is undeclared, and the interpreter joins such
# threads before atexit handlers run -- so a bus left open would hang exit.
# This (private, but what concurrent.futures uses) hook runs before the join.
threading._register_atexit(_close_open_buses)


def read_credentials(path: str | os.PathLike) -> tuple[str, str]:
    """The first ``user:password`` of a credentials file; ValueError for a file that has none."""
    try:
        lines = [line.strip() for line in Path(path).read_text(encoding="utf-8").splitlines() if line.strip()]
    except OSError as error:
        raise ValueError(f"bus credentials {os.fspath(path)!r}: {error.strerror}") from None
    if not lines or not all(re.fullmatch(r"[^:\s]+:\S+", line) for line in lines):
        raise ValueError(f"bus credentials {os.fspath(path)!r}: expected lines of user:password")
    user, password = lines[0].split(":", 1)
    return user, password


class BusError(ValueError):
    """The bus cannot open as asked (a malformed endpoint, a listener zenoh cannot bind)."""


def make_config(
    *, connect: list[str] | None = None, listen: list[str] | None = None, shared_memory: bool = False,
    credentials: str | os.PathLike | None = None,
) -> zenoh.Config:
    """The zenoh configuration of a :class:`Bus` (zenoh 1.x JSON5 keys)."""
    config = zenoh.Config()
    settings = {
        "mode": "peer",
        "connect/endpoints": list(connect or []),
        "listen/endpoints": [LOCAL_LISTEN] if listen is None else list(listen),
        "scouting/multicast/enabled": False,
        # zenoh enables shared memory by default; only use it when asked.
        "transport/shared_memory/enabled": shared_memory,
    }
    if credentials is not None:
        user, password = read_credentials(credentials)
        settings.update({"transport/auth/usrpwd/user": user, "transport/auth/usrpwd/password": password,
                         "transport/auth/usrpwd/dictionary_file": os.path.abspath(credentials)})
    for key, value in settings.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as error:
            raise BusError(f"bus {key.split('/')[0]} {value}: {_first_line(error)}") from None
    return config


def _first_line(error: Exception) -> str:
    """zenoh's message without its source locations."""
    text = str(error)
    match = re.search(r'msg: "(.*?)(?: at /[^"]*)?"', text)
    return match.group(1) if match else text.split(" at /")[0]


def free_local_endpoint() -> str:
    """A ``tcp/127.0.0.1:<port>`` endpoint on a port that is free right now.

    For launching several local processes that must agree on a listener
    before any of them starts; the port could in principle be taken again
    before the listener binds it.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


class Subscription:
    """A live subscription; :meth:`undeclare` stops its callbacks."""

    def __init__(self, bus: Bus, subscriber: zenoh.Subscriber):
        self._bus = bus
        self._subscriber: zenoh.Subscriber | None = subscriber

    def undeclare(self) -> None:
        """Stop the callbacks; a second call does nothing (zenoh would raise)."""
        subscriber, self._subscriber = self._subscriber, None
        if subscriber is not None:
            self._bus._forget(self)
            subscriber.undeclare()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc) -> None:
        self.undeclare()


class Latest[M: Message]:
    """Keeps the newest message of a topic and when it arrived.

    ``received_at`` is ``time.monotonic()`` on arrival, so :meth:`age` is what
    a watchdog compares against its timeout, independent of sender clocks.
    """

    def __init__(self, bus: Bus, topic: str):
        self._entry: tuple[M, float] | None = None
        self._count = 0
        self._changed = threading.Condition()
        self.subscription = bus.subscribe(topic, self._store)

    def _store(self, message: M) -> None:
        with self._changed:
            self._entry = (message, time.monotonic())
            self._count += 1
            self._changed.notify_all()

    @property
    def message(self) -> M | None:
        entry = self._entry
        return None if entry is None else entry[0]

    def snapshot(self) -> tuple[M, float] | None:
        """The newest message and its arrival time, from the same arrival (or None before any)."""
        return self._entry

    @property
    def received_at(self) -> float | None:
        entry = self._entry
        return None if entry is None else entry[1]

    @property
    def count(self) -> int:
        """How many messages arrived so far."""
        return self._count

    def age(self, now: float | None = None) -> float:
        """Seconds since the newest message arrived; infinite before the first."""
        entry = self._entry
        if entry is None:
            return float("inf")
        return (time.monotonic() if now is None else now) - entry[1]

    def wait(self, timeout: float, after: int = 0) -> M | None:
        """Block until more than ``after`` messages arrived; the newest, or None on timeout."""
        with self._changed:
            self._changed.wait_for(lambda: self._count > after, timeout)
            return self.message if self._count > after else None

    def undeclare(self) -> None:
        self.subscription.undeclare()


class Bus:
    """A zenoh session exchanging typed messages on ``ulc/<robot>/<topic>``.

    ``credentials``: a ``user:password`` file (default: ``$ULC_BUS_CREDENTIALS``, if set) that
    admits only peers with the same credentials.  Listening beyond loopback without one is
    allowed, with a warning.  Usable as a context manager; :meth:`close` undeclares everything.
    """

    def __init__(
        self,
        *,
        connect: list[str] | None = None,
        listen: list[str] | None = None,
        robot: str = "g1",
        shared_memory: bool = False,
        credentials: str | os.PathLike | None = None,
    ):
        if not re.fullmatch(r"[A-Za-z0-9_-]+", robot):
            raise ValueError(f"robot name {robot!r} must be letters, digits, '_' or '-'")
        self.robot = robot
        self.dropped: Counter[str] = Counter()
        self.callback_errors: Counter[str] = Counter()
        credentials = credentials if credentials is not None else os.environ.get(CREDENTIALS_ENV) or None
        open_to_network = [e for e in listen or [] if not re.match(r"tcp/(127\.|localhost|\[::1\])", e)]
        if open_to_network and credentials is None:
            log.warning("the bus listens on %s without credentials: anyone who reaches it can command the robot "
                        "(set %s to a user:password file, the same on every machine)", ", ".join(open_to_network), CREDENTIALS_ENV)
        config = make_config(connect=connect, listen=listen, shared_memory=shared_memory, credentials=credentials)
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as error:
            raise BusError(f"bus (connect {connect or []}, listen {listen}): {_first_line(error)}") from None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscriptions: set[Subscription] = set()
        self._lock = threading.Lock()
        self._last_log: dict[tuple[str, str], float] = {}
        _OPEN_BUSES.add(self)

    def key(self, topic: str) -> str:
        """The zenoh key expression of ``topic``."""
        message_type(topic)
        return f"ulc/{self.robot}/{topic}"

    def publish(self, topic: str, message: Message) -> None:
        expected = message_type(topic)
        if type(message) is not expected:
            raise TypeError(f"topic {topic!r} carries {expected.__name__}, got {type(message).__name__}")
        self._publisher(topic).put(encode(message))

    def subscribe(self, topic: str, callback: Callable[[Message], object]) -> Subscription:
        """Call ``callback(message)`` for every valid message on ``topic``, on this subscription's thread."""
        cls = message_type(topic)

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = decode(cls, sample.payload.to_bytes())
            except Exception as error:  # noqa: BLE001 -- nothing may escape into zenoh
                self._record_failure(self.dropped, topic, "dropped invalid message", error)
                return
            try:
                callback(message)
            except Exception as error:  # noqa: BLE001
                self._record_failure(self.callback_errors, topic, "subscriber callback raised", error)

        subscription = Subscription(self, self._session.declare_subscriber(self.key(topic), on_sample))
        # zenoh keeps callback subscribers alive anyway; holding them here lets close() end them.
        with self._lock:
            self._subscriptions.add(subscription)
        return subscription

    def latest(self, topic: str) -> Latest:
        """Subscribe to ``topic`` keeping only the newest message and its arrival time."""
        return Latest(self, topic)

    def close(self) -> None:
        """Undeclare all subscriptions and publishers and close the session (idempotent)."""
        if self._session.is_closed():
            return
        with self._lock:
            subscriptions, self._subscriptions = list(self._subscriptions), set()
            publishers, self._publishers = list(self._publishers.values()), {}
        for entity in (*subscriptions, *publishers):
            entity.undeclare()
        self._session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _publisher(self, topic: str) -> zenoh.Publisher:
        with self._lock:
            publisher = self._publishers.get(topic)
            if publisher is None:
                qos = _QOS.get(topic, _STREAM)
                publisher = self._session.declare_publisher(
                    self.key(topic), priority=qos.priority, congestion_control=qos.congestion_control, express=True
                )
                self._publishers[topic] = publisher
            return publisher

    def _forget(self, subscription: Subscription) -> None:
        with self._lock:
            self._subscriptions.discard(subscription)

    def _record_failure(self, counter: Counter[str], topic: str, what: str, error: Exception) -> None:
        """Count a failure and log it, at most once per LOG_INTERVAL_S per topic and kind."""
        now = time.monotonic()
        with self._lock:
            counter[topic] += 1
            total = counter[topic]
            last = self._last_log.get((topic, what))
            due = last is None or now - last >= LOG_INTERVAL_S
            if due:
                self._last_log[(topic, what)] = now
        if due:
            log.warning("%s on %s (%d so far): %s", what, self.key(topic), total, error)
