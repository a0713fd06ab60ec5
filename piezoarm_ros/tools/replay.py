"""``piezoarm replay BAG``: republish a recorded bag, the way ``ros2 bag play`` does.

Every message goes out as it was recorded: its CDR bytes unchanged (``publish(bytes)`` on a
publisher of the recorded type, no decode and re-encode), on its topic, with the QoS its
publishers offered when it was recorded (the channel's ``offered_qos_profiles``, adapted as
rosbag2's player does: one profile is used as it is; several different ones give KEEP_LAST 10,
reliable only if every one was, transient-local only if every one was).

Timing
------
Message ``i`` is due ``(t_i - t_0) / rate`` after the start of the playback, where ``t_i`` is
its log time and ``t_0`` the bag's first log time plus ``--start-offset``; the player sleeps
against the monotonic clock until that instant (absolute deadlines: lateness does not
accumulate). With ``--loop`` loop ``j`` is due ``j * span`` later (``span`` = last log time
minus ``t_0``, at least 1 ms).

``--clock HZ`` publishes ``rosgraph_msgs/Clock`` on ``/clock`` at ``HZ`` (wall) with the
playback's bag time ``t_0 + rate * elapsed``, plus one message at the start and one at the last
message, so that ``use_sim_time`` nodes follow the bag. It never goes back: with ``--loop`` it
keeps counting (loop ``j`` reads ``t_i + j * span``). A ``/clock`` topic recorded in the bag is
then not replayed.

Lockstep (``--lockstep-with TOPIC``)
-----------------------------------
Instead of the recorded timing, the next selected message is published each time a message
arrives on ``TOPIC``. This is the open-loop use: a fresh lockstep ``plant`` publishes ``state``
for step ``k`` and waits for the command tagged ``step=k``; the replay subscribes to ``state``
and publishes the voltages recorded for step ``k``, so the plant runs the recorded input
sequence::

    piezoarm replay runs/controlled --topics /piezoarm/piezo_voltages \\
        --lockstep-with /piezoarm/state

The plant sees the replay as its controller (a publisher on ``piezo_voltages``, a subscriber on
``state``). Without ``--loop`` the replay ends after the last recorded message;
``--lockstep-timeout`` ends it with an error when no trigger came for that long. ``--clock``
then publishes the log time of every replayed message just before it.

Errors: a missing, empty, truncated or non-MCAP bag, a corrupt summary, an unknown topic or
message type is a :class:`~piezoarm_ros.errors.BagError` (one line, exit code 2) found before
anything is published; a chunk that fails its CRC is found when it is read, and ends the
playback with the same one line. Bad options are a :class:`~piezoarm_ros.errors.ConfigError`
(exit code 2). SIGINT and SIGTERM stop the playback cleanly (exit code 0, the count of what was
published).
"""
from __future__ import annotations

import argparse
import importlib
import math
import re
import signal
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

from ..bag import BagMessage, BagReader
from ..errors import BagError, ConfigError, PiezoarmError

CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
NODE_NAME = "replay"
DEFAULT_DEPTH = 10
"""rosbag2's default KEEP_LAST depth (``Rosbag2QoS{}``)."""
MIN_LOOP_SPAN_NS = 1_000_000
SLEEP_SLICE_S = 0.05
"""Longest single sleep, so that a stop request is seen quickly."""
SETTLE_S = 0.25
"""After every publisher is matched (``--wait-for-subscribers``): DDS matches the two sides of
a connection at slightly different times."""
ACK_TIMEOUT_S = 2.0
"""At the end, how long to wait for reliable subscribers to acknowledge the last messages."""
_INFINITE_S = 9223372036
_REMAP = re.compile(r"^[^:=\s]+:=[^:=\s]+$")


@dataclass(frozen=True)
class ReplayOptions:
    """What to replay and how (the ``piezoarm replay`` options).

    Attributes
    ----------
    rate
        Playback speed factor (> 0): 2 plays twice as fast.
    loop
        Start again after the last message, until stopped.
    topics
        Only these bag topics (``None``: all).
    start_offset_s
        Skip the first seconds of the bag (log time).
    clock_hz
        Publish ``/clock`` at this wall rate (``None``: no clock).
    remaps
        Topic remapping rules ``old:=new`` (ROS remap syntax, applied to the replay node).
    delay_s
        Wait this long after creating the publishers, before the first message.
    wait_for_subscribers
        Before the first message, wait until every replayed topic has a subscriber.
    lockstep_with
        Publish the next message each time one arrives on this topic (no timing).
    lockstep_timeout_s
        In lockstep, give up when no trigger came for this long (0: wait forever).
    qos_overrides
        Topic name to a rosbag2-style QoS mapping that replaces the recorded one.
    """

    rate: float = 1.0
    loop: bool = False
    topics: tuple[str, ...] | None = None
    start_offset_s: float = 0.0
    clock_hz: float | None = None
    remaps: tuple[str, ...] = ()
    delay_s: float = 0.0
    wait_for_subscribers: bool = False
    lockstep_with: str | None = None
    lockstep_timeout_s: float = 30.0
    qos_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ConfigError(f"--rate: {self.rate!r} is not allowed (allowed: a number > 0)")
        if not (math.isfinite(self.start_offset_s) and self.start_offset_s >= 0):
            raise ConfigError(f"--start-offset: {self.start_offset_s!r} is not allowed (allowed: seconds >= 0)")
        if self.clock_hz is not None and not (math.isfinite(self.clock_hz) and self.clock_hz > 0):
            raise ConfigError(f"--clock: {self.clock_hz!r} is not allowed (allowed: a rate in Hz > 0)")
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ConfigError(f"--delay: {self.delay_s!r} is not allowed (allowed: seconds >= 0)")
        if not (math.isfinite(self.lockstep_timeout_s) and self.lockstep_timeout_s >= 0):
            raise ConfigError(f"--lockstep-timeout: {self.lockstep_timeout_s!r} is not allowed "
                              "(allowed: seconds >= 0)")
        for rule in self.remaps:
            if not _REMAP.match(rule):
                raise ConfigError(f"--remap: {rule!r} is not allowed (allowed: OLD:=NEW, e.g. "
                                  "/piezoarm/state:=/other/state)")


@dataclass(frozen=True)
class ReplayResult:
    """What a replay did."""

    published: dict[str, int]
    """Messages published per (bag) topic."""
    clock_messages: int
    loops: int
    """Loops completed (1 for a plain playback that reached the end)."""
    elapsed_s: float
    """Wall time from the first due message to the end."""
    stopped_by: str | None
    """``'SIGINT'``/``'SIGTERM'`` when a signal ended it early, else None."""

    @property
    def total(self) -> int:
        return sum(self.published.values())


# --------------------------------------------------------------------------- types and QoS

def message_class(type_name: str) -> type:
    """The Python class of a message type named ``pkg/msg/Type`` (or ``pkg/Type``).

    Raises
    ------
    BagError
        If the package is not installed or has no such message.
    """
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise BagError(f"message type {type_name!r} is not of the form pkg/msg/Type")
    pkg, kind, name = parts
    try:
        cls = getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError) as exc:
        raise BagError(f"message type {type_name} is not installed here ({exc})") from None
    return cls


def _policy(enum: Any, value: Any, what: str, topic: str) -> Any:
    """An rclpy QoS policy from rosbag2's spelling: a name (``reliable``) or, in metadata
    before version 9, the rmw enum value (``1``)."""
    try:
        if isinstance(value, bool):
            raise ValueError
        if isinstance(value, int):
            return enum(value)
        return enum[str(value).strip().upper()]
    except (KeyError, ValueError):
        allowed = ", ".join(p.name.lower() for p in enum)
        raise BagError(f"topic {topic}: QoS {what} {value!r} is not allowed (allowed: {allowed})") from None


def _duration(value: Any, what: str, topic: str) -> Any:
    """An rclpy Duration from ``{sec, nsec}``; None for infinite or unspecified (0)."""
    from rclpy.duration import Duration

    if value is None:
        return None
    try:
        sec, nsec = int(value["sec"]), int(value["nsec"])
    except (TypeError, KeyError, ValueError):
        raise BagError(f"topic {topic}: QoS {what} {value!r} is not a {{sec, nsec}} duration") from None
    if sec >= 2147483647 or sec < 0 or (sec == 0 and nsec == 0) or sec >= _INFINITE_S:
        return None
    return Duration(seconds=sec, nanoseconds=nsec)


def qos_from_profile(profile: dict[str, Any], topic: str = "?") -> Any:
    """The rclpy ``QoSProfile`` of one rosbag2 ``offered_qos_profiles`` entry.

    ``keep_last`` with depth 0 (what rmw reports for a discovered publisher) gets rosbag2's
    default depth 10; ``unknown`` and ``system_default`` policies keep rclpy's defaults.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

    if not isinstance(profile, dict):
        raise BagError(f"topic {topic}: a QoS profile is not a mapping ({profile!r})")
    history = _policy(HistoryPolicy, profile.get("history", "keep_last"), "history", topic)
    depth = profile.get("depth", DEFAULT_DEPTH)
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 0:
        raise BagError(f"topic {topic}: QoS depth {depth!r} is not allowed (allowed: an integer >= 0)")
    if history in (HistoryPolicy.SYSTEM_DEFAULT, HistoryPolicy.UNKNOWN):
        history = HistoryPolicy.KEEP_LAST
    if history == HistoryPolicy.KEEP_LAST and depth == 0:
        depth = DEFAULT_DEPTH
    qos = QoSProfile(history=history, depth=max(depth, 1))
    reliability = _policy(ReliabilityPolicy, profile.get("reliability", "reliable"), "reliability", topic)
    if reliability in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
        qos.reliability = reliability
    durability = _policy(DurabilityPolicy, profile.get("durability", "volatile"), "durability", topic)
    if durability in (DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL):
        qos.durability = durability
    liveliness = _policy(LivelinessPolicy, profile.get("liveliness", "automatic"), "liveliness", topic)
    if liveliness in (LivelinessPolicy.AUTOMATIC, LivelinessPolicy.MANUAL_BY_TOPIC):
        qos.liveliness = liveliness
    for key, attr in (("deadline", "deadline"), ("lifespan", "lifespan"),
                      ("liveliness_lease_duration", "liveliness_lease_duration")):
        value = _duration(profile.get(key), key, topic)
        if value is not None:
            setattr(qos, attr, value)
    qos.avoid_ros_namespace_conventions = bool(profile.get("avoid_ros_namespace_conventions", False))
    return qos


def qos_from_offered(offered: str, topic: str = "?") -> Any:
    """The QoS to replay a topic with, from its recorded ``offered_qos_profiles`` YAML.

    As rosbag2's player (``Rosbag2QoS::adapt_offer_to_recorded_offers``): no profile gives
    KEEP_LAST 10 reliable volatile; profiles that are all equal are used as they are; different
    ones give KEEP_LAST 10, reliable only if all are, transient-local only if all are.
    """
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    try:
        profiles = yaml.safe_load(offered) if offered and offered.strip() else []
    except yaml.YAMLError as exc:
        raise BagError(f"topic {topic}: offered_qos_profiles is not YAML ({' '.join(str(exc).split())})") from None
    if profiles is None:
        profiles = []
    if not isinstance(profiles, list):
        raise BagError(f"topic {topic}: offered_qos_profiles is not a YAML sequence")
    if not profiles:
        return QoSProfile(depth=DEFAULT_DEPTH)
    converted = [qos_from_profile(p, topic) for p in profiles]
    if all(q == converted[0] for q in converted[1:]):
        return converted[0]
    qos = QoSProfile(depth=DEFAULT_DEPTH)
    if any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in converted):
        qos.reliability = ReliabilityPolicy.BEST_EFFORT
    qos.durability = (DurabilityPolicy.TRANSIENT_LOCAL
                      if all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in converted)
                      else DurabilityPolicy.VOLATILE)
    return qos


def load_qos_overrides(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a ``--qos-profile-overrides-path`` file (the ``ros2 bag play`` format)::

        /piezoarm/state:
          history: keep_all
          reliability: reliable
          durability: volatile
    """
    try:
        data = yaml.safe_load(Path(path).read_text("utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the QoS overrides: {exc.strerror}") from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: the QoS overrides are not YAML ({' '.join(str(exc).split())})") from None
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, dict) for k, v in data.items()):
        raise ConfigError(f"{path}: QoS overrides must map topic names to QoS mappings "
                          "(history, depth, reliability, durability)")
    for topic, profile in data.items():
        try:
            qos_from_profile(profile, topic)
        except BagError as exc:
            raise ConfigError(f"{path}: {exc}") from None
    return data


# --------------------------------------------------------------------------- the plan

@dataclass(frozen=True)
class _Topic:
    name: str
    msg_type: str
    cls: type
    qos: Any


def _plan(reader: BagReader, options: ReplayOptions, err: IO[str] | None) -> tuple[list[_Topic], int]:
    """The topics to replay (with class and QoS) and the bag time the playback starts at.

    Everything a bag can get wrong is found here, before anything is published.
    """
    if reader.truncated:
        raise BagError(f"{reader.path}: truncated (its recorder was killed?); complete it first: "
                       f"`piezoarm bag recover {reader.path.parent}`")
    if reader.message_count == 0:
        raise BagError(f"{reader.path}: the bag holds no messages")
    names = list(reader.topics) if options.topics is None else list(dict.fromkeys(options.topics))
    unknown = [t for t in names if t not in reader.topics]
    if unknown:
        raise BagError(f"{reader.path}: no topic {', '.join(unknown)} in the bag "
                       f"(it has {', '.join(sorted(reader.topics))})")
    if options.clock_hz is not None and CLOCK_TOPIC in names:
        if options.topics is not None:
            raise ConfigError("--clock publishes /clock itself: do not also select the recorded /clock in --topics")
        names.remove(CLOCK_TOPIC)
        if err is not None:
            print(f"replay: not replaying the recorded {CLOCK_TOPIC} (--clock publishes it)", file=err)
    unknown_overrides = sorted(set(options.qos_overrides) - set(names))
    if unknown_overrides:
        raise ConfigError(f"QoS overrides for topics that are not replayed: {', '.join(unknown_overrides)}")
    start_ns = reader.start_ns + int(round(options.start_offset_s * 1e9))
    if start_ns > reader.end_ns:
        raise ConfigError(f"--start-offset {options.start_offset_s:g} s is past the end of the bag "
                          f"({reader.duration_ns / 1e9:g} s long)")
    topics = []
    for name in names:
        info = reader.topics[name]
        qos = (qos_from_profile(options.qos_overrides[name], name) if name in options.qos_overrides
               else qos_from_offered(info.offered_qos_profiles, name))
        topics.append(_Topic(name, info.msg_type, message_class(info.msg_type), qos))
    if sum(reader.topics[t.name].message_count for t in topics) == 0:
        raise BagError(f"{reader.path}: no messages on {', '.join(names) or 'the selected topics'}")
    return topics, start_ns


# --------------------------------------------------------------------------- the player

class _Stop:
    """A stop request: set by SIGINT/SIGTERM handlers or by another thread."""

    def __init__(self, event: threading.Event | None = None) -> None:
        self.event = event or threading.Event()
        self.signal_name: str | None = None

    def __call__(self, signum: int, frame: Any) -> None:
        self.signal_name = signal.Signals(signum).name
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()


class Player:
    """Publish a bag's messages; :func:`replay` builds one, runs it and cleans up."""

    def __init__(self, reader: BagReader, topics: list[_Topic], start_ns: int, options: ReplayOptions,
                 context: Any, stop: _Stop, err: IO[str] | None) -> None:
        from rclpy.node import Node

        self.reader, self.options, self.stop, self.err = reader, options, stop, err
        self.start_ns = start_ns
        self.span_ns = max(reader.end_ns - start_ns, MIN_LOOP_SPAN_NS)
        cli_args = ["--ros-args"] + [a for rule in options.remaps for a in ("-r", rule)] if options.remaps else None
        self.node = Node(NODE_NAME, context=context, cli_args=cli_args, start_parameter_services=False)
        self.publishers = {t.name: self.node.create_publisher(t.cls, t.name, t.qos) for t in topics}
        self.topic_names = [t.name for t in topics]
        self.published = dict.fromkeys(self.topic_names, 0)
        self.clock_messages = 0
        self.loops = 0
        self._clock_pub = None
        self._clock_msg = None
        self._last_clock_ns = -1
        if options.clock_hz is not None:
            from rosgraph_msgs.msg import Clock
            from rclpy.qos import QoSProfile

            self._clock_pub = self.node.create_publisher(Clock, CLOCK_TOPIC, QoSProfile(depth=1))
            self._clock_msg = Clock()
        self._executor = None
        self._pending = 0
        self._last_trigger = time.monotonic()
        if options.lockstep_with is not None:
            from rclpy.executors import SingleThreadedExecutor

            self._executor = SingleThreadedExecutor(context=context)
            self._executor.add_node(self.node)

    # ----------------------------------------------------------------- helpers

    def _sleep_until(self, deadline: float) -> bool:
        """Sleep until the monotonic ``deadline``; False if a stop was requested meanwhile."""
        while True:
            if self.stop.is_set():
                return False
            left = deadline - time.monotonic()
            if left <= 0:
                return True
            time.sleep(min(left, SLEEP_SLICE_S))

    def _publish_clock(self, bag_ns: int) -> None:
        if self._clock_pub is None or bag_ns <= self._last_clock_ns:
            return
        msg = self._clock_msg
        msg.clock.sec, msg.clock.nanosec = divmod(bag_ns, 1_000_000_000)
        self._clock_pub.publish(msg)
        self._last_clock_ns = bag_ns
        self.clock_messages += 1

    def _publish(self, message: BagMessage) -> None:
        data = message.data if type(message.data) is bytes else bytes(message.data)
        self.publishers[message.topic].publish(data)
        self.published[message.topic] += 1

    def _messages(self) -> Iterator[BagMessage]:
        return self.reader.messages(self.topic_names, start_ns=self.start_ns)

    def wait_for_subscribers(self) -> bool:
        """Wait until every publisher has a matched subscription, then :data:`SETTLE_S`."""
        waiting_since = time.monotonic()
        told = False
        while not all(p.get_subscription_count() > 0 for p in self.publishers.values()):
            if self.stop.is_set():
                return False
            if not told and self.err is not None and time.monotonic() - waiting_since > 2.0:
                missing = [p.topic_name for p in self.publishers.values() if p.get_subscription_count() == 0]
                print(f"replay: waiting for subscribers on {', '.join(missing)}", file=self.err)
                told = True
            time.sleep(0.01)
        return self._sleep_until(time.monotonic() + SETTLE_S)

    # ----------------------------------------------------------------- timed playback

    def play_timed(self) -> float:
        """Play at the recorded timing; returns the wall time from the start to the end."""
        rate = self.options.rate
        period = None if self.options.clock_hz is None else 1.0 / self.options.clock_hz
        t0 = time.monotonic()
        next_tick = 1  # clock tick i is due at t0 + i * period (tick 0: the start, below)
        self._publish_clock(self.start_ns)
        last_ns = 0
        while True:
            offset_ns = self.loops * self.span_ns
            sent = 0
            for message in self._messages():
                play_ns = offset_ns + message.log_time_ns - self.start_ns
                due = t0 + play_ns / 1e9 / rate
                if period is not None:
                    while t0 + next_tick * period < due:
                        if not self._sleep_until(t0 + next_tick * period):
                            return time.monotonic() - t0
                        self._publish_clock(self.start_ns + int(round(next_tick * period * rate * 1e9)))
                        next_tick += 1
                if not self._sleep_until(due):
                    return time.monotonic() - t0
                self._publish(message)
                sent += 1
                last_ns = play_ns
            self.loops += 1
            if not self.options.loop or sent == 0:
                break
        self._publish_clock(self.start_ns + last_ns)
        return time.monotonic() - t0

    # ----------------------------------------------------------------- lockstep

    def _on_trigger(self, _data: bytes) -> None:
        self._pending += 1
        self._last_trigger = time.monotonic()

    def play_lockstep(self) -> float:
        """Publish the next message each time one arrives on ``lockstep_with``; end after the
        last one (without ``--loop``)."""
        trigger = self._subscribe_trigger()
        if trigger is None:
            return 0.0
        timeout = self.options.lockstep_timeout_s
        t0 = time.monotonic()
        self._last_trigger = t0
        messages = self._messages()
        upcoming = next(messages, None)
        while upcoming is not None and not self.stop.is_set():
            self._executor.spin_once(timeout_sec=SLEEP_SLICE_S)
            while self._pending > 0 and upcoming is not None:
                self._pending -= 1
                self._publish_clock(upcoming.log_time_ns + self.loops * self.span_ns)
                self._publish(upcoming)
                upcoming = next(messages, None)
                if upcoming is None:
                    self.loops += 1
                    if self.options.loop:
                        messages = self._messages()
                        upcoming = next(messages, None)
            if upcoming is not None and timeout and time.monotonic() - self._last_trigger > timeout:
                raise PiezoarmError(
                    f"lockstep: no message on {trigger.topic_name} for {timeout:g} s after "
                    f"{sum(self.published.values())} replayed (is the plant running?)")
        return time.monotonic() - t0

    def _subscribe_trigger(self) -> Any:
        """Subscribe (raw) to the trigger topic, with the type and QoS its publishers offer."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        try:
            name = self.node.resolve_topic_name(self.options.lockstep_with)
        except Exception as exc:  # rclpy raises a bare RCLError/ValueError for an invalid name
            raise ConfigError(f"--lockstep-with {self.options.lockstep_with!r}: not a valid topic name "
                              f"({' '.join(str(exc).split())})") from None
        if name in {p.topic_name for p in self.publishers.values()}:
            raise ConfigError(f"--lockstep-with {name}: that topic is replayed itself (each message would "
                              "trigger the next); trigger on another topic, e.g. the plant's state")
        timeout = self.options.lockstep_timeout_s
        since = time.monotonic()
        while True:
            infos = self.node.get_publishers_info_by_topic(name)
            if infos:
                break
            if self.stop.is_set():
                return None
            if timeout and time.monotonic() - since > timeout:
                raise PiezoarmError(f"lockstep: no publisher of {name} appeared within {timeout:g} s")
            self._executor.spin_once(timeout_sec=0.02)
        types = sorted({i.topic_type for i in infos})
        if len(types) != 1:
            raise ConfigError(f"--lockstep-with {name}: publishers of several types ({', '.join(types)})")
        best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,
                         reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        return self.node.create_subscription(message_class(types[0]), name, self._on_trigger, qos, raw=True)

    # ----------------------------------------------------------------- end

    def wait_for_acks(self) -> None:
        """Give reliable subscribers a moment to acknowledge the last messages."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + ACK_TIMEOUT_S
        for pub in list(self.publishers.values()) + ([self._clock_pub] if self._clock_pub else []):
            left = deadline - time.monotonic()
            if left <= 0:
                break
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def replay(bag: str | Path, options: ReplayOptions, *, ros_args: Sequence[str] | None = None,
           stop_event: threading.Event | None = None, err: IO[str] | None = sys.stderr) -> ReplayResult:
    """Replay a bag (see the module docstring).

    Parameters
    ----------
    bag
        A bag directory or an MCAP file.
    options
        What to replay and how.
    ros_args
        Command-line arguments handed to ``rclpy.init`` (``--ros-args ...``; the first entry
        is the program name).
    stop_event
        Set it (from another thread) to stop the playback. In the main thread SIGINT and
        SIGTERM stop it too.
    err
        Where progress notes go (None: nowhere).

    Raises
    ------
    BagError
        For a bag that cannot be replayed (before anything is published), or one found corrupt
        while playing.
    ConfigError
        For bad options.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    with BagReader(bag) as reader:
        topics, start_ns = _plan(reader, options, err)
        stop = _Stop(stop_event)
        in_main = threading.current_thread() is threading.main_thread()
        previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)} if in_main else {}
        context = Context()
        try:
            try:
                rclpy.init(args=list(ros_args) if ros_args is not None else [], context=context,
                           signal_handler_options=SignalHandlerOptions.NO)
            except Exception as exc:  # rcl refuses malformed --ros-args with a bare RCLError
                raise ConfigError(f"bad ROS arguments: {' '.join(str(exc).split())}") from None
            player = None
            try:
                try:
                    player = Player(reader, topics, start_ns, options, context, stop, err)
                except Exception as exc:  # rcl refuses a bad remap rule with a bare RCLError
                    if isinstance(exc, PiezoarmError):
                        raise
                    what = f"--remap {' '.join(options.remaps)}" if options.remaps else "the replay node"
                    raise ConfigError(f"{what}: refused by rcl ({' '.join(str(exc).split())})") from None
                ready = True
                if options.wait_for_subscribers:
                    ready = player.wait_for_subscribers()
                if ready and options.delay_s:
                    ready = player._sleep_until(time.monotonic() + options.delay_s)
                elapsed = 0.0
                if ready:
                    elapsed = player.play_lockstep() if options.lockstep_with else player.play_timed()
                    if not stop.is_set():
                        player.wait_for_acks()
                return ReplayResult(dict(player.published), player.clock_messages, player.loops, elapsed,
                                    stop.signal_name or ("stopped" if stop.is_set() else None))
            finally:
                if player is not None:
                    player.close()
        finally:
            rclpy.try_shutdown(context=context)
            for s, handler in previous.items():
                signal.signal(s, handler)


# --------------------------------------------------------------------------- CLI

def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``piezoarm replay`` and of the ``replay`` executable."""
    p.add_argument("bag", help="bag directory (or .mcap file) to replay")
    p.add_argument("-r", "--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("-l", "--loop", action="store_true", help="start again after the last message, until Ctrl-C")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="replay only these topics (default: all)")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="SECONDS",
                   help="skip the first SECONDS of the bag (default 0)")
    p.add_argument("--clock", type=float, nargs="?", const=40.0, default=None, metavar="HZ",
                   help="publish /clock from the bag's time at HZ (default 40 Hz when given without a value)")
    p.add_argument("--remap", action="append", default=[], metavar="OLD:=NEW",
                   help="publish topic OLD on NEW (ROS remap rule; repeatable)")
    p.add_argument("-d", "--delay", type=float, default=0.0, metavar="SECONDS",
                   help="wait SECONDS after creating the publishers before the first message")
    p.add_argument("--wait-for-subscribers", action="store_true",
                   help="before the first message, wait until every topic has a subscriber")
    p.add_argument("--qos-profile-overrides-path", metavar="FILE",
                   help="YAML mapping topic names to the QoS to publish them with (as ros2 bag play)")
    p.add_argument("--lockstep-with", metavar="TOPIC",
                   help="no timing: publish the next message each time one arrives on TOPIC "
                        "(open loop into a lockstep plant: --lockstep-with /piezoarm/state)")
    p.add_argument("--lockstep-timeout", type=float, default=30.0, metavar="SECONDS",
                   help="in lockstep, give up when nothing arrived on TOPIC for SECONDS (0: never; default 30)")


def options_from_args(args: argparse.Namespace) -> ReplayOptions:
    overrides = load_qos_overrides(args.qos_profile_overrides_path) if args.qos_profile_overrides_path else {}
    return ReplayOptions(
        rate=args.rate, loop=args.loop, topics=tuple(args.topics) if args.topics else None,
        start_offset_s=args.start_offset, clock_hz=args.clock, remaps=tuple(args.remap), delay_s=args.delay,
        wait_for_subscribers=args.wait_for_subscribers, lockstep_with=args.lockstep_with,
        lockstep_timeout_s=args.lockstep_timeout, qos_overrides=overrides,
    )


def run_from_args(args: argparse.Namespace, ros_args: Sequence[str] | None = None) -> int:
    """Replay as the parsed arguments say; print one summary line; the exit code."""
    options = options_from_args(args)
    result = replay(args.bag, options, ros_args=ros_args)
    per_topic = ", ".join(f"{t} {n}" for t, n in result.published.items())
    clock = f", /clock {result.clock_messages}" if options.clock_hz is not None else ""
    how = f" (stopped by {result.stopped_by})" if result.stopped_by else ""
    print(f"replay: {result.total} messages in {result.elapsed_s:.3f} s{how}: {per_topic}{clock}", flush=True)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``piezoarm replay``."""
    p = sub.add_parser("replay", help="republish a recorded bag (like ros2 bag play)",
                       description=__doc__.split("\n\n")[0].replace("``", ""),
                       epilog="Open loop into a fresh lockstep plant: piezoarm replay BAG --topics "
                              "/piezoarm/piezo_voltages --lockstep-with /piezoarm/state")
    add_arguments(p)
    p.set_defaults(func=lambda args: run_from_args(args, ["piezoarm"]))
